"""The speed bound at the plant when the controller's model is wrong: two starts of the
mismatch campaign (``--randomize initial,mismatch,disturbance``, seed 1) that broke it
before the observer estimated the thrust-to-mass error and the body-fixed force
(iap.control.force_split; docs/campaigns.md, fourth pass).

- start 17: plant 12 % lighter than the controller believes, thrust gain 0.957, a
  2.6 N body-fixed wind; 2.164 m/s with a world-frame estimate held over the horizon.
- start 224: thrust gain 0.934, plant 16 % lighter, little wind; 2.068 m/s before, and
  2.30 m/s with world- and body-fixed parts but no gain error (the mass error's
  residual while accelerating was learnt into the wrong part).
"""

from __future__ import annotations

import pytest

from iap.analysis.runner import simulate
from iap.campaign.sampling import CampaignSpec, build_run
from iap.scenario.loader import load_scenario

GROUPS = ("initial", "mismatch", "disturbance")


@pytest.mark.parametrize("start", [17, 224])
def test_mismatch_start_keeps_the_speed_bound_at_the_plant(start):
    base = load_scenario("paper-flight")
    spec = CampaignSpec(base.model_dump(mode="json"), 1, GROUPS, {})
    run = build_run(spec, start)
    summary, _ = simulate(run.scenario, plots=False, controller_scenario=run.controller_scenario)
    v_max = base.limits.speed_max_mps
    assert summary["converged"]
    assert summary["max_speed_mps"] <= v_max + 0.01
    assert summary["max_input_violation"] <= 0.01
