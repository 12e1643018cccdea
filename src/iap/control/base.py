"""The one small interface every outer controller implements.

An outer controller maps the platform's state and the reference in force to the 6-D
wrench u0 = (F0, tau0) in the body frame {F1}, inside the admissible set U (eq. 6).
The simulation loop calls ``compute`` at the controller's own rate (``rate_hz``) with
the run's :class:`~iap.reference.ReferenceSource`: a point controller reads
``reference.at(t)``, a predictive one also ``reference.preview(t, ahead)``.
To add a controller: in one module, subclass :class:`OuterController`, give it a
settings model (its ``[controller.<kind>]`` table) and a :data:`ControllerFactory`,
export them as a :class:`ControllerEntry`, and add that entry to
:data:`iap.control.registry.CONTROLLERS` (one line). The scenario's ``controller.kind``
and its settings tables are built from the registry.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar, cast

import numpy as np

from iap.model.types import FloatArray
from iap.reference import ReferenceSource

if TYPE_CHECKING:
    from pydantic import BaseModel

    from iap.model.platform import PlatformModel
    from iap.model.wrench_set import WrenchBounds
    from iap.scenario.schema import Limits, Scenario


@dataclass(frozen=True)
class PlatformState:
    """State of the platform as the outer loop sees it (eqs. 1-2).

    Position and velocity are of the whole system's centre of mass (the paper's p0,
    v0), world NED; R is world from body; w is the body angular velocity.
    """

    t_s: float
    p_m: FloatArray
    v_mps: FloatArray
    R: FloatArray
    w_radps: FloatArray


@dataclass(frozen=True)
class ControlOutput:
    u0_body: FloatArray  # (6,) (F0 in N, tau0 in N m), body frame {F1}, inside U
    u0_unclipped_body: FloatArray  # (6,) what the law asked for before projection into U
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class HoverTrim:
    """The wrench the controller was commanding while the platform held its initial
    pose before t = 0 (``[initial] settled``): what a controller that had been flying
    knows at the start. Its estimators and integrators start converged to it."""

    force_world_n: FloatArray  # (3,) F = R0 F0, world NED
    torque_body_nm: FloatArray  # (3,) tau0, body

    @classmethod
    def nominal(cls, mass_kg: float, gravity_mps2: float) -> HoverTrim:
        """The model's hover: F = -m g e3, no torque (what a cold start assumes)."""
        return cls(np.array([0.0, 0.0, -mass_kg * gravity_mps2]), np.zeros(3))

    def as_input(self) -> FloatArray:
        """(F world, tau body) as one (6,) vector."""
        return np.concatenate([self.force_world_n, self.torque_body_nm])


class OuterController(ABC):
    kind: str = ""

    def reset(self, trim: HoverTrim | None = None) -> None:  # noqa: B027 - optional hook
        """Forget internal state (integrators, warm starts) before a new run.

        ``trim``: the wrench that held the platform before t = 0 (None: a cold start,
        estimators and integrators at zero). Stateless controllers ignore it.
        """

    @abstractmethod
    def compute(self, state: PlatformState, reference: ReferenceSource) -> ControlOutput:
        """Wrench for this outer-loop step at t = state.t_s, tracking ``reference`` (the
        run's source, the same object every step); must lie in U."""

    def stats(self) -> dict[str, Any] | None:
        """Solver statistics for summary.json (optimising controllers); None otherwise."""
        return None


class ControllerSection(Protocol):
    """The scenario's ``[controller]`` section as code reads it: iap.scenario.schema builds
    its model at import time from the registry, so the type checker cannot see its fields."""

    @property
    def kind(self) -> str: ...

    @property
    def rate_hz(self) -> float: ...


def controller_section(scenario: Scenario) -> ControllerSection:
    """``scenario.controller``, as :class:`ControllerSection` for the type checker."""
    return cast(ControllerSection, scenario.controller)


@dataclass(frozen=True)
class ControllerContext:
    """What a factory may need besides its own settings, the model and U."""

    rate_hz: float  # the outer loop's rate, controller.rate_hz (Hz)
    limits: Limits  # U of eq. (6) and the state constraints of (8)
    reference: ReferenceSource  # the scenario's target as the loop built it (not rebuilt)
    scenario: Scenario  # the whole scenario: only for gmpc's constructor (to be removed)


#: The settings model of one controller kind (its ``[controller.<kind>]`` table).
SettingsT = TypeVar("SettingsT", bound="BaseModel")

#: factory(settings, model, bounds, context) -> the controller, for every kind.
ControllerFactory = Callable[
    [SettingsT, "PlatformModel", "WrenchBounds", ControllerContext], OuterController
]


@dataclass(frozen=True)
class ControllerEntry(Generic[SettingsT]):
    """One outer controller as the registry knows it.

    ``settings``: the pydantic model of its ``[controller.<kind>]`` table (defaults are
    the table's defaults); ``description``: one line, used for that table's description
    in the schema, by ``iap compare`` and in the docs; ``knows_speed_bound``: whether
    the law itself respects limits.speed_max_mps (compare's wording of a speed
    overrun); ``explain``: an optional extra sentence of compare's diagnosis from the
    settings (e.g. the PID's anti-windup), or None.
    """

    kind: str
    settings: type[SettingsT]
    factory: ControllerFactory[SettingsT]
    description: str
    knows_speed_bound: bool = False
    explain: Callable[[SettingsT], str | None] | None = None
