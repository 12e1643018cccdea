"""`iap bus SCENARIO`: Swarmlink bus load and setpoint latency for a scenario's n and rates.

Uses the scenario's ``[bus]`` table (defaults if it has none), with options to change
it. Prints the traffic table, the load (actual and worst-case stuffing), the
worst-case setpoint latency (response-time analysis), and the load and latency
percentiles of a bus-only simulation; ``--fly`` also flies the scenario in closed loop
with the bus and with an ideal link and prints the change in settling time.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from rich.table import Table

from iap.cli.console import new_console, sim_progress
from iap.cli.errors import OptionError
from iap.cli.options import CONTROLLER_HELP
from iap.control.registry import CONTROLLER_KINDS
from iap.errors import ScenarioError
from iap.scenario.loader import load_scenario, with_overrides
from iap.scenario.schema import MAX_DURATION_S


def _g(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def _ms(x) -> str:
    return "-" if x is None else f"{1e3 * x:.3f}"


def bus(
    scenario: str = typer.Argument(..., help="Built-in scenario name or a TOML file."),
    kind: str | None = typer.Option(None, "--kind", help="classic or fd."),
    bitrate: int | None = typer.Option(None, "--bitrate", help="Nominal bitrate (bit/s)."),
    data_bitrate: int | None = typer.Option(None, "--data-bitrate", help="FD data bitrate."),
    setpoint_rate: float | None = typer.Option(None, "--setpoint-rate", help="Groups/s (Hz)."),
    telemetry_rate: float | None = typer.Option(None, "--telemetry-rate", help="Hz."),
    auth: bool | None = typer.Option(None, "--auth/--no-auth", help="SecOC MACs (FD only)."),
    duration: float = typer.Option(2.0, "--duration", help="Bus-only simulation length (s)."),
    fly: bool = typer.Option(False, "--fly", help="Also fly closed loop: bus vs ideal link."),
    controller: str | None = typer.Option(
        None, "--controller", help=f"With --fly. {CONTROLLER_HELP}"
    ),
    json_out: Path | None = typer.Option(None, "--json", help="Write the results as JSON."),
) -> None:
    """Bus load and setpoint latency percentiles of the scenario's Swarmlink bus."""
    from iap.bus.study import analyse, simulate_bus_only, timing_of
    from iap.model.platform import PlatformModel
    from iap.scenario.schema import BusConfig

    if not (math.isfinite(duration) and 0.0 < duration <= MAX_DURATION_S):
        raise OptionError("--duration", f"a time in s, > 0 and <= {MAX_DURATION_S:g}", duration)
    if json_out is not None and json_out.is_dir():
        raise OptionError("--json", "a file to write (it is a folder)", str(json_out))
    sc = load_scenario(scenario)
    bus_data = (sc.bus or BusConfig()).model_dump()
    for key, value in (
        ("kind", kind),
        ("nominal_bitrate_bps", bitrate),
        ("data_bitrate_bps", data_bitrate),
        ("setpoint_rate_hz", setpoint_rate),
        ("telemetry_rate_hz", telemetry_rate),
    ):
        if value is not None:
            bus_data[key] = value
    if auth is not None:
        bus_data["auth"]["enabled"] = auth
    if controller is not None and controller not in CONTROLLER_KINDS:
        raise ScenarioError(
            "controller.kind",
            f"one of {', '.join(CONTROLLER_KINDS)}",
            controller,
            option="--controller",
        )
    overrides = {} if controller is None else {"controller.kind": controller}
    sc = with_overrides(sc, bus=bus_data, **overrides)
    cfg, model = sc.bus, PlatformModel.from_scenario(sc)
    timing = timing_of(cfg)
    an = analyse(
        model.n,
        timing,
        cfg.setpoint_rate_hz,
        cfg.telemetry_rate_hz,
        cfg.heartbeat_rate_hz,
        cfg.auth.enabled,
        cfg.auth.mac_bytes,
    )
    console = new_console()
    rates = f"{cfg.nominal_bitrate_bps / 1e6:g} Mbit/s"
    if cfg.kind == "fd":
        rates += f", data {cfg.data_bitrate_bps / 1e6:g} Mbit/s"
    title = (
        f"{sc.name}: n = {model.n}, {cfg.kind} CAN {rates}, setpoints "
        f"{cfg.setpoint_rate_hz:g} Hz, telemetry {cfg.telemetry_rate_hz:g} Hz, "
        f"auth {'on' if cfg.auth.enabled else 'off'}"
    )
    t = Table(
        "message",
        "frames/s",
        "payload B",
        "wire B",
        "bits (actual)",
        "bits (worst)",
        "load share",
        title=title,
    )
    for line in an.lines:
        share = line.frames_per_s * line.bits_typical  # proportional, shown normalised
        t.add_row(
            line.name,
            f"{line.frames_per_s:g}",
            str(line.payload_bytes),
            str(line.wire_bytes),
            f"{line.bits_typical:.1f}",
            str(line.bits_worst),
            f"{share / sum(x.frames_per_s * x.bits_typical for x in an.lines):.1%}",
        )
    console.print(t)
    step_s = 1.0 / sc.sub_uav_control.rate_hz
    sim = simulate_bus_only(cfg, model, duration, step_s, sc.simulation.seed)
    lat, app_lat = sim["setpoint_latency_s"], sim["applied_latency_s"]
    console.print(
        f"bus load: {an.load_typical:.1%} (actual stuffing), {an.load_worst:.1%} (worst case), "
        f"{sim['load']:.1%} simulated over {duration:g} s"
    )
    console.print(
        f"setpoint latency (group release -> COMMIT delivered), ms: p50 {_ms(lat['p50'])}, "
        f"p99 {_ms(lat['p99'])}, max {_ms(lat['max'])}; worst case (analysis) "
        f"{_ms(an.setpoint_latency_worst_s)}"
        + ("" if an.setpoint_latency_worst_s is not None else " (bus overloaded)")
    )
    console.print(
        f"applied at the sub-UAVs (next {1e3 * step_s:g} ms loop instant), ms: "
        f"p50 {_ms(app_lat['p50'])}, p99 {_ms(app_lat['p99'])}, max {_ms(app_lat['max'])}"
    )
    result = {
        "scenario": sc.name,
        "bus": cfg.model_dump(),
        "analysis": an.as_dict(),
        "simulation": {
            k: sim[k] for k in ("load", "setpoint_latency_s", "applied_latency_s", "error_frames")
        },
    }
    if fly:
        result["closed_loop"] = _fly(sc, console)
    if json_out is not None:
        json_out.write_text(json.dumps(result, indent=2) + "\n")
        console.print(f"wrote {json_out}")


