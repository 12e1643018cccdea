"""The setpoint link: what the allocation's setpoints become at the sub-UAVs.

The loop talks to one interface, :class:`SetpointLink`:

- :meth:`~SetpointLink.command` at every outer step, with the allocation's new
  setpoints (thrust T_i in N, attitude R_i world from body);
- :meth:`~SetpointLink.deliver` at every physics chunk (every loop instant), with the
  plant and its state (the link reads the sub-UAVs' telemetry from them): what each
  sub-UAV's attitude loop and thrust track until the next chunk;
- :meth:`~SetpointLink.finish` once at the end: the link's part of summary.json
  (``"bus"``), None when it has nothing to report.

Implementations: :class:`IdealLink` (the sub-UAVs get the allocation's setpoints at
once), :class:`iap.bus.link.BusLink` (over the Swarmlink bus, with a ``[bus]`` table;
:func:`link_from_scenario` chooses between them) and :class:`MirroredLink`, which
wraps either and hands every outer step's setpoints to a mirror as well (``iap
px4-bridge`` sends them to PX4 vehicles, :mod:`iap.px4.run`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

from iap.model.types import FloatArray

if TYPE_CHECKING:
    from iap.allocation.base import Allocator
    from iap.dynamics.full_plant import FullPlant, PlantState
    from iap.faults.reconfigure import Reconfiguration
    from iap.model.platform import PlatformModel
    from iap.scenario.schema import Scenario

#: ``mirror(t_s, R_cmd (n, 3, 3), thrust_n (n,))``: one outer step's setpoints
SetpointMirror = Callable[[float, FloatArray, FloatArray], None]


class SetpointLink(Protocol):
    """Carries the allocation's setpoints to the sub-UAVs (the loop's one interface)."""

    def command(self, t_s: float, thrust_n: FloatArray, R_cmd: FloatArray) -> None:
        """The allocation's setpoints at outer step t_s: thrust (n,) in N, attitude
        commands (n, 3, 3), world from sub-UAV body."""

    def deliver(
        self, t_s: float, plant: FullPlant, state: PlantState
    ) -> tuple[FloatArray, FloatArray]:
        """What the sub-UAVs apply from loop instant t_s on: (thrust (n,) N, R (n, 3, 3)).
        ``plant``, ``state``: the full plant and its state now (the link's telemetry)."""

    def finish(self, t_end_s: float) -> dict[str, Any] | None:
        """End of the run at t_end_s (s): the summary.json "bus" part, or None."""


class IdealLink:
    """The sub-UAVs apply the latest setpoints of the allocation at once, unchanged
    (the loop commands before it first delivers: t = 0 is an outer step)."""

    def __init__(self) -> None:
        self._thrust_n: FloatArray | None = None
        self._R_cmd: FloatArray | None = None

    def command(self, t_s: float, thrust_n: FloatArray, R_cmd: FloatArray) -> None:
        self._thrust_n, self._R_cmd = thrust_n, R_cmd

    def deliver(
        self, t_s: float, plant: FullPlant, state: PlantState
    ) -> tuple[FloatArray, FloatArray]:
        if self._thrust_n is None or self._R_cmd is None:
            raise RuntimeError("IdealLink.deliver before its first command")
        return self._thrust_n, self._R_cmd

    def finish(self, t_end_s: float) -> None:
        return None


class MirroredLink:
    """``inner`` carries the setpoints to the simulated sub-UAVs, unchanged; every outer
    step's setpoints (the allocation's, as commanded, not what ``inner`` delivers) also
    go to ``mirror`` (e.g. PX4 vehicles over MAVLink), before ``inner`` gets them."""

    def __init__(self, inner: SetpointLink, mirror: SetpointMirror) -> None:
        self.inner, self.mirror = inner, mirror

    def command(self, t_s: float, thrust_n: FloatArray, R_cmd: FloatArray) -> None:
        self.mirror(t_s, R_cmd, thrust_n)
        self.inner.command(t_s, thrust_n, R_cmd)

    def deliver(
        self, t_s: float, plant: FullPlant, state: PlantState
    ) -> tuple[FloatArray, FloatArray]:
        return self.inner.deliver(t_s, plant, state)

    def finish(self, t_end_s: float) -> dict[str, Any] | None:
        return self.inner.finish(t_end_s)


def link_from_scenario(
    sc: Scenario,
    model: PlatformModel,
    step_s: float,
    allocator: Allocator,
    reconfiguration: Reconfiguration,
) -> SetpointLink:
    """The scenario's link: a :class:`~iap.bus.link.BusLink` with a ``[bus]`` table
    (stepped every ``step_s`` seconds; failed sub-UAVs are excluded from ``allocator``
    through ``reconfiguration``), else an :class:`IdealLink`. ``model``: the controller
    side's platform model."""
    if sc.bus is None:
        return IdealLink()
    from iap.bus.link import BusLink

    return BusLink(sc.bus, model, step_s, sc.simulation.seed, allocator, reconfiguration)
