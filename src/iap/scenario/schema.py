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
from pydantic import AfterValidator, Field, Strict, create_model, model_validator
from pydantic_core import PydanticCustomError

from iap.fields import MAX_ABS as MAX_ABS  # part of the schema's contract
from iap.fields import (
    NonNegFloat,
    Number,
    PositiveFloat,
    StrictBool,
)
from iap.fields import StrictModel as _Strict

#: Longest duration_s (s): the trajectory is logged at the outer rate, so an unbounded
#: duration fills the disk (1 h at 50 Hz: 180 000 rows, ~200 MB of CSV).
MAX_DURATION_S = 3600.0
#: Physics step bounds (s): below 1e-5 s a run takes days; above 0.02 s it is not a
#: simulation of the sub-UAVs' attitude dynamics any more.
PHYSICS_STEP_MIN_S, PHYSICS_STEP_MAX_S = 1.0e-5, 0.02
#: The thrust lag is integrated by RK4, stable for dt / tau <= 2.785 (real axis); the
#: step is refused beyond this (with a margin): physics_step_s <= 2.5 motor_time_constant_s.
MOTOR_LAG_STEP_RATIO = 2.5
#: Seeds: numpy's SeedSequence takes any non-negative integer; bounded to 63 bits.
SEED_MAX = 2**63 - 1

Vec3 = tuple[Number, Number, Number]
Mat3 = tuple[Vec3, Vec3, Vec3]
Angle90 = Annotated[float, Strict(), Field(gt=0.0, lt=90.0)]  # deg, open interval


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
    # a rigid body's principal moments obey the triangle inequality (J1 <= J2 + J3, ...)
    if 2.0 * eig.max() > eig.sum() * (1.0 + 1e-9):
        raise ValueError(
            "principal moments that satisfy the triangle inequality, each at most the sum "
            f"of the other two (a rigid body; principal moments {np.round(eig, 6).tolist()})"
        )
    return value


Inertia = Annotated[Mat3, AfterValidator(_check_inertia)]


class PlatformSpec(_Strict):
    """The mission platform (MP) alone, with its avionics."""

    mass_kg: Annotated[
        PositiveFloat, Field(description="Mass of the mission platform (MP) with its avionics [kg]")
    ]
    inertia_kgm2: Annotated[
        Inertia, Field(description="MP inertia about its centre of mass, in {F2} [kg m^2]")
    ]


class SubUavSpec(_Strict):
    """One sub-UAV (a quadrotor) on a passive spherical joint at its centre of mass."""

    position_m: Annotated[
        Vec3, Field(description="Joint (= the sub-UAV's centre of mass) in the MP frame {F2} [m]")
    ]
    mass_kg: Annotated[PositiveFloat, Field(description="Mass of the sub-UAV [kg]")]
    inertia_kgm2: Annotated[
        Inertia,
        Field(description="Inertia about its own centre of mass, in its body frame [kg m^2]"),
    ]
    thrust_min_n: Annotated[
        NonNegFloat, Field(description="Smallest thrust the sub-UAV produces [N]")
    ]
    thrust_max_n: Annotated[
        PositiveFloat, Field(description="Largest thrust the sub-UAV produces [N]")
    ]
    joint_cone_deg: Annotated[
        Angle90,
        Field(
            description="Half-angle of the joint cone (tilt of the sub-UAV against the MP) [deg]"
        ),
    ]
    motor_time_constant_s: Annotated[
        NonNegFloat, Field(description="First-order thrust lag time constant; 0 = none [s]")
    ]
    torque_max_nm: Annotated[
        PositiveFloat,
        Field(description="Largest torque per body axis (assumption: 450 mm class, 30 N) [N m]"),
    ] = 2.0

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
    position_m: Annotated[
        Vec3, Field(description="Start position of the MP centre of mass, world NED [m]")
    ] = (0.0, 0.0, 0.0)
    attitude_rotvec_rad: Annotated[
        Vec3, Field(description="Start attitude, world from body, as a rotation vector [rad]")
    ] = (0.0, 0.0, 0.0)
    velocity_mps: Annotated[Vec3, Field(description="Start velocity, world [m/s]")] = (
        0.0,
        0.0,
        0.0,
    )
    angular_velocity_radps: Annotated[
        Vec3, Field(description="Start angular velocity, body [rad/s]")
    ] = (0.0, 0.0, 0.0)
    settled: Annotated[
        bool,
        Field(
            description=(
                "The platform held this pose before t = 0 (as after a stabilised take-off): "
                "the sub-UAVs apply the wrench that holds it against gravity and the "
                "constant disturbance with the plant's mass and thrust gain, and the "
                "controller starts from the command it was sending (estimators and "
                "integrators converged). false: a cold start, the sub-UAVs at the model's "
                "hover thrust and the estimators at zero"
            )
        ),
    ] = True