def _fly(sc, console) -> dict:
    from iap.analysis.metrics import summarize
    from iap.sim.loop import Simulation

    out = {}
    err = new_console(stderr=True)
    for label, s in (("ideal", with_overrides(sc, bus=None)), ("bus", sc)):
        err.print(
            f"flying {sc.name} [{sc.controller.kind}] with the {label} link ...", markup=False
        )
        with sim_progress(err, f"{label} link") as bar:
            task = bar.add_task("sim", total=s.duration_s)
            sim = Simulation(s)
            result = sim.run(progress=lambda t, task=task, bar=bar: bar.update(task, completed=t))
        out[label] = summarize(result, sim.model, sim.bounds)
    i, b = out["ideal"], out["bus"]
    bb = b["bus"]
    lat = bb["setpoint_latency_s"]
    d = None
    if i["settling_time_s"] is not None and b["settling_time_s"] is not None:
        d = b["settling_time_s"] - i["settling_time_s"]
    console.print(
        f"closed loop [{sc.controller.kind}]: ideal link {i['status']}, settling "
        f"{i['settling_time_s']} s; bus {b['status']}, settling {b['settling_time_s']} s "
        f"(change {'-' if d is None else f'{d:+.3f} s'}); bus load {bb['load']:.1%}, setpoint "
        f"latency ms p50 {_ms(lat['p50'])} p99 {_ms(lat['p99'])} max {_ms(lat['max'])}; "
        f"final error {_g(b['final_position_error_m'])} m "
        f"(ideal {_g(i['final_position_error_m'])})",
        markup=False,
    )
    return {
        "controller": sc.controller.kind,
        "settling_time_ideal_s": i["settling_time_s"],
        "settling_time_bus_s": b["settling_time_s"],
        "settling_change_s": d,
        "status_ideal": i["status"],
        "status_bus": b["status"],
        "bus": {
            k: bb[k]
            for k in (
                "load",
                "setpoint_latency_s",
                "applied_latency_s",
                "error_frames",
                "failed_sub_uavs",
                "events_total",
            )
        },
    }
