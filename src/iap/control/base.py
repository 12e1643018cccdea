"""The one small interface every outer controller implements.

An outer controller maps the platform's state and reference to the 6-D wrench
u0 = (F0, tau0) in the body frame {F1}, inside the admissible set U (eq. 6). The
simulation loop calls ``compute`` at the controller's own rate (``rate_hz``).
To add a controller: subclass :class:`OuterController`, set ``kind``, implement
``compute``, and register it in :mod:`iap.control.registry`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PlatformState:
    """State of the platform as the outer loop sees it (eqs. 1-2).

    Position and velocity are of the whole system's centre of mass (the paper's p0,
    v0), world NED; R is world from body; w is the body angular velocity.
    """

    t_s: float
    p_m: np.ndarray
    v_mps: np.ndarray
    R: np.ndarray
    w_radps: np.ndarray


@dataclass(frozen=True)
class Reference:
    """Desired configuration of the system's centre of mass, with derivatives.

    A constant target has zero derivatives; time-varying references fill them in.
    """

    p_m: np.ndarray
    R: np.ndarray
    v_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    a_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    w_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))  # body rate of R
    dw_radps2: np.ndarray = field(default_factory=lambda: np.zeros(3))  # its derivative


@dataclass(frozen=True)
class ControlOutput:
    u0_body: np.ndarray  # (6,) (F0 in N, tau0 in N m), body frame {F1}, inside U
    u0_unclipped_body: np.ndarray  # (6,) what the law asked for before projection into U
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class HoverTrim:
    """The wrench the controller was commanding while the platform held its initial
    pose before t = 0 (``[initial] settled``): what a controller that had been flying
    knows at the start. Its estimators and integrators start converged to it."""

    force_world_n: np.ndarray  # (3,) F = R0 F0, world NED
    torque_body_nm: np.ndarray  # (3,) tau0, body


class OuterController(ABC):
    kind: str = ""

    def reset(self, trim: HoverTrim | None = None) -> None:  # noqa: B027 - optional hook
        """Forget internal state (integrators, warm starts) before a new run.

        ``trim``: the wrench that held the platform before t = 0 (None: a cold start,
        estimators and integrators at zero). Stateless controllers ignore it.
        """

    @abstractmethod
    def compute(self, state: PlatformState, ref: Reference) -> ControlOutput:
        """Wrench for this outer-loop step; must lie in U."""

    def stats(self) -> dict | None:
        """Solver statistics for summary.json (optimising controllers); None otherwise."""
        return None
