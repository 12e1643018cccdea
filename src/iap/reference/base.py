"""What the controllers track: a reference of the system's centre of mass, and its source.

A :class:`ReferenceSource` answers the reference in force at time t (``at``) and its
prediction over a horizon (``preview``): the scenario's target (iap.reference.trajectory)
or a wrapper that may replace it while a run goes (iap.reference.override). The loop
builds one source per run and hands it to the controller at every outer step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from iap.model.types import FloatArray
from iap.so3 import exp_so3


@dataclass(frozen=True)
class Reference:
    """Desired configuration of the system's centre of mass, with derivatives.

    World NED position (m), velocity (m/s) and acceleration (m/s^2); attitude R world
    from body FRD; body rate of R (rad/s) and its derivative (rad/s^2). A constant
    target has zero derivatives; time-varying references fill them in.
    """

    p_m: FloatArray
    R: FloatArray
    v_mps: FloatArray = field(default_factory=lambda: np.zeros(3))
    a_mps2: FloatArray = field(default_factory=lambda: np.zeros(3))
    w_radps: FloatArray = field(default_factory=lambda: np.zeros(3))  # body rate of R
    dw_radps2: FloatArray = field(default_factory=lambda: np.zeros(3))  # its derivative


class ReferenceSource(Protocol):
    """The reference of the system's COM as a function of time (s from the run's start)."""

    #: True when ``at`` gives one reference for every t (a constant target; a wrapper,
    #: which may replace it at any time, is never constant).
    is_constant: bool

    def at(self, t_s: float) -> Reference:
        """The reference in force at t_s."""
        ...

    def preview(self, t_s: float, ahead_s: Sequence[float]) -> list[Reference]:
        """The reference at t_s + a for every a in ``ahead_s`` (s, >= 0; a horizon's
        nodes), as known at t_s. ``ahead_s[0] == 0`` gives ``at(t_s)`` first."""
        ...


def extrapolate(ref: Reference, tau_s: float) -> Reference:
    """``ref`` moved on by tau_s (s) at its own velocity, acceleration and body rate
    (``ref`` itself when it has none, or for tau_s = 0)."""
    if tau_s == 0.0 or not (np.any(ref.v_mps) or np.any(ref.a_mps2) or np.any(ref.w_radps)):
        return ref
    return Reference(
        p_m=ref.p_m + ref.v_mps * tau_s + 0.5 * ref.a_mps2 * tau_s**2,
        R=ref.R @ exp_so3(ref.w_radps * tau_s),
        v_mps=ref.v_mps + ref.a_mps2 * tau_s,
        a_mps2=ref.a_mps2,
        w_radps=ref.w_radps,
        dw_radps2=ref.dw_radps2,
    )
