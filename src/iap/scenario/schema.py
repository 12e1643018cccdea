"""Typed, validated scenario: what a TOML scenario file may contain.

Field names are a contract (see the README's scenario section). Units are in the
names; frames: world is NED (z down, gravity +z), body frames are FRD. Positions of
sub-UAV joints are in the MP frame {F2} (origin at the MP's centre of mass).
Rotation vectors are world-from-body, in rad.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
PositiveFloat = Annotated[float, Field(gt=0.0)]
NonNegFloat = Annotated[float, Field(ge=0.0)]


class _Strict(BaseModel):
    """Unknown fields are errors; NaN and infinities are rejected everywhere."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def cross_field_error(field: str, expected: str, got: object) -> PydanticCustomError:
    """A check across fields: names its own field and value (the loader reports them)."""
    return PydanticCustomError(
        "cross_field", "{expected}", {"field": field, "expected": expected, "got": got}
    )


def _check_inertia(value: Mat3) -> Mat3:
    J = np.array(value, dtype=float)
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(J).max()))):
        raise ValueError("a symmetric 3x3 matrix")
    eig = np.linalg.eigvalsh(J)
    if eig.min() <= 0.0:
        raise ValueError(f"a positive definite matrix (eigenvalues {np.round(eig, 6).tolist()})")
    return value


Inertia = Annotated[Mat3, AfterValidator(_check_inertia)]


class PlatformSpec(_Strict):
    """The mission platform (MP) alone, with its avionics."""

    mass_kg: PositiveFloat
    inertia_kgm2: Inertia  # about the MP's centre of mass, in {F2}


class SubUavSpec(_Strict):
    """One sub-UAV (a quadrotor) on a passive spherical joint at its centre of mass."""

    position_m: Vec3  # joint (= sub-UAV centre of mass) in {F2}
    mass_kg: PositiveFloat
    inertia_kgm2: Inertia  # about its own centre of mass, in its body frame
    thrust_min_n: NonNegFloat
    thrust_max_n: PositiveFloat
    joint_cone_deg: Annotated[float, Field(gt=0.0, lt=90.0)]  # half-angle of the joint cone
    motor_time_constant_s: NonNegFloat  # first-order thrust lag; 0 = none
    torque_max_nm: PositiveFloat = 2.0  # per body axis; assumption: 450 mm class, 30 N

    @model_validator(mode="after")
    def _thrust_range(self) -> SubUavSpec:
        if self.thrust_min_n > self.thrust_max_n:
            raise cross_field_error(
                "thrust_min_n",
                f"at most thrust_max_n = {self.thrust_max_n}",
                self.thrust_min_n,
            )
        return self


class InitialState(_Strict):
    position_m: Vec3 = (0.0, 0.0, 0.0)  # MP centre of mass, world (NED)
    attitude_rotvec_rad: Vec3 = (0.0, 0.0, 0.0)  # world from body
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)  # world
    angular_velocity_radps: Vec3 = (0.0, 0.0, 0.0)  # body


class TargetState(_Strict):
    position_m: Vec3  # MP centre of mass, world (NED)
    attitude_rotvec_rad: Vec3 = (0.0, 0.0, 0.0)  # world from body


class Limits(_Strict):
    """The admissible wrench set U of eq. (6) and the state constraints of (8)."""

    torque_norm_max_nm: PositiveFloat  # tau_m
    force_horizontal_max_n: PositiveFloat  # F_m,h
    force_vertical_max_n: PositiveFloat  # F_m,z, about hover
    force_frame: Literal["world", "body"] = "world"  # see docs/conventions.md
    speed_max_mps: PositiveFloat
    tilt_max_deg: Annotated[float, Field(gt=0.0, lt=90.0)]


class Obstacle(_Strict):
    center_m: Vec3  # world (NED)
    radius_m: PositiveFloat


class Disturbance(_Strict):
    """External disturbance on the MP, in the MP body frame (seeded by `seed`)."""

    force_constant_n: Vec3 = (0.0, 0.0, 0.0)
    torque_constant_nm: Vec3 = (0.0, 0.0, 0.0)
    # Random walk: each component's increment over dt has std sigma * sqrt(dt);
    # the walk is mean-reverting with time constant walk_time_constant_s.
    force_random_walk_n_per_sqrt_s: NonNegFloat = 0.0
    torque_random_walk_nm_per_sqrt_s: NonNegFloat = 0.0
    walk_time_constant_s: PositiveFloat = 5.0
    # Gusts: Poisson arrivals; each a (1 - cos) pulse of random direction.
    gust_rate_per_s: NonNegFloat = 0.0
    gust_force_peak_n: NonNegFloat = 0.0
    gust_torque_peak_nm: NonNegFloat = 0.0
    gust_duration_s: PositiveFloat = 1.0


class GeometricGains(_Strict):
    """Gains of the terminal laws (9), (10), (13), (14)."""

    k1_per_s: PositiveFloat = 2.0  # (9):  w_d = -k1 e_R
    k2_per_s: PositiveFloat = 6.0  # (10): angular-rate error decay
    k3_per_s: PositiveFloat = 0.8  # (13): v_d = -k3 p_e
    k4_per_s: PositiveFloat = 3.0  # (14): velocity error decay
    # Not in the paper: cap |v_d| at speed_max_mps so the stand-alone law respects it.
    saturate_velocity: bool = True


class ControllerConfig(_Strict):
    kind: Literal["geometric"] = "geometric"
    rate_hz: PositiveFloat = 50.0  # outer loop (paper: MPC 50-100 Hz)
    geometric: GeometricGains = GeometricGains()


class SubUavControl(_Strict):
    """Each sub-UAV's own geometric attitude loop (PX4-like)."""

    rate_hz: PositiveFloat = 250.0  # PX4 attitude loop runs at a few hundred Hz
    natural_frequency_radps: PositiveFloat = 25.0
    damping_ratio: PositiveFloat = 0.9


class SimulationConfig(_Strict):
    physics_step_s: PositiveFloat = 0.001
    gravity_mps2: NonNegFloat = 9.81
    seed: int = 0
    # Stop as diverged once position error or speed exceed these.
    divergence_position_error_m: PositiveFloat = 100.0
    divergence_speed_mps: PositiveFloat = 50.0
    # Cone-limit contact: torsional spring-damper acting between sub-UAV and MP.
    joint_limit_stiffness_nm_per_rad: PositiveFloat = 50.0
    joint_limit_damping_nms_per_rad: NonNegFloat = 0.5


class Scenario(_Strict):
    name: str
    description: str = ""
    duration_s: PositiveFloat
    platform: PlatformSpec
    sub_uav: list[SubUavSpec] = Field(min_length=3)
    initial: InitialState = InitialState()
    target: TargetState
    limits: Limits
    obstacle: list[Obstacle] = []
    disturbance: Disturbance = Disturbance()
    controller: ControllerConfig = ControllerConfig()
    sub_uav_control: SubUavControl = SubUavControl()
    simulation: SimulationConfig = SimulationConfig()

    @model_validator(mode="after")
    def _target_within_tilt(self) -> Scenario:
        from iap.so3 import matrix_from_rotvec, tilt_rad

        rv = self.target.attitude_rotvec_rad
        tilt_deg = math.degrees(tilt_rad(matrix_from_rotvec(rv)))
        if tilt_deg > self.limits.tilt_max_deg:
            raise cross_field_error(
                "target.attitude_rotvec_rad",
                f"an attitude that tilts the MP by at most limits.tilt_max_deg = "
                f"{self.limits.tilt_max_deg}",
                f"{list(rv)} (tilt {tilt_deg:.2f} deg)",
            )
        return self
