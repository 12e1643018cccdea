"""The actuator-lag identification's cache: keyed on what the identification reads, so
the runs of a campaign (each with its own seed and initial state) identify once per
platform, and any input it does read identifies again."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import iap.control.actuator_lag as actuator_lag
from iap.campaign.sampling import CampaignSpec, build_run, sample_params
from iap.model.active_set import planning_model
from iap.scenario.loader import load_scenario, with_overrides


@pytest.fixture
def identifications(monkeypatch):
    """The identifications run (scenario, model), with an empty cache."""
    calls = []

    def fake_identify(scenario, model):
        calls.append((scenario, model))
        return actuator_lag.ActuatorLag(np.full(3, 0.05), np.full(3, 0.02), 0.0)

    monkeypatch.setattr(actuator_lag, "_CACHE", {})
    monkeypatch.setattr(actuator_lag, "_identify", fake_identify)
    return calls


def test_the_runs_of_a_campaign_identify_the_lag_once(identifications):
    base = load_scenario("paper-flight")
    spec = CampaignSpec(base.model_dump(mode="json"), 1, ("initial",), {})
    runs = [build_run(spec, i, sample_params(spec, i)).scenario for i in range(3)]
    assert len({r.simulation.seed for r in runs}) == 3  # the runs do differ
    assert len({tuple(r.initial.position_m) for r in runs}) == 3
    for sc in runs:
        actuator_lag.identify_actuator_lag(sc, planning_model(sc))
    assert len(identifications) == 1


@pytest.mark.parametrize(
    "override",
    [
        {"simulation.physics_step_s": 0.0005},
        {"simulation.joint_limit_stiffness_nm_per_rad": 80.0},
        {"sub_uav_control.natural_frequency_radps": 30.0},
        {"controller.rate_hz": 25.0},
    ],
)
def test_an_input_of_the_identification_identifies_again(identifications, override):
    base = load_scenario("paper-flight")
    actuator_lag.identify_actuator_lag(base, planning_model(base))
    changed = with_overrides(base, **override)
    actuator_lag.identify_actuator_lag(changed, planning_model(changed))
    assert len(identifications) == 2


def test_another_model_for_the_same_scenario_identifies_again(identifications):
    sc = load_scenario("paper-flight")
    model = planning_model(sc)
    heavier = dataclasses.replace(model, mp_mass_kg=model.mp_mass_kg * 1.1)
    actuator_lag.identify_actuator_lag(sc, model)
    actuator_lag.identify_actuator_lag(sc, heavier)
    actuator_lag.identify_actuator_lag(sc, model)
    assert len(identifications) == 2