class Waypoint(_Strict):
    t_s: Annotated[
        NonNegFloat, Field(description="Time of the waypoint from the start of the run [s]")
    ]
    position_m: Annotated[Vec3, Field(description="Offset from [target] position_m, world NED [m]")]
    attitude_rotvec_rad: Annotated[
        Vec3, Field(description="Attitude R = R_target exp(rotvec^), as a rotation vector [rad]")
    ] = (0.0, 0.0, 0.0)


class TargetTrajectory(_Strict):
    """A time-varying target, relative to the [target] pose (docs/gmpc.md).

    - "waypoints": position by a clamped cubic spline, attitude by a rotation spline
      (scipy), held before the first and after the last waypoint;
    - "figure_eight": horizontal lemniscate of Gerono around the target position,
      p = (a_x sin(w t), a_y sin(2 w t)), w = 2 pi / period_s, with the attitude
      R_target exp(roll e1) exp(pitch e2) exp(yaw e3), each angle
      amplitude sin(2 pi t / period) on its own schedule.
    Amplitudes ramp in smoothly (quintic) over ramp_s so the start is at rest.
    """

    kind: Annotated[
        Literal["waypoints", "figure_eight"],
        Field(
            description="waypoints (splines through them) or figure_eight (a lemniscate of Gerono)"
        ),
    ]
    waypoints: Annotated[
        list[Waypoint],
        Field(description="The waypoints (kind waypoints; at least two, t_s strictly increasing)"),
    ] = []
    amplitude_m: Annotated[
        tuple[Number, Number],
        Field(description="Figure-eight amplitudes a_x, a_y along world x and y [m]"),
    ] = (3.0, 1.5)
    period_s: Annotated[PositiveFloat, Field(description="Period of one figure-eight lap [s]")] = (
        20.0
    )
    attitude_amplitude_deg: Annotated[
        Vec3, Field(description="Roll, pitch, yaw amplitudes of the attitude schedule [deg]")
    ] = (0.0, 0.0, 0.0)
    attitude_period_s: Annotated[
        tuple[PositiveFloat, PositiveFloat, PositiveFloat],
        Field(description="Periods of the roll, pitch, yaw schedules [s]"),
    ] = (10.0, 10.0, 10.0)
    ramp_s: Annotated[
        NonNegFloat,
        Field(description="Time over which the amplitudes ramp in (quintic), from rest [s]"),
    ] = 3.0

    @model_validator(mode="after")
    def _waypoints_ordered(self) -> TargetTrajectory:
        if self.kind == "waypoints":
            times = [w.t_s for w in self.waypoints]
            if len(times) < 2 or any(b <= a for a, b in zip(times, times[1:], strict=False)):
                raise cross_field_error(
                    "target.trajectory.waypoints",
                    "at least two waypoints with strictly increasing t_s",
                    times,
                )
        return self


class TargetState(_Strict):
    position_m: Annotated[
        Vec3, Field(description="Target position of the MP centre of mass, world NED [m]")
    ]
    attitude_rotvec_rad: Annotated[
        Vec3, Field(description="Target attitude, world from body, as a rotation vector [rad]")
    ] = (0.0, 0.0, 0.0)
    trajectory: Annotated[
        TargetTrajectory | None,
        Field(description="A time-varying target around this pose; absent: a constant target"),
    ] = None


class Limits(_Strict):
    """The admissible wrench set U of eq. (6) and the state constraints of (8)."""

    torque_norm_max_nm: Annotated[
        PositiveFloat,
        Field(description="tau_m of eq. (6): bound on the torque norm ||tau0|| [N m]"),
    ]
    force_horizontal_max_n: Annotated[
        PositiveFloat, Field(description="F_m,h of eq. (6): bound on the horizontal force [N]")
    ]
    force_vertical_max_n: Annotated[
        PositiveFloat,
        Field(description="F_m,z of eq. (6): bound on the vertical force about hover [N]"),
    ]
    force_frame: Annotated[
        Literal["world", "body"],
        Field(
            description="Frame of U's force bounds: world (default) or body (docs/conventions.md)"
        ),
    ] = "world"
    speed_max_mps: Annotated[
        PositiveFloat, Field(description="Speed bound ||v|| <= v_max of (8) [m/s]")
    ]
    tilt_max_deg: Annotated[Angle90, Field(description="Largest tilt of the MP from level [deg]")]


class Obstacle(_Strict):
    center_m: Annotated[Vec3, Field(description="Centre of the spherical obstacle, world NED [m]")]
    radius_m: Annotated[PositiveFloat, Field(description="Radius of the obstacle [m]")]


