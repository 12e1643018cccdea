"""The loop's setpoint link (iap.sim.link), target override and log column declarations."""

from __future__ import annotations

import re

import numpy as np

from iap.bus.link import BusLink
from iap.reference import Reference
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.columns import LAYOUT, column_names
from iap.sim.link import IdealLink, MirroredLink
from iap.sim.loop import Simulation
from iap.sim.trajectory_log import COLUMN_DOCS, CONTROLLER_COLUMNS, trajectory_columns


def _short(**overrides):
    sc = load_scenario("paper-flight")
    return with_overrides(sc, duration_s=0.2, **{"controller.kind": "geometric"}, **overrides)


def test_the_scenario_chooses_the_link():
    assert isinstance(Simulation(_short()).link, IdealLink)
    assert isinstance(Simulation(_short(bus={})).link, BusLink)


def test_ideal_link_delivers_the_latest_command_unchanged():
    link = IdealLink()
    T, R = np.array([1.0, 2.0, 3.0]), np.stack([np.eye(3)] * 3)
    link.command(0.0, T, R)
    assert link.deliver(0.004, None, None) == (T, R)
    assert link.finish(1.0) is None


class _Recorder:
    """A SetpointLink around another that records what it was asked and what it gave."""

    def __init__(self, inner):
        self.inner, self.commands, self.delivered = inner, [], []

    def command(self, t_s, thrust_n, R_cmd):
        self.commands.append((t_s, thrust_n.copy()))
        self.inner.command(t_s, thrust_n, R_cmd)

    def deliver(self, t_s, plant, state):
        out = self.inner.deliver(t_s, plant, state)
        self.delivered.append((t_s, out[0].copy()))
        return out

    def finish(self, t_end_s):
        return self.inner.finish(t_end_s)


def test_run_commands_every_outer_step_and_delivers_every_chunk():
    sim = Simulation(_short())
    rec = _Recorder(sim.link)
    mirrored = []
    res = sim.run(link=MirroredLink(rec, lambda t, R, T: mirrored.append((t, T.copy()))))
    t_log = res.trajectory["t_s"]
    assert [c[0] for c in rec.commands] == list(t_log)  # one command per logged step
    assert [m[0] for m in mirrored] == list(t_log)
    assert all(np.array_equal(m[1], c[1]) for m, c in zip(mirrored, rec.commands, strict=True))
    assert len(rec.delivered) == round(0.2 / (sim.chunk * sim.dt))  # every chunk
    assert res.bus is None


def test_the_bus_link_reports_through_finish():
    sim = Simulation(_short(bus={}))
    res = sim.run(link=MirroredLink(sim.link, lambda t, R, T: None))
    assert res.bus is not None and res.bus["kind"] == "classic"


def test_a_target_override_replaces_the_reference():
    sim = Simulation(_short())
    seen = []

    class Up:  # a TargetOverride: 0.1 m higher (NED -z) than the scenario's target
        def reference(self, t_s, ref):
            seen.append(t_s)
            return Reference(p_m=ref.p_m - np.array([0.0, 0.0, 0.1]), R=ref.R)

    res = sim.run(target=Up())
    tr = res.trajectory
    assert seen == list(tr["t_s"])
    ref0 = sim.reference.at(0.0)
    p0 = ref0.p_m - ref0.R @ sim.model.com_in_mp_m
    assert np.allclose(tr["pd_z_m"], p0[2] - 0.1)


def test_every_column_is_declared_once_with_a_doc():
    names = column_names(6)
    assert names == trajectory_columns(6) and len(set(names)) == len(names)
    assert CONTROLLER_COLUMNS == tuple(names[-len(CONTROLLER_COLUMNS) :])
    patterns = [re.escape(k).replace(r"\*", ".+").replace(r"\{i\}", r"\d+") for k in COLUMN_DOCS]
    assert all(any(re.fullmatch(p, c) for p in patterns) for c in names)
    assert all(c.description for g in LAYOUT for c in g.columns)
