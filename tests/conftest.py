"""Shared fixtures: small platforms built from the paper's prototype numbers."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# results computed in a test (some with monkeypatched computations) stay in the test:
# tests/test_disk_cache.py turns the disk cache on for itself
os.environ["IAP_NO_DISK_CACHE"] = "1"

from iap.model.platform import PlatformModel  # noqa: E402
from iap.scenario.schema import PlatformSpec, SubUavSpec  # noqa: E402

QUAD_INERTIA = ((0.015, 0.0, 0.0), (0.0, 0.015, 0.0), (0.0, 0.0, 0.028))
PLATE_INERTIA = ((0.03, 0.0, 0.0), (0.0, 0.03, 0.0), (0.0, 0.0, 0.05))


def make_model(
    joints_m, masses_kg=None, gravity_mps2=9.81, thrust_min_n=0.5, thrust_max_n=35.0, tau_s=0.03
) -> PlatformModel:
    masses = masses_kg or [1.58] * len(joints_m)
    subs = [
        SubUavSpec(
            position_m=tuple(j),
            mass_kg=m,
            inertia_kgm2=QUAD_INERTIA,
            thrust_min_n=thrust_min_n,
            thrust_max_n=thrust_max_n,
            joint_cone_deg=55.0,
            motor_time_constant_s=tau_s,
        )
        for j, m in zip(joints_m, masses, strict=True)
    ]
    return PlatformModel.from_specs(
        PlatformSpec(mass_kg=1.5, inertia_kgm2=PLATE_INERTIA), subs, gravity_mps2
    )


def star_joints(n: int, radius_m: float = 0.5) -> list[tuple[float, float, float]]:
    a = 2 * np.pi * np.arange(n) / n
    return [(radius_m * np.cos(x), radius_m * np.sin(x), 0.0) for x in a]


@pytest.fixture
def star3() -> PlatformModel:
    return make_model(star_joints(3))


@pytest.fixture
def skewed4() -> PlatformModel:
    """Asymmetric layout and masses, so w_c != 0 and M_t has products of inertia."""
    return make_model(
        [(0.5, 0.1, 0.0), (-0.3, 0.45, 0.05), (-0.2, -0.5, -0.02), (0.1, -0.1, 0.1)],
        masses_kg=[1.58, 1.2, 2.0, 0.9],
    )