class Disturbance(_Strict):
    """External disturbance on the MP, in the MP body frame (seeded by `seed`)."""

    force_constant_n: Annotated[
        Vec3, Field(description="Constant force on the MP, body frame [N]")
    ] = (0.0, 0.0, 0.0)
    torque_constant_nm: Annotated[
        Vec3, Field(description="Constant torque on the MP, body frame [N m]")
    ] = (0.0, 0.0, 0.0)
    # Random walk: each component's increment over dt has std sigma * sqrt(dt);
    # the walk is mean-reverting with time constant walk_time_constant_s.
    force_random_walk_n_per_sqrt_s: Annotated[
        NonNegFloat, Field(description="Random-walk intensity of the force [N/sqrt(s)]")
    ] = 0.0
    torque_random_walk_nm_per_sqrt_s: Annotated[
        NonNegFloat, Field(description="Random-walk intensity of the torque [N m/sqrt(s)]")
    ] = 0.0
    walk_time_constant_s: Annotated[
        PositiveFloat, Field(description="Mean-reversion time constant of the random walks [s]")
    ] = 5.0
    # Gusts: Poisson arrivals; each a (1 - cos) pulse of random direction.
    gust_rate_per_s: Annotated[
        NonNegFloat, Field(description="Mean rate of gusts (Poisson arrivals) [1/s]")
    ] = 0.0
    gust_force_peak_n: Annotated[
        NonNegFloat, Field(description="Peak force of a gust, random direction [N]")
    ] = 0.0
    gust_torque_peak_nm: Annotated[
        NonNegFloat, Field(description="Peak torque of a gust, random direction [N m]")
    ] = 0.0
    gust_duration_s: Annotated[
        PositiveFloat, Field(description="Duration of one (1 - cos) gust pulse [s]")
    ] = 1.0


def _controller_config() -> type[_Strict]:
    """The ``[controller]`` section, from the registry (iap.control.registry): ``kind`` is
    one of the registered kinds, and each kind has its ``[controller.<kind>]`` table
    with its settings model's defaults (every table is always there: gmpc also reads the
    geometric gains of its terminal laws)."""
    from iap.control.registry import CONTROLLER_KINDS, CONTROLLERS

    tables = {
        e.kind: (Annotated[e.settings, Field(description=e.description)], e.settings())
        for e in CONTROLLERS
    }
    kinds = ", ".join(CONTROLLER_KINDS)
    return create_model(
        "ControllerConfig",
        __base__=_Strict,
        __module__=__name__,
        kind=(
            Annotated[
                Literal[CONTROLLER_KINDS],
                Field(description=f"Outer controller: {kinds} (iap.control.registry)"),
            ],
            "geometric",
        ),
        rate_hz=(
            Annotated[
                PositiveFloat, Field(description="Outer loop rate (paper: MPC 50-100 Hz) [Hz]")
            ],
            50.0,
        ),
        **tables,
    )


ControllerConfig = _controller_config()


class AllocationConfig(_Strict):
    """How u0 becomes per-sub-UAV thrust vectors (iap.allocation)."""

    # "constrained": inside every joint cone and thrust range (SOCP, the exact wrench
    # whenever it is producible); "min_norm": the paper's eq. (7), which ignores them.
    kind: Annotated[
        Literal["constrained", "min_norm"],
        Field(
            description="constrained (inside every cone and thrust range, SOCP) or min_norm (eq. 7)"
        ),
    ] = "constrained"
    # Weight of torque against force in the closest producible wrench, per (N m)^2
    # against per N^2: > 1 torque first (default), < 1 force first.
    torque_weight: Annotated[
        PositiveFloat,
        Field(
            description="Torque against force weight in the closest producible wrench [N^2/(N m)^2]"
        ),
    ] = 100.0
    # The allocation and the producible set keep every sub-UAV this far inside its joint
    # cone: its thrust axis overshoots the command while it trails the turning MP
    # (iap.model.active_set.planning_model; docs/gmpc.md "Joint-cone margin").
    cone_margin_deg: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, le=30.0)],
        Field(description="Margin inside each joint cone that allocation and plan keep [deg]"),
    ] = 3.0


class SubUavControl(_Strict):
    """Each sub-UAV's own geometric attitude loop (PX4-like)."""

    rate_hz: Annotated[
        PositiveFloat,
        Field(description="Rate of each sub-UAV's attitude loop (PX4: a few hundred Hz) [Hz]"),
    ] = 250.0
    natural_frequency_radps: Annotated[
        PositiveFloat, Field(description="Natural frequency of the attitude loop [rad/s]")
    ] = 25.0
    damping_ratio: Annotated[
        PositiveFloat, Field(description="Damping ratio of the attitude loop [-]")
    ] = 0.9


