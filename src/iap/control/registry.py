"""Outer controllers by kind: the one list the scenario's ``[controller]`` section is built from.

Each entry pairs a settings model (the ``[controller.<kind>]`` table) with a factory of
one signature, ``factory(settings, model, bounds, context)`` (iap.control.base). The
schema derives ``controller.kind`` and the settings tables from :data:`CONTROLLERS`;
``iap compare`` and the docs take each controller's one-line description from it.
Adding a controller: one module that exports a :class:`ControllerEntry`, one line here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from iap.control import geometric, lqr, pid
from iap.control.base import (
    ControllerContext,
    ControllerEntry,
    OuterController,
    controller_section,
)
from iap.control.gmpc.settings import GmpcConfig
from iap.errors import ScenarioError
from iap.reference import ReferenceSource

if TYPE_CHECKING:
    from iap.model.platform import PlatformModel
    from iap.model.wrench_set import WrenchBounds
    from iap.scenario.schema import Scenario


def _make_gmpc(
    settings: GmpcConfig, model: PlatformModel, bounds: WrenchBounds, context: ControllerContext
) -> OuterController:
    """gmpc reads its settings and the terminal laws' gains from the whole scenario."""
    from iap.control.gmpc.controller import GmpcController  # heavy (CasADi): on demand

    return GmpcController(model, bounds, context.scenario, context.reference)


GMPC = ControllerEntry(
    kind="gmpc",
    settings=GmpcConfig,
    factory=_make_gmpc,
    description="The paper's geometric MPC (8) on SO(3) x R^3, with U, the speed and tilt "
    "bounds, obstacles and terminal sets (docs/gmpc.md)",
    knows_speed_bound=True,
)

#: Every registered controller, in the order of --help and of `iap compare`'s columns.
CONTROLLERS: tuple[ControllerEntry[Any], ...] = (GMPC, geometric.ENTRY, pid.ENTRY, lqr.ENTRY)

CONTROLLER_KINDS = tuple(e.kind for e in CONTROLLERS)
_BY_KIND = {e.kind: e for e in CONTROLLERS}


def controller_entry(kind: str) -> ControllerEntry[Any]:
    """The registry entry of ``kind``; another kind is a ScenarioError on controller.kind."""
    if kind not in _BY_KIND:
        raise ScenarioError("controller.kind", f"one of {CONTROLLER_KINDS}", kind)
    return _BY_KIND[kind]


def make_controller(
    kind: str,
    scenario: Scenario,
    model: PlatformModel,
    bounds: WrenchBounds,
    reference: ReferenceSource,
) -> OuterController:
    """Build the outer controller ``kind`` from its ``[controller.<kind>]`` table;
    ``reference``: the scenario's target as the loop built it."""
    entry = controller_entry(kind)
    rate_hz = controller_section(scenario).rate_hz
    context = ControllerContext(rate_hz, scenario.limits, reference, scenario)
    return entry.factory(getattr(scenario.controller, kind), model, bounds, context)
