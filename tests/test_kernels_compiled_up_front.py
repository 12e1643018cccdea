"""The numba kernels on a flight's path are compiled (or loaded from numba's cache)
when the controller, the allocator and the fault detector are built, never inside a
step: a kernel compiled on its first call stalls that step by 0.1-0.3 s (issue 11;
seen as one 270 ms step in `iap bench mpc`). Checked in a fresh interpreter, where no
earlier test has compiled anything."""

from __future__ import annotations

import json
import subprocess
import sys

SCRIPT = """
import json
from iap.control import force_split
from iap.control.gmpc import warm_start, working_set
from iap.faults import motor_detector
from iap import so3_kernels
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation

kernels = {
    "residuals": working_set._residuals_into,
    "scores": working_set._padded_scores_into,
    "chosen": working_set._chosen_into,
    "swaps": working_set._swaps_into,
    "missing": working_set._missing_into,
    "gather": working_set._gather_into,
    "shift": warm_start._shifted_into,
    "kalman": force_split._kalman_update,
    "detector": motor_detector._detector_step,
    "minimal_rotations": so3_kernels.minimal_rotations_from_e3_into,
}
sim = Simulation(with_overrides(load_scenario("paper-flight"), duration_s=1.0))
built = {name: len(k.signatures) for name, k in kernels.items()}
sim.run()
flown = {name: len(k.signatures) for name, k in kernels.items()}
print(json.dumps({"built": built, "flown": flown, "detector": sim.detector is not None}))
"""


def test_no_kernel_of_a_gmpc_flight_compiles_inside_a_step():
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    seen = json.loads(r.stdout.strip().splitlines()[-1])
    assert seen["detector"]  # paper-flight runs the motor-fault detector
    assert all(n > 0 for n in seen["built"].values()), seen["built"]
    assert seen["flown"] == seen["built"]