class SimulationConfig(_Strict):
    physics_step_s: Annotated[
        Annotated[float, Strict(), Field(ge=PHYSICS_STEP_MIN_S, le=PHYSICS_STEP_MAX_S)],
        Field(description="Physics integration step [s]"),
    ] = 0.001
    gravity_mps2: Annotated[
        NonNegFloat, Field(description="Gravitational acceleration, along world +z (NED) [m/s^2]")
    ] = 9.81
    seed: Annotated[
        Annotated[int, Strict(), Field(ge=0, le=SEED_MAX)],
        Field(description="Seed of every random draw (disturbances, bus faults) [-]"),
    ] = 0
    # Stop as diverged once position error or speed exceed these.
    divergence_position_error_m: Annotated[
        PositiveFloat, Field(description="Stop as diverged beyond this position error [m]")
    ] = 100.0
    divergence_speed_mps: Annotated[
        PositiveFloat, Field(description="Stop as diverged beyond this speed [m/s]")
    ] = 50.0
    # Cone-limit contact: torsional spring-damper acting between sub-UAV and MP.
    joint_limit_stiffness_nm_per_rad: Annotated[
        PositiveFloat, Field(description="Stiffness of the cone-limit contact spring [N m/rad]")
    ] = 50.0
    joint_limit_damping_nms_per_rad: Annotated[
        NonNegFloat, Field(description="Damping of the cone-limit contact [N m s/rad]")
    ] = 0.5
    # Actuator gain of the plant: each sub-UAV produces thrust_gain x its command (then
    # saturates). 1.0 = exact; campaigns vary it as a controller/plant mismatch.
    thrust_gain: Annotated[
        PositiveFloat,
        Field(description="Plant actuator gain: thrust = gain x command, then saturation [-]"),
    ] = 1.0


class BusFaults(_Strict):
    """Faults injected on the in-loop Swarmlink bus (docs/swarmlink.md, "Faults")."""

    # every node loses each frame it receives independently with this probability
    rx_loss_probability: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, lt=1.0)],
        Field(description="Probability that a node loses each frame it receives [-]"),
    ] = 0.0
    # bursts (Gilbert-Elliott, per receiver): enter the bad state (all frames lost) with
    # this probability per frame, leave it with burst_exit_probability (mean 1/p frames)
    burst_enter_probability: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, le=1.0)],
        Field(description="Per-frame probability of entering a loss burst (Gilbert-Elliott) [-]"),
    ] = 0.0
    burst_exit_probability: Annotated[
        Annotated[float, Strict(), Field(gt=0.0, le=1.0)],
        Field(description="Per-frame probability of leaving a loss burst (mean 1/p frames) [-]"),
    ] = 0.25
    # bit errors on the wire: error frames and retransmissions (fault confinement)
    bit_error_rate: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, lt=1e-2)],
        Field(description="Bit error rate on the wire: error frames, retransmissions [1/bit]"),
    ] = 0.0
    # payload corruption that passes the CAN CRC (caught by plausibility checks or MAC)
    rx_corrupt_probability: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, le=1.0)],
        Field(description="Probability of payload corruption that passes the CAN CRC [-]"),
    ] = 0.0
    silent_sub_uav: Annotated[
        Annotated[int, Strict(), Field(ge=1)] | None,
        Field(description="Sub-UAV (number from 1) that falls silent; null: none [-]"),
    ] = None
    silent_from_s: Annotated[
        NonNegFloat, Field(description="When silent_sub_uav falls silent [s]")
    ] = 0.0
    master_silent_from_s: Annotated[
        NonNegFloat | None, Field(description="When the master falls silent; null: never [s]")
    ] = None
    # a transceiver fault: every transmission of this node fails during the window
    # (error frames -> TEC -> bus-off), "master" or a sub-UAV number from 1
    bus_off_node: Annotated[
        Literal["master"] | Annotated[int, Strict(), Field(ge=1)] | None,
        Field(description="Node with a transceiver fault: master, a sub-UAV number or null [-]"),
    ] = None
    bus_off_at_s: Annotated[
        NonNegFloat, Field(description="Start of the transceiver fault [s]")
    ] = 0.0
    bus_off_fault_s: Annotated[
        NonNegFloat, Field(description="Length of the transceiver fault window [s]")
    ] = 0.02
    bus_off_restart_s: Annotated[
        NonNegFloat, Field(description="Bus-off restart delay, like SocketCAN restart-ms [s]")
    ] = 0.01


