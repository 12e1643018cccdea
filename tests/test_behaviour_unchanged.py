"""The three reference flights keep every deterministic summary field (issue 12: the
refactors change no behaviour). The recorded values are in tests/fixtures/behaviour/;
tests/behaviour_record.py writes them. Each flight runs in a fresh interpreter with the
CPU-dependent arithmetic (the BLAS kernels, numpy's SIMD loops) pinned, as recorded."""

from __future__ import annotations

import json
import math

import pytest
from behaviour_record import FIXTURES, SCENARIOS, fly_pinned


def _differences(recorded, now, path=""):
    if isinstance(recorded, float) or isinstance(now, float):
        if recorded is None or now is None:
            return [] if recorded == now else [(path, recorded, now)]
        same = math.isclose(recorded, now, rel_tol=1e-6, abs_tol=1e-6)
        return [] if same else [(path, recorded, now)]
    if isinstance(recorded, list) and isinstance(now, list) and len(recorded) == len(now):
        return [
            d
            for i, (a, b) in enumerate(zip(recorded, now, strict=True))
            for d in _differences(a, b, f"{path}[{i}]")
        ]
    return [] if recorded == now else [(path, recorded, now)]


@pytest.mark.parametrize("name", SCENARIOS)
def test_reference_flight_summary_is_unchanged(name):
    recorded = json.loads((FIXTURES / f"{name}.json").read_text())
    now = fly_pinned(name)
    assert sorted(now) == sorted(recorded), "the summary's fields changed"
    diffs = [d for key in recorded for d in _differences(recorded[key], now[key], key)]
    assert not diffs, f"{len(diffs)} fields differ, first: {diffs[:5]}"
