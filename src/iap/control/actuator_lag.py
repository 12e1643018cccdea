"""The lag between the commanded and the applied wrench, identified and modelled.

Between u0 and the wrench B f the platform really feels sit each sub-UAV's attitude
loop (its thrust axis turns towards the commanded one, second order with the
scenario's natural frequency and damping, sampled at its rate) and its motors (first
order, ``motor_time_constant_s``), behind the outer loop's zero-order hold. The MPC
and the disturbance observer model that chain as one first-order lag per wrench
axis,

    F_applied,k' = (F_cmd,k - F_applied,k) / tau_F,k       (world frame, k = x, y, z)
    tau_applied,k' = (tau_cmd,k - tau_applied,k) / tau_T,k   (body frame)

(the sub-UAVs track world-fixed attitude commands, so the force lag acts in the world
frame). Two mechanisms, two speeds: a horizontal force and a yaw torque need the
sub-UAVs to tilt (the attitude loop, slow), a vertical force and roll/pitch torques
only change thrusts (the motors, fast); so x and y share one constant, and roll and
pitch another. The time constants are identified from the scenario itself
(:func:`identify_actuator_lag`): the real simulator (full plant, sub-UAV attitude
loops, motors, the allocation) flies small steps of the commanded wrench from hover,
and each tau is the least-squares fit of 1 - exp(-t / tau) to the normalised
responses of its axes. The attitude loop's response is S-shaped (second order), which
a first-order model only approximates: the fit residual is reported.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from iap.allocation import make_allocator
from iap.control.base import controller_section
from iap.control.sub_uav_attitude import SubUavAttitudeController
from iap.disk_cache import memo
from iap.dynamics.full_plant import FullPlant, PlantInputs
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray

if TYPE_CHECKING:
    from iap.scenario.schema import Scenario

STEP_FORCE_N = 2.0  # size of the identification steps (small: the linear regime)
STEP_TORQUE_NM = 0.3
IDENT_DURATION_S = 0.4


@dataclass(frozen=True)
class ActuatorLag:
    """Identified first-order time constants (s) and how well they fit."""

    force_s: FloatArray  # (3,) tau_F per world axis (x = y)
    torque_s: FloatArray  # (3,) tau_T per body axis (roll = pitch)
    fit_rms: float  # RMS of the normalised step-response residuals (0 = exact first order)

    def describe(self) -> str:
        F, T = 1e3 * self.force_s, 1e3 * self.torque_s
        return (
            f"actuator lag (identified from the scenario's sub-UAV loops and motors): "
            f"force horizontal {F[0]:.1f} ms, vertical {F[2]:.1f} ms; torque roll/pitch "
            f"{T[0]:.1f} ms, yaw {T[2]:.1f} ms (first-order fits, residual RMS "
            f"{self.fit_rms:.3f})"
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "force_time_constants_s": self.force_s.tolist(),
            "torque_time_constants_s": self.torque_s.tolist(),
            "fit_rms": self.fit_rms,
        }


# what the identification reads from a scenario besides the model (its own digest; the
# platform and sub-UAV tables are in it) and the outer rate: not the run's seed, initial
# state or disturbances, which a campaign varies
_IDENT_FIELDS: dict[str, Any] = {
    "sub_uav_control": True,
    "allocation": True,
    "simulation": {
        "physics_step_s",
        "joint_limit_stiffness_nm_per_rad",
        "joint_limit_damping_nms_per_rad",
    },
}
_CACHE: dict[str, ActuatorLag] = {}
_CACHE_SIZE = 32


def identify_actuator_lag(scenario: Scenario, model: PlatformModel) -> ActuatorLag:
    """Fit the time constants to the simulated responses to wrench steps from hover.

    Cached on what it reads: the model, the outer rate and the scenario's
    ``_IDENT_FIELDS`` (a campaign's worker flies the same platform many times, each run
    with its own seed and initial state; `iap check` and the controller ask for the
    same one), per process and on disk (:func:`iap.disk_cache.memo`).
    """
    key = (
        f"{scenario.model_dump_json(include=_IDENT_FIELDS)}|{controller_section(scenario).rate_hz}"
        f"|{_model_digest(model)}"
    )
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = memo("actuator-lag", key, ActuatorLag, lambda: _identify(scenario, model))
    return _CACHE[key]


def _model_digest(model: PlatformModel) -> str:
    """A digest of every field of ``model`` (its arrays by value)."""
    h = hashlib.sha256()
    for f in dataclasses.fields(model):
        value = np.asarray(getattr(model, f.name))
        h.update(f"{f.name}{value.shape}{value.dtype}".encode())
        h.update(value.tobytes() if value.dtype != object else repr(value).encode())
    return h.hexdigest()


def _identify(scenario: Scenario, model: PlatformModel) -> ActuatorLag:
    responses = [_step_response(scenario, model, axis) for axis in range(6)]
    taus, residuals = np.zeros(6), []
    for group in ((0, 1), (2,), (3, 4), (5,)):  # horizontal, vertical, roll/pitch, yaw
        tau, rms = _fit_first_order([responses[a] for a in group])
        taus[list(group)] = tau
        residuals.append(rms)
    return ActuatorLag(taus[:3], taus[3:], float(np.sqrt(np.mean(np.square(residuals)))))


def _step_response(
    scenario: Scenario, model: PlatformModel, axis: int
) -> tuple[FloatArray, FloatArray]:
    """(t, normalised applied response) of a step on wrench ``axis`` (world F, body tau)."""
    sc = scenario
    dt = sc.simulation.physics_step_s
    plant = FullPlant(
        model,
        sc.simulation.joint_limit_stiffness_nm_per_rad,
        sc.simulation.joint_limit_damping_nms_per_rad,
    )
    allocator = make_allocator(sc.allocation, model)
    attitude = SubUavAttitudeController(
        model.sub_inertia_kgm2,
        model.sub_torque_max_nm,
        sc.sub_uav_control.natural_frequency_radps,
        sc.sub_uav_control.damping_ratio,
    )
    outer = max(1, round(1.0 / (controller_section(sc).rate_hz * dt)))
    inner = max(1, round(1.0 / (sc.sub_uav_control.rate_hz * dt)))
    chunk = math.gcd(outer, inner)
    hover = np.array([0.0, 0.0, -model.hover_thrust_total_n, 0.0, 0.0, 0.0])
    trim = allocator.allocate(hover, np.eye(3))
    state = plant.initial_state(
        np.zeros(3),
        np.eye(3),
        np.zeros(3),
        np.zeros(3),
        sub_attitudes=trim.attitude_cmd,
        thrust_n=plant.saturate_thrust(trim.thrust_n),
    )
    step = np.zeros(6)
    step[axis] = STEP_FORCE_N if axis < 3 else STEP_TORQUE_NM
    thrust_cmd, R_cmd = trim.thrust_n, trim.attitude_cmd
    sub_torque = np.zeros((model.n, 3))
    ts, ys = [], []
    n_steps = int(round(IDENT_DURATION_S / dt))
    for k in range(0, n_steps, chunk):
        R0 = state.R[0]
        if k % outer == 0:  # the command: hover plus the step, world force / body torque
            u = hover + step
            u_body = np.concatenate([R0.T @ u[:3], u[3:]])
            alloc = allocator.allocate(u_body, R0)
            thrust_cmd, R_cmd = alloc.thrust_n, alloc.attitude_cmd
        if k % inner == 0:
            w_sub = plant.unpack(state.x)[3]
            sub_torque = attitude.torque(state.R[1:], w_sub, R_cmd)
        state = plant.advance(state, PlantInputs(thrust_cmd, sub_torque), dt, chunk)
        w = plant.outputs(state).wrench_applied_body
        applied = np.concatenate([state.R[0] @ w[:3], w[3:]]) - hover
        ts.append((k + chunk) * dt)
        ys.append(applied[axis] / step[axis])
    return np.array(ts), np.array(ys)


def _fit_first_order(responses: Sequence[tuple[FloatArray, FloatArray]]) -> tuple[float, float]:
    """tau minimising sum (y - (1 - exp(-t / tau)))^2 over the responses, and the RMS."""
    grid = np.geomspace(1e-3, 1.0, 400)
    best = (math.inf, 0.0)
    for tau in grid:
        err = sum(float(np.sum((y - (1 - np.exp(-t / tau))) ** 2)) for t, y in responses)
        best = min(best, (err, tau))
    n = sum(len(t) for t, _ in responses)
    return float(best[1]), float(math.sqrt(best[0] / n))