class BusAuth(_Strict):
    """Per-frame MAC with a freshness counter (AUTOSAR SecOC style; CAN FD only)."""

    enabled: Annotated[StrictBool, Field(description="Authenticate every frame (CAN FD only)")] = (
        False
    )
    algorithm: Annotated[
        Literal["aes-cmac", "hmac-sha256"],
        Field(description="MAC algorithm: aes-cmac or hmac-sha256"),
    ] = "aes-cmac"
    mac_bytes: Annotated[
        Annotated[int, Strict(), Field(ge=4, le=16)],
        Field(description="Length of the truncated MAC [bytes]"),
    ] = 8
    # provisioning secret the per-node keys are derived from (HKDF); simulation default
    secret_hex: Annotated[
        Annotated[str, Field(pattern=r"^([0-9a-fA-F]{2}){16,64}$")],
        Field(description="Secret the per-node keys derive from (HKDF): 16-64 bytes in hex"),
    ] = "00" * 16


class BusConfig(_Strict):
    """The Swarmlink CAN bus between the platform computer and the sub-UAVs.

    Absent (``bus = None``): an ideal link, setpoints applied exactly and at once.
    """

    kind: Annotated[Literal["classic", "fd"], Field(description="classic CAN or CAN fd")] = (
        "classic"
    )
    nominal_bitrate_bps: Annotated[
        Literal[125_000, 250_000, 500_000, 1_000_000],
        Field(description="Nominal (arbitration) bitrate [bit/s]"),
    ] = 1_000_000
    data_bitrate_bps: Annotated[
        Literal[2_000_000, 4_000_000, 5_000_000, 8_000_000],
        Field(description="Data-phase bitrate (FD only) [bit/s]"),
    ] = 4_000_000
    setpoint_rate_hz: Annotated[
        PositiveFloat,
        Field(description="Rate of setpoint groups (new or repeated allocation) [Hz]"),
    ] = 50.0
    telemetry_rate_hz: Annotated[
        PositiveFloat, Field(description="Telemetry rate of each sub-UAV [Hz]")
    ] = 50.0
    heartbeat_rate_hz: Annotated[
        PositiveFloat, Field(description="Heartbeat rate of every node [Hz]")
    ] = 10.0
    node_timeout_s: Annotated[
        PositiveFloat,
        Field(description="Master: a sub-UAV silent this long is suspect (k1; no reaction) [s]"),
    ] = 0.1
    master_timeout_s: Annotated[
        PositiveFloat, Field(description="Sub-UAV: a master silent this long -> failsafe [s]")
    ] = 0.1
    resend_margin_s: Annotated[
        PositiveFloat, Field(description="Master: re-send to a sub-UAV lagging this long [s]")
    ] = 0.006
    node_dead_s: Annotated[
        PositiveFloat,
        Field(
            description="Master: a sub-UAV silent this long is dead (k2; longer than any "
            "tolerated transient, e.g. a 1 s bus-off; docs/swarmlink.md) [s]"
        ),
    ] = 1.5
    node_recover_periods: Annotated[
        int,
        Strict(),
        Field(ge=1, description="Good telemetry periods: suspect -> healthy [-]"),
    ] = 5
    node_readmit_periods: Annotated[
        int,
        Strict(),
        Field(ge=1, description="Good telemetry periods: dead -> re-admitted [-]"),
    ] = 25
    descent_speed_mps: Annotated[
        float,
        Strict(),
        Field(
            gt=0.0,
            le=3.0,
            description="Controlled descent when the rest cannot hold hover (NED +z) [m/s]",
        ),
    ] = 1.0
    # of the hover share
    failsafe_thrust_fraction: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, le=1.5)],
        Field(description="Failsafe thrust as a fraction of the hover share [-]"),
    ] = 0.95
    exclude_failed: Annotated[
        StrictBool, Field(description="Drop failed sub-UAVs from the allocation if the rank allows")
    ] = True
    faults: Annotated[BusFaults, Field(description="Faults injected on the bus")] = BusFaults()
    auth: Annotated[
        BusAuth, Field(description="Per-frame MAC with a freshness counter (SecOC style)")
    ] = BusAuth()

    @model_validator(mode="after")
    def _consistent(self) -> BusConfig:
        if self.auth.enabled and self.kind != "fd":
            raise cross_field_error(
                "auth.enabled", "kind = 'fd' (a MAC does not fit in 8-byte frames)", True
            )
        # a timeout must span more than two periods of the frames that reset it
        if self.master_timeout_s <= 2.0 / self.setpoint_rate_hz:
            raise cross_field_error(
                "master_timeout_s",
                f"more than two setpoint periods (> {2.0 / self.setpoint_rate_hz:g} s)",
                self.master_timeout_s,
            )
        if self.node_dead_s <= self.node_timeout_s:
            raise cross_field_error(
                "node_dead_s",
                f"more than node_timeout_s ({self.node_timeout_s:g} s)",
                self.node_dead_s,
            )
        if self.node_timeout_s <= 2.0 / self.telemetry_rate_hz:
            raise cross_field_error(
                "node_timeout_s",
                f"more than two telemetry periods (> {2.0 / self.telemetry_rate_hz:g} s)",
                self.node_timeout_s,
            )
        return self


