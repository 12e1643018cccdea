"""The simulation loop: plant, sub-UAV attitude loops, allocation and outer controller.

Multi-rate, all on one fixed physics step dt (default 1 ms):
- every outer period (``controller.rate_hz``): read the state, compute u0, allocate it
  to (R_i, T_i), command them to the setpoint link and log one row (the columns:
  iap.sim.columns);
- every loop instant: what the link delivers to the sub-UAVs (iap.sim.link: at once,
  or over the Swarmlink bus with a ``[bus]`` table);
- every inner period (``sub_uav_control.rate_hz``): each sub-UAV's attitude torque;
- every physics step: one RKMK4 step of the full plant. Steps between loop instants
  run in one compiled call; the disturbance is sampled at each loop instant (the
  inner period, 4 ms by default) and held in between.
With setpoints delivered at once (:class:`~iap.sim.link.IdealLink`) a whole outer
period is one compiled call (attitude loops and plant,
:func:`iap.dynamics.period_kernel.advance_period`), bit-identical to stepping it loop
instant by loop instant: the disturbance is sampled for each instant in the same order,
and the telemetry of every instant goes to the fault detectors afterwards, in order
(what they trigger acts from the next outer step on). A bus link, a mirrored link and a
period in which a scenario motor fault starts are stepped instant by instant;
``Simulation(..., compiled_period=False)`` steps everything so.
The run ends at ``duration_s``, or early when the state diverges (status "diverged")
or something raises (status "error"); the log is flushed either way.

Faults (docs/faults.md): the scenario's motor faults act on the plant's thrust targets
(iap.faults.injection); the controller side sees them only through telemetry (thrust
at every loop instant, iap.faults.motor_detector) or the platform's motion (every
outer step, iap.faults.motion_residual) and reacts through one path for motor and bus
failures (iap.faults.reconfigure).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from iap.allocation import make_allocator
from iap.control.base import HoverTrim, PlatformState, controller_section
from iap.control.registry import make_controller
from iap.control.sub_uav_attitude import SubUavAttitudeController
from iap.dynamics import period_kernel
from iap.dynamics.disturbance import DisturbanceModel
from iap.dynamics.full_plant import FullPlant, PlantInputs, PlantState
from iap.errors import ScenarioError
from iap.faults.injection import MotorFaultInjection
from iap.faults.motion_residual import MotionResidual
from iap.faults.motor_detector import MotorFaultDetector
from iap.faults.reconfigure import Reconfiguration
from iap.model.active_set import planning_model
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray
from iap.model.wrench_set import WrenchBounds
from iap.reference import (
    Overridden,
    Reference,
    ReferenceSource,
    TargetOverride,
    reference_from_scenario,
)
from iap.scenario.schema import Scenario
from iap.sim.columns import StepFacts, row
from iap.sim.fault_summary import motor_faults_summary
from iap.sim.link import IdealLink, SetpointLink, link_from_scenario
from iap.sim.trajectory_log import TrajectoryLog
from iap.so3 import E3, matrix_from_rotvec

if TYPE_CHECKING:
    from iap.allocation.base import Allocation
    from iap.faults.motor_detector import MotorFaultDetection

ALLOCATION_EXACT_TOL = 1e-6  # |u0 - B f| below this counts as the exact wrench


@dataclass
class RunCounters:
    """What the loop counts besides the trajectory (goes into summary.json)."""

    outer_steps: int = 0
    alloc_outside_cone_steps: int = 0
    alloc_outside_thrust_steps: int = 0
    alloc_residual_steps: int = 0  # steps where u0 was not producible (residual > 1e-6)
    alloc_residual_max: float = 0.0  # largest |u0 - B f| entry (N or N m)
    joint_limit_contact_s: float = 0.0
    max_orthonormality_error: float = 0.0
    diverged_reason: str | None = None
    error: str | None = None
    interrupted_at_s: float | None = None  # Ctrl-C: where the run stopped (s)


@dataclass
class SimResult:
    scenario: Scenario
    controller_kind: str
    trajectory: dict[str, FloatArray]
    counters: RunCounters
    wall_time_s: float
    simulated_s: float
    controller_stats: dict[str, Any] | None = None
    bus: dict[str, Any] | None = None  # Swarmlink statistics with a [bus] table (iap.bus.link)
    faults: dict[str, Any] | None = None  # motor faults: records, detector, descent (iap.faults)
    compiled_periods: int = 0  # outer periods advanced in one compiled call (the rest per chunk)


@dataclass
class _Run:
    """One run's moving parts, handed from step to step."""

    state: PlantState  # the plant's state (FullPlant)
    log: TrajectoryLog
    counters: RunCounters
    link: SetpointLink
    reference: ReferenceSource  # in force: the scenario's, a ground station's, a descent's
    progress: Callable[[float], None] | None
    n_steps: int  # physics steps in duration_s
    sub_torque: FloatArray  # (n, 3) the sub-UAVs' attitude torques, held over an inner period
    disturbance: FloatArray  # (6,) disturbance over the last chunk, MP body (N, N m)
    k: int = 0  # the loop instant being stepped (physics steps from t = 0)
    compiled_periods: int = 0  # outer periods advanced in one compiled call


