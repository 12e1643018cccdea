"""Settings of the `gmpc` controller, the ``[controller.gmpc]`` table (docs/gmpc.md).

They live outside the ``iap.control.gmpc`` package only while that package is being
refactored; the registry (iap.control.registry) pairs them with gmpc's factory. gmpc
reads them, and the geometric gains of its terminal laws, from the scenario.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

from pydantic import Field, Strict

from iap.fields import NonNegFloat, PositiveFloat, StrictBool, StrictModel

if TYPE_CHECKING:
    from iap.control.geometric import GeometricGains
    from iap.scenario.schema import Scenario


class GmpcWeights(StrictModel):
    """Stage and terminal weights of the OCP (8), Propositions 1-2 (defaults: docs/gmpc.md)."""

    q_attitude: Annotated[NonNegFloat, Field(description="Stage weight on tr(I - R_e) [-]")] = 4.0
    q11: Annotated[NonNegFloat, Field(description="N_r stage weight on |e_R|^2 [-]")] = 2.0
    q12: Annotated[
        NonNegFloat, Field(description="N_r stage weight on |w0 - w_d|^2, w_d of (9) [s^2/rad^2]")
    ] = 0.5
    r1: Annotated[NonNegFloat, Field(description="N_r stage weight on |tau0|^2 [1/(N m)^2]")] = 0.05
    q21: Annotated[NonNegFloat, Field(description="N_t stage weight on |p_e|^2 [1/m^2]")] = 4.0
    q22: Annotated[
        NonNegFloat, Field(description="N_t stage weight on |v0 - v_d|^2, v_d of (13) [s^2/m^2]")
    ] = 1.0
    r21: Annotated[
        NonNegFloat, Field(description="N_t stage weight on |F0 + m_t R0^T g e3|^2 [1/N^2]")
    ] = 0.01
    # on |F - F_previous step|^2 at stage 0 (1/N^2): smooths the command, but with the
    # sub-UAVs' lag it can make the approach oscillate (docs/gmpc.md); off by default
    force_rate: Annotated[
        NonNegFloat,
        Field(
            description="Weight on |F - F_previous|^2 at stage 0; 0 = off (docs/gmpc.md) [1/N^2]"
        ),
    ] = 0.0
    h11: Annotated[
        PositiveFloat, Field(description="V_r terminal weight of |w0 - w_d|^2 [s^2/rad^2]")
    ] = 1.0
    h21: Annotated[PositiveFloat, Field(description="V_t terminal weight of |p_e|^2 [1/m^2]")] = 1.0
    h22: Annotated[
        PositiveFloat, Field(description="V_t terminal weight of |v0 - v_d|^2 [s^2/m^2]")
    ] = 1.0


class GmpcConfig(StrictModel):
    """The geometric MPC `gmpc` (docs/gmpc.md): horizon, weights, softening, budget."""

    horizon_steps: Annotated[
        Annotated[int, Strict(), Field(ge=2, le=200)],
        Field(description="Prediction horizon N [steps]"),
    ] = 20
    step_s: Annotated[PositiveFloat, Field(description="Prediction step [s]")] = 0.05
    weights: Annotated[
        GmpcWeights, Field(description="Stage and terminal weights of the OCP (8)")
    ] = GmpcWeights()
    # Exact penalties of the softened constraints, per unit of normalised violation:
    # state constraints (speed, tilt, obstacles) and the terminal sets.
    state_slack_weight: Annotated[
        PositiveFloat,
        Field(description="Penalty per unit of normalised speed, tilt or obstacle violation [-]"),
    ] = 1.0e5
    terminal_slack_weight: Annotated[
        PositiveFloat,
        Field(description="Penalty per unit of normalised terminal-set violation [-]"),
    ] = 1.0e2
    # The sub-UAVs' lag (identified from this scenario, iap.control.actuator_lag) in the
    # prediction: the state carries the applied force; the command may lead it by at
    # most force_lead_max_n per axis, and U's force bounds shrink by the margin that
    # lead needs (docs/gmpc.md). False: the paper's model, force applied at once.
    actuator_lag: Annotated[
        StrictBool,
        Field(description="Predict the sub-UAVs' identified lag (false: the paper's model)"),
    ] = True
    force_lead_max_n: Annotated[
        PositiveFloat,
        Field(description="Most the command may lead the applied force, per axis [N]"),
    ] = 2.0
    torque_lead_max_nm: Annotated[
        PositiveFloat,
        Field(description="Most the command may lead the applied torque, per body axis [N m]"),
    ] = 1.0
    # Disturbance observer (iap.control.disturbance_observer): offset-free tracking.
    disturbance_observer: Annotated[
        StrictBool, Field(description="Estimate the disturbance for offset-free tracking")
    ] = True
    observer_time_constant_s: Annotated[
        PositiveFloat, Field(description="Time constant of the disturbance observer [s]")
    ] = 0.3
    # The force estimate as a thrust-to-mass error, a world-fixed and a body-fixed part
    # (iap.control.force_split), predicted over the horizon with the planned attitudes
    # and force (False: one world-frame force held constant over the horizon).
    observer_force_split: Annotated[
        StrictBool,
        Field(description="Estimate gain error, world- and body-fixed force apart"),
    ] = True
    observer_force_noise_n: Annotated[
        PositiveFloat,
        Field(description="Noise of the measured disturbance force, std per axis [N]"),
    ] = 0.5
    observer_force_prior_n: Annotated[
        PositiveFloat,
        Field(description="Prior std of each part of the disturbance force, per axis [N]"),
    ] = 2.0
    observer_gain_error: Annotated[
        PositiveFloat,
        Field(
            description=(
                "Prior std of the thrust-to-mass error k m_t / m_p - 1 (thrust-gain and "
                "mass tolerance) [-]"
            )
        ),
    ] = 0.15
    # Margins the plan keeps inside the limits (the lag model and the lead margin
    # replace the old 0.12 m/s and 5 %). The speed keeps 0.03 m/s: with model mismatch
    # and gusts the observer's lag lets the platform overshoot the planned speed by up
    # to 0.031 m/s (100 mismatch-campaign starts, docs/campaigns.md); 0 for none.
    speed_margin_mps: Annotated[
        NonNegFloat, Field(description="The MPC plans with v_max minus this [m/s]")
    ] = 0.03
    # The plan bounds the MP's roll and pitch rates, so that a sub-UAV held at its
    # narrowed joint cone does not trail the turning MP onto its stop; null: derived
    # from the cone margin and the sub-UAV loop (plan.tilt_rate_bound_radps).
    tilt_rate_max_radps: Annotated[
        PositiveFloat | None,
        Field(
            description=(
                "Bound on the MP's roll and pitch rates in the plan (soft); null = derived "
                "from allocation.cone_margin_deg and the sub-UAV loop [rad/s]"
            )
        ),
    ] = None
    force_margin: Annotated[
        Annotated[float, Strict(), Field(ge=0.0, lt=1.0)],
        Field(description="Fraction of F_m,h and F_m,z kept as margin [-]"),
    ] = 0.0
    thrust_gain_max: Annotated[
        Annotated[float, Strict(), Field(ge=1.0, le=2.0)],
        Field(
            description=(
                "Largest ratio of applied to commanded thrust the sub-UAVs may have (their "
                "spec); the MPC plans with U's force and torque bounds divided by it, so "
                "the applied wrench stays in U [-]"
            )
        ),
    ] = 1.0
    obstacle_margin_m: Annotated[
        NonNegFloat, Field(description="Keep-out distance beyond each obstacle's radius [m]")
    ] = 0.3
    # Plan inside the producible wrench set W_in too (iap.model.producible_set), with
    # about this many facets for its force polytope (more: closer to W, larger QPs).
    producible_set: Annotated[
        StrictBool, Field(description="Plan inside the producible wrench set W_in too")
    ] = True
    producible_force_facets: Annotated[
        Annotated[int, Strict(), Field(ge=8, le=128)],
        Field(description="About this many facets for W_in's force polytope [-]"),
    ] = 32
    # Per-solve time budget; None = the control period 1 / rate_hz. Solves over it are
    # always counted; with enforce_time_budget they are replaced by the fallback (what
    # a real-time deployment wants). Off by default so that a simulation does not
    # depend on the load of the machine it runs on (replays reproduce exactly).
    time_budget_s: Annotated[
        PositiveFloat | None,
        Field(description="Per-solve time budget; null = the control period 1 / rate_hz [s]"),
    ] = None
    shifted_fallback_max_s: Annotated[
        PositiveFloat,
        Field(
            description=(
                "After a failed solve the previous plan's inputs are flown open loop for at "
                "most this long since the last good solve; then the terminal laws (feedback) "
                "take over [s]"
            )
        ),
    ] = 0.25
    enforce_time_budget: Annotated[
        StrictBool, Field(description="Replace solves over the budget by the fallback (real time)")
    ] = False
    # SQP iterations: to convergence on the first step, then one per step (RTI).
    first_step_sqp_iterations: Annotated[
        Annotated[int, Strict(), Field(ge=1, le=200)],
        Field(description="SQP iterations on the first step (to convergence) [-]"),
    ] = 50
    iterations_per_step: Annotated[
        Annotated[int, Strict(), Field(ge=1, le=50)],
        Field(description="SQP iterations per later step (1 = RTI) [-]"),
    ] = 1
    # Working sets of facets (iap.control.gmpc.working_set): each QP carries this many
    # facets of every round bound per stage, chosen at the warm start; every facet is
    # checked at the solution and a missing one is added and the QP solved again, so
    # the applied solution is the full QP's. 0: every facet. The acados backend only:
    # the IPOPT reference always carries every facet.
    facet_working_set: Annotated[
        Annotated[int, Strict(), Field(ge=0, le=128)],
        Field(description="Facets per round bound and stage in each QP; 0 = all [-]"),
    ] = 6
    facet_working_set_rounds: Annotated[
        Annotated[int, Strict(), Field(ge=1, le=20)],
        Field(
            description=(
                "QP solves of a step with widened working sets before the step fails "
                "(the fallbacks take over) [-]"
            )
        ),
    ] = 4


# The scenario's [controller] model is built at import from the registry
# (iap.scenario.schema.ControllerConfig), so a type checker sees none of its tables:
# gmpc reads it through these.


def gmpc_settings(scenario: Scenario) -> GmpcConfig:
    """``scenario.controller.gmpc``: the ``[controller.gmpc]`` table."""
    controller: Any = scenario.controller
    cfg: GmpcConfig = controller.gmpc
    return cfg


def geometric_gains(scenario: Scenario) -> GeometricGains:
    """``scenario.controller.geometric``: the gains of gmpc's terminal laws."""
    controller: Any = scenario.controller
    gains: GeometricGains = controller.geometric
    return gains


def outer_rate_hz(scenario: Scenario) -> float:
    """``scenario.controller.rate_hz``: the outer loop's rate (Hz)."""
    controller: Any = scenario.controller
    rate: float = controller.rate_hz
    return rate