class MotorFault(_Strict):
    """A sub-UAV's motor fault, injected in the plant (independent of the bus; docs/faults.md).

    The plant's thrust of that sub-UAV stops following its command at ``at_s``:
    ``thrust_lost`` spins down to 0 with the motor time constant; ``thrust_stuck`` holds
    the thrust it had then (or ``stuck_thrust_n``). Its attitude loop keeps working
    unless ``attitude_torque_lost``. Nothing in the controller reads this table: the
    fault must be detected ([fault_detection]).
    """

    sub_uav: Annotated[
        Annotated[int, Strict(), Field(ge=1)],
        Field(description="The sub-UAV whose motor fails, numbered from 1 [-]"),
    ]
    at_s: Annotated[NonNegFloat, Field(description="When the motor fails [s]")]
    kind: Annotated[
        Literal["thrust_lost", "thrust_stuck"],
        Field(description="thrust_lost (to 0 N) or thrust_stuck (held) [-]"),
    ]
    stuck_thrust_n: Annotated[
        NonNegFloat | None,
        Field(description="thrust_stuck: the thrust it sticks at; null: the thrust at at_s [N]"),
    ] = None
    attitude_torque_lost: Annotated[
        StrictBool,
        Field(description="The sub-UAV's attitude torque is lost too (a passive body) [-]"),
    ] = False

    @model_validator(mode="after")
    def _stuck_only(self) -> MotorFault:
        if self.stuck_thrust_n is not None and self.kind != "thrust_stuck":
            raise cross_field_error(
                "stuck_thrust_n", "null unless kind = 'thrust_stuck'", self.stuck_thrust_n
            )
        return self


class FaultDetection(_Strict):
    """Motor-fault detection from telemetry and the reconfiguration (docs/faults.md).

    Each sub-UAV's measured thrust (telemetry) is compared with the thrust its
    command should give through the known motor lag and saturation. A sub-UAV is
    declared failed when |residual| stays above ``thrust_residual_n`` +
    ``thrust_residual_fraction`` x the expected thrust for ``persistence_s``; the timer
    is reset only when the residual falls below ``release_fraction`` x that threshold
    (hysteresis). A declared motor fault is final.
    """

    enabled: Annotated[StrictBool, Field(description="Detect motor faults and reconfigure [-]")] = (
        True
    )
    source: Annotated[
        Literal["telemetry", "motion", "both"],
        Field(
            description="What detects: thrust telemetry, the platform's motion (wrench "
            "residual isolated over B's columns) or either [-]"
        ),
    ] = "telemetry"
    thrust_residual_n: Annotated[
        PositiveFloat,
        Field(description="Absolute part of the thrust-residual threshold [N]"),
    ] = 2.0
    thrust_residual_fraction: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, le=1.0)],
        Field(description="Relative part of the threshold, x the expected thrust [-]"),
    ] = 0.2
    release_fraction: Annotated[
        Annotated[float, Strict(), Field(gt=0.0, le=1.0)],
        Field(description="Hysteresis: the timer resets below this x the threshold [-]"),
    ] = 0.5
    persistence_s: Annotated[
        Annotated[float, Strict(), Field(gt=0.0, le=10.0)],
        Field(description="How long the residual must stay over the threshold [s]"),
    ] = 0.1
    cone_margin_deg: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, le=30.0)],
        Field(
            description="After an exclusion the rest are kept this far further inside their "
            "cones, beyond allocation.cone_margin_deg [deg]"
        ),
    ] = 3.0
    rebuild_mpc: Annotated[
        StrictBool,
        Field(description="Re-parametrise gmpc for the remaining sub-UAVs (false: exclusion only)"),
    ] = True
    precompute: Annotated[
        StrictBool,
        Field(description="gmpc: compute every single-failure plan before the run (slow) [-]"),
    ] = False
    descent_speed_mps: Annotated[
        float,
        Strict(),
        Field(
            gt=0.0,
            le=3.0,
            description="Controlled descent when the rest cannot hold hover; with a [bus], "
            "bus.descent_speed_mps is used (NED +z) [m/s]",
        ),
    ] = 1.0