def steps_per_period(rate_hz: float, dt_s: float, field_name: str) -> int:
    """Loop period in physics steps; the rate must divide the physics rate."""
    k = 1.0 / (rate_hz * dt_s)
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise ScenarioError(
            field_name,
            f"a rate that divides the physics rate {1.0 / dt_s:g} Hz",
            rate_hz,
        )
    return int(round(k))


class Simulation:
    """Everything one run needs, built from a scenario (readable top to bottom)."""

    def __init__(
        self,
        scenario: Scenario,
        controller_scenario: Scenario | None = None,
        *,
        compiled_period: bool = True,
    ):
        """``controller_scenario``: what the controller side (outer controller, allocation,
        sub-UAV attitude loops) believes, for a model mismatch; the plant, metrics and
        bounds of the summary keep ``scenario``. Default: the same scenario.
        ``compiled_period``: False steps every outer period loop instant by loop instant
        even where one compiled call would give the same result (tests, benchmarks)."""
        self.scenario = sc = scenario
        self.compiled_period = compiled_period
        self.model = PlatformModel.from_scenario(sc)
        self.bounds = WrenchBounds.from_limits(
            sc.limits, self.model.mass_total_kg, self.model.gravity_mps2
        )
        self.plant = FullPlant(
            self.model,
            sc.simulation.joint_limit_stiffness_nm_per_rad,
            sc.simulation.joint_limit_damping_nms_per_rad,
        )
        # the scenario's target of the system's COM (the MP-centre target moved by R_d w_c),
        # built once: the controller plans with this object, the runs wrap it
        self.reference: ReferenceSource = reference_from_scenario(sc, self.model.com_in_mp_m)
        csc, c_model, c_bounds = sc, planning_model(sc, self.model), self.bounds
        if controller_scenario is not None:
            csc, c_model = controller_scenario, planning_model(controller_scenario)
            c_bounds = WrenchBounds.from_limits(
                csc.limits, c_model.mass_total_kg, c_model.gravity_mps2
            )
        self.controller = make_controller(
            controller_section(csc).kind, csc, c_model, c_bounds, self.reference
        )
        self.allocator = make_allocator(csc.allocation, c_model)
        self.attitude = SubUavAttitudeController(
            c_model.sub_inertia_kgm2,
            self.model.sub_torque_max_nm,
            sc.sub_uav_control.natural_frequency_radps,
            sc.sub_uav_control.damping_ratio,
        )
        self._attitude_params = self.attitude.compiled_params()
        self.dt = sc.simulation.physics_step_s
        self.outer_every = steps_per_period(
            controller_section(sc).rate_hz, self.dt, "controller.rate_hz"
        )
        self.inner_every = steps_per_period(
            sc.sub_uav_control.rate_hz, self.dt, "sub_uav_control.rate_hz"
        )
        # Inputs change only at loop boundaries: advance the compiled plant a chunk at a
        # time (the disturbance is held over a chunk, the inner period by default).
        self.chunk = math.gcd(self.outer_every, self.inner_every)
        self.disturbance = DisturbanceModel(sc.disturbance, sc.duration_s, sc.simulation.seed)
        fd = csc.fault_detection
        self.reconfiguration = Reconfiguration(  # one reaction to motor and bus failures
            c_model,
            self.allocator,
            self.controller,
            sc.bus.descent_speed_mps if sc.bus is not None else fd.descent_speed_mps,
            fd.rebuild_mpc,
            math.radians(fd.cone_margin_deg),
        )
        pre = getattr(self.controller, "precompute_reconfigurations", None)
        if fd.enabled and fd.precompute and pre is not None:  # as a flight computer would
            pre(self.allocator.can_exclude, math.radians(fd.cone_margin_deg))
        self.injection = MotorFaultInjection(sc.fault, self.model.n)  # the plant's truth
        # the detectors: thrust telemetry (its lag model also gives the expected thrusts)
        # and / or the platform's motion
        self.detector = (
            MotorFaultDetector(c_model, fd, compare=fd.source != "motion") if fd.enabled else None
        )
        self.motion = (
            MotionResidual(c_model, fd) if fd.enabled and fd.source != "telemetry" else None
        )
        self._motor_reactions: list[dict[str, Any]] = []
        # ideal, or over Swarmlink with a [bus] table (failed sub-UAVs go through
        # self.reconfiguration)
        self.link: SetpointLink = link_from_scenario(
            sc, c_model, self.chunk * self.dt, self.allocator, self.reconfiguration
        )

    def _mp_target(self, ref: Reference) -> tuple[FloatArray, FloatArray]:
        """(position m, attitude world from body) of the MP centre that ``ref`` means."""
        return ref.p_m - ref.R @ self.model.com_in_mp_m, ref.R

    def hover_trim(self) -> HoverTrim:
        """The command that holds the platform at rest at its initial pose (the plant's
        truth: its mass, its thrust gain, the constant part of the disturbance).

        Applied wrench + weight + disturbance = 0 (eqs. (1)-(2) at rest, the disturbance
        acting on the MP in body axes); the command is the applied wrench / thrust_gain.
        """
        sc = self.scenario
        R0 = matrix_from_rotvec(sc.initial.attitude_rotvec_rad)
        gain = sc.simulation.thrust_gain
        weight_world = self.model.hover_thrust_total_n * E3
        force_d_body = np.asarray(sc.disturbance.force_constant_n, dtype=float)
        torque_d_body = np.asarray(sc.disturbance.torque_constant_nm, dtype=float)
        return HoverTrim(
            force_world_n=-(weight_world + R0 @ force_d_body) / gain,
            torque_body_nm=-torque_d_body / gain,
        )

    def initial_state(self, trim: HoverTrim | None = None) -> PlantState:
        """The scenario's [initial] state, each sub-UAV at the attitude and thrust the
        allocation gives for the command ``trim`` (the plant applies it x thrust_gain).

        ``trim`` None: the model's hover wrench at the initial attitude (a cold start).
        """
        ini = self.scenario.initial
        R0 = matrix_from_rotvec(ini.attitude_rotvec_rad)
        gain = 1.0 if trim is None else self.scenario.simulation.thrust_gain
        trim = trim or HoverTrim.nominal(self.model.mass_total_kg, self.model.gravity_mps2)
        force_body = R0.T @ trim.force_world_n
        alloc = self.allocator.allocate(np.concatenate([force_body, trim.torque_body_nm]), R0)
        return self.plant.initial_state(
            ini.position_m,
            R0,
            ini.velocity_mps,
            ini.angular_velocity_radps,
            sub_attitudes=alloc.attitude_cmd,
            thrust_n=self.plant.saturate_thrust(alloc.thrust_n * gain),
        )

    def run(
        self,
        csv_path: Path | None = None,
        progress: Callable[[float], None] | None = None,
        link: SetpointLink | None = None,
        target: TargetOverride | None = None,
    ) -> SimResult:
        """Fly the scenario; ``progress(t)`` after every outer step (t in s).

        ``link``: what carries the setpoints to the sub-UAVs (default :attr:`link`, the
        scenario's; ``iap px4-bridge`` passes it wrapped in a
        :class:`~iap.sim.link.MirroredLink`); ``target``: may replace the reference at
        every outer step (a ground station, :class:`iap.px4.gcs.GcsTargetSource`; see
        :meth:`reference_in_force`).
        """
        r = self._start(csv_path, progress, self.link if link is None else link, target)
        wall0 = time.perf_counter()
        try:
            k: int | None = 0
            while k is not None and k <= r.n_steps:
                k = self._step(r, k)
        except Exception as exc:  # a run that raises still keeps its log
            if _caused_by_ctrl_c(exc):  # Ctrl-C inside a C extension comes back wrapped
                r.counters.interrupted_at_s = r.k * self.dt
            else:
                r.counters.error = f"{type(exc).__name__}: {exc}"
        except KeyboardInterrupt:  # Ctrl-C: return what was simulated (status "interrupted")
            r.counters.interrupted_at_s = r.k * self.dt
        finally:
            r.log.close()
        return self._result(r, r.k * self.dt, wall0)

    # ---- the run's steps -------------------------------------------------------------------
    def _start(
        self,
        csv_path: Path | None,
        progress: Callable[[float], None] | None,
        link: SetpointLink,
        target: TargetOverride | None,
    ) -> _Run:
        """The controller reset and the plant at the initial state (held hover when
        ``[initial] settled``), the log opened."""
        sc = self.scenario
        trim = self.hover_trim() if sc.initial.settled else None
        self.controller.reset(trim)
        return _Run(
            state=self.initial_state(trim),
            log=TrajectoryLog(self.model.n, csv_path),
            counters=RunCounters(),
            link=link,
            reference=self.reference_in_force(target),
            progress=progress,
            n_steps=int(round(sc.duration_s / self.dt)),
            sub_torque=np.zeros((self.model.n, 3)),
            disturbance=np.zeros(6),
        )

    def _step(self, r: _Run, k: int) -> int | None:
        """Loop instant k (physics steps): an outer step when due, then the chunk up to the
        next loop instant, or the whole outer period in one compiled call. Returns the
        next loop instant; None when the run ends here (diverged, or at ``duration_s``)."""
        r.k = k
        t = k * self.dt
        steps = min(self.chunk, r.n_steps - k)
        contact = self.plant.contact_torque_on_sub_mp_frame(r.state)
        if np.any(contact):
            r.counters.joint_limit_contact_s += steps * self.dt
        if k % self.outer_every == 0:
            if not self._outer_step(r, t, contact):
                return None
            if steps > 0 and self._period_compiles(r, k):
                return self._compiled_period(r, k)
        if steps == 0:
            return None
        self._inner_chunk(r, k, t, steps)
        return k + self.chunk

    def _outer_step(self, r: _Run, t: float, contact: FloatArray) -> bool:
        """Read the state, compute u0, allocate it, command the link, log one row
        (``contact``: the joint limits' torques now, FullPlant.contact_torque_on_sub_mp_frame).
        False (with the reason counted) when the state has diverged."""
        plant, state = self.plant, r.state
        p_mp, v_mp = plant.mp_position_m(state), plant.mp_velocity_mps(state)
        if not (np.isfinite(state.x).all() and np.isfinite(state.R).all()):
            r.counters.diverged_reason = f"non-finite state at t = {t:.3f} s"
            return False
        # a controlled descent starts from where the platform is at its first step
        self.reconfiguration.platform_at(state.x[0:3], state.x[3:6], state.R[0])
        ref = r.reference.at(t)
        target_mp = self._mp_target(ref)
        reason = self._divergence(t, p_mp, v_mp, target_mp[0])
        if reason is not None:
            r.counters.diverged_reason = reason
            return False
        ps = PlatformState(
            t, state.x[0:3].copy(), state.x[3:6].copy(), state.R[0].copy(), state.x[6:9].copy()
        )
        out = self.controller.compute(ps, r.reference)
        alloc = self.allocator.allocate(out.u0_body, state.R[0])
        r.link.command(t, alloc.thrust_n, alloc.attitude_cmd)
        _count_allocation(r.counters, alloc)
        facts = StepFacts(
            t,
            state,
            p_mp,
            v_mp,
            out,
            alloc,
            r.disturbance,
            target_mp,
            plant.outputs(state, contact),
            plant.unpack(state.x)[4],
            self.bounds,
        )
        r.log.append(row(facts, self.model.n))
        if r.progress:
            r.progress(t)
        return True

    def reference_in_force(self, target: TargetOverride | None = None) -> ReferenceSource:
        """A run's reference: the scenario's (:attr:`reference`), replaced by ``target``
        (a ground station) and then by a controlled descent (motor or bus failure) once
        one is commanded (:class:`iap.faults.reconfigure.Reconfiguration`)."""
        source = self.reference if target is None else Overridden(self.reference, target)
        return Overridden(source, self.reconfiguration)

    def _divergence(
        self, t: float, p_mp: FloatArray, v_mp: FloatArray, p_target: FloatArray
    ) -> str | None:
        """Why the run has diverged at t (MP position error or speed beyond the scenario's
        limits, m and m/s), None when it has not."""
        lim = self.scenario.simulation
        pos_err = float(np.linalg.norm(p_mp - p_target))
        speed = float(np.linalg.norm(v_mp))
        if pos_err > lim.divergence_position_error_m or speed > lim.divergence_speed_mps:
            return (
                f"position error {pos_err:.1f} m or speed {speed:.1f} m/s beyond "
                f"the divergence limits at t = {t:.3f} s"
            )
        return None

    def _inner_chunk(self, r: _Run, k: int, t: float, steps: int) -> None:
        """``steps`` physics steps from t: the link's setpoints, the sub-UAVs' attitude
        torques (every inner period), fault detection, the plant advanced."""
        plant, state = self.plant, r.state
        thrust_sub, R_sub = r.link.deliver(t, plant, state)  # what the sub-UAVs apply
        if k % self.inner_every == 0:
            w_sub = plant.unpack(state.x)[3]
            r.sub_torque = self.attitude.torque(state.R[1:], w_sub, R_sub)
        thrust_now = plant.unpack(state.x)[4]  # telemetry: each sub-UAV's thrust
        self._detect_motor_faults(k, t, state, thrust_now, thrust_sub)
        override = self.injection.thrust_override(t, thrust_now)  # the truth
        torque = np.where(self.injection.torque_lost(t)[:, None], 0.0, r.sub_torque)
        r.disturbance = self.disturbance.step(t, steps * self.dt)
        gain = self.scenario.simulation.thrust_gain
        inputs = PlantInputs(thrust_sub * gain, torque, r.disturbance, override)
        r.state = plant.advance(state, inputs, self.dt, steps)

    def _period_chunks(self, r: _Run, k: int) -> range:
        """The loop instants (physics steps) of the outer period from k, up to the end."""
        return range(k, min(k + self.outer_every, r.n_steps), self.chunk)

    def _period_compiles(self, r: _Run, k: int) -> bool:
        """Can the outer period from loop instant k run as one compiled call, exactly?
        With setpoints delivered at once and held (IdealLink) and no scenario motor fault
        starting inside the period; never with the switch ``compiled_period`` off."""
        if not self.compiled_period or type(r.link) is not IdealLink:
            return False
        t_last = self._period_chunks(r, k)[-1] * self.dt
        return self.injection.steady_between(k * self.dt, t_last)

    def _compiled_period(self, r: _Run, k0: int) -> int:
        """The outer period from loop instant k0 in one compiled call: the inputs the
        per-chunk path would take at each instant (setpoints, thrust targets, torque
        losses: those of k0; the disturbance sampled instant by instant), then the
        instants' Python side (:meth:`_replay_instants`). Returns the next loop instant."""
        plant, state, dt = self.plant, r.state, self.dt
        ks = self._period_chunks(r, k0)
        steps = [min(self.chunk, r.n_steps - k) for k in ks]
        thrust_sub, R_sub = r.link.deliver(k0 * dt, plant, state)
        override = self.injection.thrust_override(k0 * dt, plant.unpack(state.x)[4])
        torque_on = ~self.injection.torque_lost(k0 * dt)
        dist = np.array(
            [self.disturbance.step(k * dt, s * dt) for k, s in zip(ks, steps, strict=True)]
        )
        gain = self.scenario.simulation.thrust_gain
        R_hist, x_hist, contact, held = period_kernel.advance_period(
            state.R,
            state.x,
            plant.n,
            plant.params,
            self._attitude_params,
            np.ascontiguousarray(R_sub, dtype=float),
            plant.thrust_targets(thrust_sub * gain, override),
            plant.has_lag,
            torque_on,
            np.ascontiguousarray(r.sub_torque, dtype=float),
            dist,
            np.array(steps, dtype=np.int64),
            np.array([k % self.inner_every == 0 for k in ks]),
            float(dt),
        )
        self._replay_instants(r, ks, steps, R_hist, x_hist, contact, thrust_sub)
        r.sub_torque, r.disturbance = held, dist[-1]
        r.compiled_periods += 1
        return ks[-1] + self.chunk

    def _replay_instants(
        self,
        r: _Run,
        ks: range,
        steps: list[int],
        R_hist: FloatArray,
        x_hist: FloatArray,
        contact: npt.NDArray[np.bool_],
        thrust_sub: FloatArray,
    ) -> None:
        """A compiled period's loop instants on the Python side, in the per-chunk path's
        order: at each instant the state (``R_hist``, ``x_hist``: the kernel's at every
        chunk start), its joint-contact time (the first instant's: counted by
        :meth:`_step`) and the fault detectors on its telemetry; then the period's end.

        Exact after the fact: a detection's reaction (:meth:`_motor_fault_detected`)
        changes the allocator, the outer controller and the reference, which act from the
        next outer step on, and the detectors' own state, updated here in order; nothing
        the plant or an IdealLink uses inside the period."""
        jT = 9 + 3 * self.model.n  # the thrusts in x
        t_s = r.state.t_s
        for j, k in enumerate(ks):
            if j > 0:
                r.k = k
                r.state = PlantState(R_hist[j], x_hist[j], t_s)
                if contact[j]:
                    r.counters.joint_limit_contact_s += steps[j] * self.dt
            self._detect_motor_faults(k, k * self.dt, r.state, x_hist[j, jT:], thrust_sub)
            t_s = t_s + steps[j] * self.dt
        r.state = PlantState(R_hist[-1], x_hist[-1], t_s)

    def _detect_motor_faults(
        self,
        k: int,
        t: float,
        state: PlantState,
        thrust_now: FloatArray,
        thrust_sub: FloatArray,
    ) -> None:
        """Thrust telemetry against the commands (every loop instant) and the platform's
        motion (sampled every instant, judged every outer step); a detection reacts."""
        excluded = self.allocator.excluded
        if self.detector is not None:
            for d in self.detector.update(t, thrust_now, thrust_sub, excluded):
                self._motor_fault_detected(d, "telemetry")
        if self.motion is not None:
            # built only with the telemetry detector, whose lag model gives the thrusts
            assert self.detector is not None
            self.motion.sample(t, state.R[0], state.R[1:], self.detector.expected_n)
            if k % self.outer_every == 0:
                found = self.motion.update(
                    t, state.x[3:6], state.x[6:9], state.R[0], state.R[1:], excluded
                )
                for d in found:
                    self._motor_fault_detected(d, "the platform's motion")

    def _result(self, r: _Run, t_end: float, wall0: float) -> SimResult:
        """The run's result at t_end (s); the link's summary closes it."""
        R = r.state.R
        r.counters.max_orthonormality_error = float(
            np.max(np.abs(np.einsum("bji,bjk->bik", R, R) - np.eye(3)))
        )
        return SimResult(
            scenario=self.scenario,
            controller_kind=self.controller.kind,
            trajectory=r.log.as_dict(),
            counters=r.counters,
            wall_time_s=time.perf_counter() - wall0,
            simulated_s=t_end,
            controller_stats=self.controller.stats(),
            bus=r.link.finish(t_end),
            compiled_periods=r.compiled_periods,
            faults=motor_faults_summary(
                self.injection.faults,
                self.detector,
                self.motion,
                self.scenario.fault_detection.source,
                self._motor_reactions,
                self.reconfiguration,
            ),
        )

    # ---- motor faults (docs/faults.md; the summary: iap.sim.fault_summary) --------------
    def _motor_fault_detected(self, d: MotorFaultDetection, source: str) -> None:
        """A detector declared sub-UAV d.index failed: the shared reaction."""
        if any(r["detection"].index == d.index for r in self._motor_reactions):
            return  # the other detector found it first
        cause = (
            f"motor fault detected from {source} ({d.kind.replace('_', ' ')}: "
            f"{d.thrust_measured_n:.2f} N, expected {d.thrust_expected_n:.2f} N)"
        )
        stuck = d.thrust_measured_n if d.kind == "thrust_stuck" else None
        rec = self.reconfiguration.sub_uav_failed(d.t_s, d.index, cause, stuck, final=True)
        self._motor_reactions.append({"detection": d, **rec})


def _count_allocation(counters: RunCounters, alloc: Allocation) -> None:
    """One outer step's allocation in the counters: outside the cone / thrust range, and
    its residual |u0 - B f| (N or N m)."""
    counters.outer_steps += 1
    counters.alloc_outside_cone_steps += int(alloc.outside_cone.any())
    counters.alloc_outside_thrust_steps += int(alloc.outside_thrust_range.any())
    residual = float(np.max(np.abs(alloc.residual_body)))
    counters.alloc_residual_steps += int(residual > ALLOCATION_EXACT_TOL)
    counters.alloc_residual_max = max(counters.alloc_residual_max, residual)


def _caused_by_ctrl_c(exc: BaseException) -> bool:
    """True when a KeyboardInterrupt is in ``exc``'s cause or context chain (a SIGINT
    landing in compiled code, e.g. a SystemError 'returned a result with an exception
    set')."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
