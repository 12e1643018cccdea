"""The controller registry is the one source of `controller.kind` and its settings tables."""

import subprocess
import sys

import pytest

from iap.control.base import OuterController
from iap.control.registry import CONTROLLER_KINDS, CONTROLLERS, controller_entry, make_controller
from iap.errors import ScenarioError
from iap.model.platform import PlatformModel
from iap.model.wrench_set import WrenchBounds
from iap.reference import reference_from_scenario
from iap.scenario.loader import load_scenario, with_overrides
from iap.scenario.schema import ControllerConfig


def test_the_controller_section_is_built_from_the_registry():
    fields = ControllerConfig.model_fields
    assert list(fields) == ["kind", "rate_hz", *CONTROLLER_KINDS]
    schema = ControllerConfig.model_json_schema()
    assert tuple(schema["properties"]["kind"]["enum"]) == CONTROLLER_KINDS
    defaults = ControllerConfig()
    for e in CONTROLLERS:
        assert fields[e.kind].description == e.description
        assert getattr(defaults, e.kind) == e.settings()  # the table's defaults are the model's
    assert defaults.kind == "geometric"


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
def test_every_kind_builds_through_its_factory(kind):
    sc = with_overrides(load_scenario("paper-flight"), **{"controller.kind": kind})
    model = PlatformModel.from_scenario(sc)
    bounds = WrenchBounds.from_limits(sc.limits, model.mass_total_kg, model.gravity_mps2)
    ctrl = make_controller(kind, sc, model, bounds, reference_from_scenario(sc, model.com_in_mp_m))
    assert isinstance(ctrl, OuterController) and ctrl.kind == kind
    assert controller_entry(kind).kind == kind


def test_an_unknown_kind_names_the_field():
    with pytest.raises(ScenarioError, match="controller.kind"):
        controller_entry("magic")
    with pytest.raises(ScenarioError, match=r"controller\.kind.*'pid' or 'lqr'"):
        with_overrides(load_scenario("paper-flight"), **{"controller.kind": "magic"})


@pytest.mark.parametrize(
    "first", ["iap.control.lqr", "iap.control.registry", "iap.scenario.schema", "iap.control.pid"]
)
def test_any_module_may_be_imported_first(first):
    """The schema imports the registry, the registry the controllers' settings: no cycle."""
    code = f"import {first}; from iap.scenario.loader import load_scenario; load_scenario('paper-flight')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