class Scenario(_Strict):
    name: Annotated[str, Field(description="Scenario name (output folders are named after it)")]
    description: Annotated[str, Field(description="One-line description")] = ""
    duration_s: Annotated[
        Annotated[float, Strict(), Field(gt=0.0, le=MAX_DURATION_S)],
        Field(description="Simulated duration [s]"),
    ]
    platform: Annotated[PlatformSpec, Field(description="The mission platform")]
    sub_uav: Annotated[list[SubUavSpec], Field(description="The sub-UAVs, at least 3")] = Field(
        min_length=3
    )
    initial: Annotated[InitialState, Field(description="Initial state of the MP")] = InitialState()
    target: Annotated[TargetState, Field(description="Target pose, or a trajectory around it")]
    limits: Annotated[
        Limits,
        Field(
            description="The admissible wrench set U of eq. (6) and the state constraints of (8)"
        ),
    ]
    obstacle: Annotated[list[Obstacle], Field(description="Spherical obstacles")] = []
    disturbance: Annotated[
        Disturbance, Field(description="External disturbance on the MP, body frame")
    ] = Disturbance()
    controller: Annotated[
        ControllerConfig, Field(description="The outer controller and its settings")
    ] = ControllerConfig()
    allocation: Annotated[
        AllocationConfig, Field(description="How u0 becomes per-sub-UAV thrust vectors")
    ] = AllocationConfig()
    sub_uav_control: Annotated[
        SubUavControl, Field(description="Each sub-UAV's own attitude loop")
    ] = SubUavControl()
    simulation: Annotated[
        SimulationConfig,
        Field(description="Physics step, gravity, seed, divergence and contact settings"),
    ] = SimulationConfig()
    bus: Annotated[
        BusConfig | None,
        Field(description="The Swarmlink CAN bus; absent: an ideal link (docs/swarmlink.md)"),
    ] = None
    fault: Annotated[
        list[MotorFault],
        Field(description="Motor faults injected in the plant, at most one per sub-UAV"),
    ] = []
    fault_detection: Annotated[
        FaultDetection,
        Field(description="Motor-fault detection thresholds and reconfiguration (docs/faults.md)"),
    ] = FaultDetection()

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
        if self.target.trajectory is not None:
            from iap.reference import reference_from_scenario

            traj = reference_from_scenario(self, np.zeros(3))
            times = np.linspace(0.0, self.duration_s, 500)
            worst = max(math.degrees(tilt_rad(traj.pose(t)[1])) for t in times)
            if worst > self.limits.tilt_max_deg:
                raise cross_field_error(
                    "target.trajectory",
                    f"a trajectory that tilts the MP by at most limits.tilt_max_deg = "
                    f"{self.limits.tilt_max_deg}",
                    f"a tilt of {worst:.2f} deg",
                )
        return self

    @model_validator(mode="after")
    def _runnable(self) -> Scenario:
        """What the simulation needs besides each field's own range (checked before any
        output is written, by `iap check` as by `iap run`)."""
        dt = self.simulation.physics_step_s
        periods = []
        for field, rate in (
            ("controller.rate_hz", self.controller.rate_hz),
            ("sub_uav_control.rate_hz", self.sub_uav_control.rate_hz),
        ):
            k = 1.0 / (rate * dt)
            if abs(k - round(k)) > 1e-6 or round(k) < 1:
                raise cross_field_error(
                    field, f"a rate that divides the physics rate {1.0 / dt:g} Hz", rate
                )
            periods.append(round(k))
        step_s = math.gcd(*periods) * dt  # the loop's instants (iap.sim.loop)
        if self.bus is not None and 1.0 / self.bus.setpoint_rate_hz < step_s - 1e-12:
            raise cross_field_error(
                "bus.setpoint_rate_hz",
                f"at most the loop's instant rate {1.0 / step_s:g} Hz",
                self.bus.setpoint_rate_hz,
            )
        for i, s in enumerate(self.sub_uav):
            tau = s.motor_time_constant_s
            if tau > 0.0 and dt > MOTOR_LAG_STEP_RATIO * tau:
                raise cross_field_error(
                    f"sub_uav[{i}].motor_time_constant_s",
                    f"at least physics_step_s / {MOTOR_LAG_STEP_RATIO:g} = "
                    f"{dt / MOTOR_LAG_STEP_RATIO:g} s (the thrust lag is numerically stable "
                    f"for physics_step_s <= {MOTOR_LAG_STEP_RATIO:g} x its time constant), "
                    "or 0 for no lag",
                    tau,
                )
        p0 = np.array(self.initial.position_m)
        pt = np.array(self.target.position_m)
        lim = self.simulation
        if np.linalg.norm(pt - p0) > lim.divergence_position_error_m:
            raise cross_field_error(
                "target.position_m",
                f"a target within simulation.divergence_position_error_m = "
                f"{lim.divergence_position_error_m:g} m of the start (the run would stop "
                "at once as diverged)",
                f"{list(self.target.position_m)} ({np.linalg.norm(pt - p0):.4g} m away)",
            )
        if np.linalg.norm(self.initial.velocity_mps) > lim.divergence_speed_mps:
            raise cross_field_error(
                "initial.velocity_mps",
                f"a speed of at most simulation.divergence_speed_mps = "
                f"{lim.divergence_speed_mps:g} m/s (the run would stop at once as diverged)",
                list(self.initial.velocity_mps),
            )
        for j, o in enumerate(self.obstacle):
            if np.linalg.norm(pt - np.array(o.center_m)) <= o.radius_m:
                raise cross_field_error(
                    f"obstacle[{j}]",
                    "an obstacle that does not contain target.position_m "
                    f"{list(self.target.position_m)} (the target cannot be reached)",
                    f"center_m {list(o.center_m)}, radius_m {o.radius_m:g}",
                )
        return self

    @model_validator(mode="after")
    def _faults_fit(self) -> Scenario:
        n, seen = len(self.sub_uav), set()
        for j, f in enumerate(self.fault):
            if f.sub_uav > n:
                raise cross_field_error(
                    f"fault[{j}].sub_uav", f"a sub-UAV number 1..{n}", f.sub_uav
                )
            if f.sub_uav in seen:
                raise cross_field_error(
                    f"fault[{j}].sub_uav", "at most one fault per sub-UAV", f.sub_uav
                )
            seen.add(f.sub_uav)
            t_max = self.sub_uav[f.sub_uav - 1].thrust_max_n
            if f.stuck_thrust_n is not None and f.stuck_thrust_n > t_max:
                raise cross_field_error(
                    f"fault[{j}].stuck_thrust_n",
                    f"at most sub_uav[{f.sub_uav - 1}].thrust_max_n = {t_max:g}",
                    f.stuck_thrust_n,
                )
        return self

    @model_validator(mode="after")
    def _bus_fits(self) -> Scenario:
        if self.bus is None:
            return self
        n = len(self.sub_uav)
        if n > 32:
            raise cross_field_error("bus", "at most 32 sub-UAVs (5 address bits)", f"{n}")
        f = self.bus.faults
        for name in ("silent_sub_uav", "bus_off_node"):
            v = getattr(f, name)
            if isinstance(v, int) and v > n:
                raise cross_field_error(f"bus.faults.{name}", f"a sub-UAV number 1..{n}", v)
        return self


