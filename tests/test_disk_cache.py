"""iap.disk_cache: a result computed once is loaded, bit for bit, by the next process;
any other key or code computes again; a damaged file is computed again and replaced."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import make_model, star_joints

import iap.control.actuator_lag as actuator_lag
import iap.disk_cache as disk_cache
import iap.model.producible_set as producible_set
from iap.model.active_set import planning_model
from iap.scenario.loader import load_scenario


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    """The disk cache on, in a folder of its own."""
    monkeypatch.delenv(disk_cache.OFF_ENV, raising=False)
    monkeypatch.setenv("IAP_CACHE_DIR", str(tmp_path))
    return tmp_path / "results"


def _never():
    raise AssertionError("computed, though the result was on disk")


def _small_set():
    """W_in of a small platform, through the public call (per-process cache cleared)."""
    producible_set._compute_cached.cache_clear()
    model = make_model(star_joints(4))
    box = producible_set.force_box_bound_n(model.hover_thrust_total_n, 10.0, 10.0)
    tn = producible_set.fibonacci_sphere(12)
    return producible_set.compute_producible_set(model, tn, np.full(12, 0.5), box, 12)


def _same(a, b):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), f.name
        else:
            assert x == y, f.name


def test_a_producible_set_is_computed_once_and_loaded_bit_for_bit(cache_dir, monkeypatch):
    first = _small_set()
    assert len(list((cache_dir / "producible-set").glob("*.json"))) == 1
    monkeypatch.setattr(producible_set, "_compute", lambda *a: _never())
    _same(first, _small_set())


def test_the_lag_is_identified_once_and_loaded(cache_dir, monkeypatch):
    sc = load_scenario("paper-flight")
    lag = actuator_lag.ActuatorLag(np.array([0.11, 0.11, 0.03]), np.array([0.02, 0.02, 0.1]), 0.07)
    monkeypatch.setattr(actuator_lag, "_CACHE", {})
    monkeypatch.setattr(actuator_lag, "_identify", lambda *a: lag)
    actuator_lag.identify_actuator_lag(sc, planning_model(sc))
    monkeypatch.setattr(actuator_lag, "_CACHE", {})  # a new process: only the disk has it
    monkeypatch.setattr(actuator_lag, "_identify", lambda *a: _never())
    _same(lag, actuator_lag.identify_actuator_lag(sc, planning_model(sc)))


def test_another_key_or_another_code_computes_again(cache_dir, monkeypatch):
    lag = actuator_lag.ActuatorLag(np.zeros(3), np.ones(3), 0.5)
    calls = []

    def compute():
        calls.append(1)
        return lag

    disk_cache.memo("k", "a", actuator_lag.ActuatorLag, compute)
    disk_cache.memo("k", "a", actuator_lag.ActuatorLag, compute)
    assert len(calls) == 1
    disk_cache.memo("k", "b", actuator_lag.ActuatorLag, compute)
    assert len(calls) == 2
    monkeypatch.setattr(disk_cache, "_code", lambda: "edited source")
    disk_cache.memo("k", "a", actuator_lag.ActuatorLag, compute)
    assert len(calls) == 3


def test_a_damaged_file_is_computed_again_and_replaced(cache_dir):
    lag = actuator_lag.ActuatorLag(np.zeros(3), np.ones(3), 0.5)
    disk_cache.memo("k", "a", actuator_lag.ActuatorLag, lambda: lag)
    (path,) = (cache_dir / "k").glob("*.json")
    path.write_text('{"force_s": ')  # cut off mid-write by another process's crash
    again = disk_cache.memo("k", "a", actuator_lag.ActuatorLag, lambda: lag)
    _same(lag, again)
    assert json.loads(path.read_text())["fit_rms"] == 0.5


def test_off_computes_every_time(cache_dir, monkeypatch):
    monkeypatch.setenv(disk_cache.OFF_ENV, "1")
    calls = []
    for _ in range(2):
        disk_cache.memo("k", "a", actuator_lag.ActuatorLag, lambda: calls.append(1) or None)
    assert len(calls) == 2
    assert not cache_dir.exists()


def test_an_unwritable_cache_keeps_nothing_and_the_result_is_used(tmp_path, monkeypatch):
    monkeypatch.delenv(disk_cache.OFF_ENV, raising=False)
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("IAP_CACHE_DIR", str(blocker))  # results/ cannot be made under it
    lag = actuator_lag.ActuatorLag(np.zeros(3), np.ones(3), 0.5)
    _same(lag, disk_cache.memo("k", "a", actuator_lag.ActuatorLag, lambda: lag))
    assert blocker.read_text() == ""
