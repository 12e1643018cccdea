"""Controller kinds by name: the one place the scenario's `[controller] kind` is resolved."""

from __future__ import annotations

from iap.control.base import OuterController
from iap.errors import ScenarioError


def make_controller(kind: str, scenario, model, bounds) -> OuterController:
    """Build the outer controller ``kind`` with the scenario's settings for it."""
    if kind == "gmpc":
        from iap.control.gmpc.controller import GmpcController

        return GmpcController(model, bounds, scenario)
    if kind == "geometric":
        from iap.control.geometric import GeometricController

        return GeometricController(
            model, bounds, scenario.controller.geometric, scenario.limits.speed_max_mps
        )
    if kind == "pid":
        from iap.control.pid import PidController

        return PidController(model, bounds, scenario.controller.pid)
    raise ScenarioError("controller.kind", f"one of {CONTROLLER_KINDS}", kind)


CONTROLLER_KINDS = ("gmpc", "geometric", "pid")