#: A start tilted beyond limits.tilt_max_deg, in an obstacle, or a platform that cannot
#: hover is flown (the run shows what happens) but warned about.
def scenario_warnings(sc: Scenario) -> list[str]:
    """Warnings for a valid scenario that will probably not fly well (one line each)."""
    from iap.so3 import matrix_from_rotvec, tilt_rad

    out: list[str] = []
    p0 = np.array(sc.initial.position_m)
    for j, o in enumerate(sc.obstacle):
        d = float(np.linalg.norm(p0 - np.array(o.center_m)))
        if d <= o.radius_m:
            out.append(
                f"initial.position_m: the start {list(sc.initial.position_m)} is inside "
                f"obstacle[{j}] ({d:.3g} m from its centre, radius {o.radius_m:g} m)"
            )
    tilt0 = math.degrees(tilt_rad(matrix_from_rotvec(sc.initial.attitude_rotvec_rad)))
    if tilt0 > sc.limits.tilt_max_deg:
        out.append(
            f"initial.attitude_rotvec_rad: the start tilts {tilt0:.1f} deg, beyond "
            f"limits.tilt_max_deg = {sc.limits.tilt_max_deg:g}"
            + (" (upside down)" if tilt0 > 90.0 else "")
        )
    weight = (sc.platform.mass_kg + sum(s.mass_kg for s in sc.sub_uav)) * (
        sc.simulation.gravity_mps2
    )
    thrust = sum(s.thrust_max_n for s in sc.sub_uav) * sc.simulation.thrust_gain
    if thrust < weight:
        out.append(
            f"sub_uav.thrust_max_n: the platform cannot hover (total thrust {thrust:.4g} N "
            f"< weight {weight:.4g} N)"
        )
    z0, zt = sc.initial.position_m[2], sc.target.position_m[2]
    if zt > max(0.0, z0):
        out.append(
            f"target.position_m: the target is below the start and below z = 0 (NED, z "
            f"down: {zt:g} m), under the ground if the start is on it"
        )
    return out
