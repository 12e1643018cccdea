"""`iap check FILE`: validate a scenario; print derived quantities, U margin, terminal sets."""

from __future__ import annotations

import math

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from iap.cli.console import new_console
from iap.cli.errors import OptionError
from iap.errors import IapError, ScenarioError
from iap.model.platform import PlatformModel
from iap.model.wrench_set import WrenchBounds
from iap.reference import reference_from_scenario
from iap.scenario.loader import load_scenario
from iap.scenario.schema import scenario_warnings

#: --samples: wrench samples per attitude (each one SOCP; 10 000 take minutes).
SAMPLES_MIN, SAMPLES_MAX = 1, 10_000


def sc_source(name_or_path: str) -> str:
    """How the loader names a scenario in errors (the file, or builtin:NAME)."""
    from pathlib import Path

    p = Path(name_or_path)
    return str(p) if p.suffix == ".toml" or p.exists() else f"builtin:{name_or_path}"


def gmpc_terminal_sets(sc, model, source: str, console: Console | None = None) -> tuple:
    """gmpc's terminal sets; gains for which they do not exist are a ScenarioError naming
    controller.geometric when the controller is gmpc (else a printed note)."""
    from iap.control.gmpc.plan import PlanLimits, terminal_sets

    try:
        target = reference_from_scenario(sc, model.com_in_mp_m)
        return tuple(terminal_sets(sc, model, PlanLimits.from_scenario(sc, model), target))
    except ScenarioError as err:  # a gmpc setting the scenario cannot fly (its field named)
        if sc.controller.kind == "gmpc":
            raise ScenarioError(err.field, err.expected, err.got, source) from err
        if console is not None:
            console.print(f"warning: gmpc cannot plan here: {err}", markup=False, soft_wrap=True)
        return ()
    except IapError as err:  # no producible set: the sub-UAVs cannot hold hover with U's torques
        if console is not None:
            console.print(f"warning: gmpc cannot plan here: {err}", markup=False, soft_wrap=True)
        return ()
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as err:
        expected = (
            "gains for which gmpc's terminal sets exist (Propositions 1-2, e.g. k3_per_s "
            f"x k4_per_s > h21 / (4 h22)); computing them failed with {type(err).__name__}"
        )
        if sc.controller.kind == "gmpc":
            g = sc.controller.geometric
            raise ScenarioError(
                "controller.geometric",
                expected,
                f"k1..k4 = {g.k1_per_s:g}, {g.k2_per_s:g}, {g.k3_per_s:g}, {g.k4_per_s:g}",
                source,
            ) from err
        if console is not None:
            console.print(
                f"warning: controller.geometric: not {expected} (gmpc could not fly this)",
                markup=False,
                soft_wrap=True,
            )
        return ()


def check(
    scenario: str = typer.Argument(..., help="Built-in scenario name or a TOML file."),
    samples: int = typer.Option(200, "--samples", help="Wrench samples per attitude for U."),
) -> None:
    """Validate a scenario; print m_t, w_c, M_t, B's conditioning and whether U is producible.

    Exit code: 0 valid and U producible, 1 U not producible (or the platform cannot
    hover), 2 invalid (every check `iap run` makes)."""
    from iap.model.active_set import planning_model
    from iap.model.capability import check_wrench_capability

    if not SAMPLES_MIN <= samples <= SAMPLES_MAX:
        raise OptionError("--samples", f"an integer in {SAMPLES_MIN} .. {SAMPLES_MAX}", samples)
    sc = load_scenario(scenario)
    warnings = scenario_warnings(sc)
    model = PlatformModel.from_scenario(sc)
    bounds = WrenchBounds.from_limits(sc.limits, model.mass_total_kg, model.gravity_mps2)
    console = new_console()
    np.set_printoptions(precision=4, suppress=True)
    t = Table("quantity", "value", title=f"{sc.name}: valid")
    B = model.allocation_matrix
    sv = np.linalg.svd(B, compute_uv=False)
    t.add_row("sub-UAVs n", str(model.n))
    t.add_row("total mass m_t (kg), eq. 1", f"{model.mass_total_kg:.4g}")
    t.add_row("hover thrust m_t g (N)", f"{model.hover_thrust_total_n:.4g}")
    t.add_row("max total thrust (N)", f"{model.thrust_max_n.sum():.4g}")
    t.add_row("system COM w_c in {F2} (m)", str(model.com_in_mp_m))
    t.add_row("inertia M_t (kg m^2), eq. 1", str(model.inertia_total_kgm2))
    t.add_row("B: rank, singular values", f"{np.linalg.matrix_rank(B)}, {sv}")
    t.add_row("U force frame", sc.limits.force_frame)
    try:
        rep = check_wrench_capability(
            model, bounds, math.radians(sc.limits.tilt_max_deg), n_wrench_samples=samples
        )
    except IapError as err:  # the conic solver failed on these numbers
        raise ScenarioError(
            "limits / sub_uav",
            "numbers the capability check can solve with (U against the sub-UAVs' thrust "
            "and cones)",
            str(err),
            sc_source(scenario),
        ) from err
    t.add_row("U inside producible wrench set", f"{'yes' if rep.inside else 'NO'}")
    t.add_row("U margin (relative)", f"{rep.margin:+.3f}")
    console.print(t)
    console.print(rep.describe())
    for w in warnings:
        console.print(f"warning: {w}", markup=False, soft_wrap=True)
    plan_model = planning_model(sc, model)  # cones less allocation.cone_margin_deg
    sets = gmpc_terminal_sets(sc, plan_model, sc_source(scenario), console)
    if sets:
        from iap.control.gmpc.plan import PlanLimits, plan_report

        console.print(
            f"gmpc plan set (docs/gmpc.md; joint cones {sc.allocation.cone_margin_deg:g} deg "
            "inside the physical ones, allocation.cone_margin_deg):"
        )
        target = reference_from_scenario(sc, plan_model.com_in_mp_m)
        plan = PlanLimits.from_scenario(sc, plan_model)
        for line in plan_report(sc, plan_model, plan, target):
            console.print(f"  {line}")
        console.print("gmpc terminal sets (Propositions 1-2; levels computed and certified here):")
    for ts in sets:
        console.print(f"  {ts.describe()}")
    if not rep.inside:
        why = "the platform cannot hover" if not rep.hover_feasible else "U is not producible"
        new_console(stderr=True).print(
            f"{sc.name}: valid, but {why} (margin {rep.margin:+.3f}): exit 1", markup=False
        )
        raise typer.Exit(1)
