"""Fuzzing the CLI with broken scenario files and arguments (hypothesis, bounded).

Each call must end in exit 2 with one line naming the file and the field (or the
option), or in a finished command: `check` printing its table, `run` a valid
summary.json. Never a traceback, never "wrote" for a file that was not written.
"""

import contextlib
import io
import json
import os
import re
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from iap.analysis.metrics import STATUSES
from iap.cli.app import main
from iap.scenario.loader import builtin_text

BASE = builtin_text("paper-flight").replace('kind = "gmpc"', 'kind = "geometric"', 1)
LINES = BASE.splitlines()
ASSIGNMENTS = [i for i, line in enumerate(LINES) if re.match(r"^\w+ = ", line)]

toml_scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda x: (
            "nan"
            if x != x
            else ("inf" if x == float("inf") else "-inf")
            if abs(x) == float("inf")
            else repr(x)
        )
    ),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.sampled_from(
        [
            "true",
            "false",
            '"1.5"',
            '""',
            '"gmpc"',
            "1e308",
            "-1e308",
            "1e-300",
            "0",
            "-0.0",
            "5e-324",
            "1979-05-27",
            '"\\u00e9t\\u00e9"',
        ]
    ),
    st.text(alphabet="abcxyz019 ._-", max_size=8).map(lambda s: json.dumps(s)),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]"),
        st.dictionaries(st.sampled_from(["a", "x", "kind"]), inner, max_size=2).map(
            lambda d: "{" + ", ".join(f"{k} = {v}" for k, v in d.items()) + "}"
        ),
    ),
    max_leaves=6,
)


@st.composite
def broken_files(draw) -> bytes:
    """paper-flight with a few values replaced, lines dropped or added, bytes cut."""
    lines = list(LINES)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["value", "value", "value", "drop", "unknown", "garbage"]))
        i = draw(st.sampled_from(ASSIGNMENTS))
        key = lines[i].split(" = ", 1)[0] if " = " in lines[i] else "x"
        if kind == "value":
            lines[i] = f"{key} = {draw(toml_values)}"
        elif kind == "drop":
            lines[i] = "# dropped"
        elif kind == "unknown":
            lines.insert(i, f"{draw(st.sampled_from(['colour', 'mass', 'seed2']))} = 1")
        else:
            lines.insert(i, draw(st.sampled_from(["[[sub_uav]]", "[limits]", "= 3", "x = [["])))
    data = ("\n".join(lines) + "\n").encode()
    if draw(st.booleans()) and draw(st.integers(0, 9)) == 0:  # rarely: cut or bad bytes
        data = data[: draw(st.integers(0, len(data)))] + draw(st.sampled_from([b"", b"\xff"]))
    return data


def call(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def assert_named_error(err: str, prefix: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(prefix), err
    assert "Traceback" not in err and "run with --debug" not in err, err


# Bounded for the suite (~20 s on 2 cores, the same examples each time); to hunt,
# IAP_FUZZ_SCALE=10 runs ten times as many fresh examples.
SCALE = int(os.environ.get("IAP_FUZZ_SCALE", "1"))
FUZZ = settings(
    max_examples=60 * SCALE,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=SCALE == 1,
    database=None,
)


@FUZZ
@given(broken_files())
def test_a_broken_file_given_to_check_is_one_named_line_and_exit_2_or_a_full_check(data):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "fuzz.toml"
        f.write_bytes(data)
        code, out, err = call(["check", str(f), "--samples", "3"])
        assert "Traceback" not in out + err
        if code == 2:
            assert_named_error(err, f"error: {f}: field '")
        else:
            assert code in (0, 1), (code, out, err)
            assert ": valid" in out and "U margin" in out, (out, err)


numbers = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False),
    st.sampled_from([0.0, -1.0, 1e-9, 0.3, 0.5, 2.0, 40.0, 1e6]),
)
NUMERIC = [
    i
    for i in ASSIGNMENTS
    if re.match(r"^\w+ = -?[0-9.]+(\s|$)", LINES[i]) and "seed" not in LINES[i]
]


@settings(FUZZ, max_examples=8 * SCALE)
@given(st.sampled_from(NUMERIC), numbers, st.booleans())
def test_a_run_of_a_mutated_file_is_exit_2_named_or_a_finished_run_with_a_valid_summary(
    i, value, plots
):
    lines = list(LINES)
    lines[i] = f"{lines[i].split(' = ', 1)[0]} = {value!r}"
    with tempfile.TemporaryDirectory() as d:
        f, o = Path(d) / "fuzz.toml", Path(d) / "o"
        f.write_text("\n".join(lines) + "\n")
        args = ["run", str(f), "--out", str(o), "--duration", "0.1"]
        code, out, err = call(args + ([] if plots else ["--no-plots"]))
        assert "Traceback" not in out + err
        if code == 2:
            assert_named_error(err, f"error: {f}: field '")
            assert not o.exists()
            return
        s = json.loads((o / "summary.json").read_text())
        assert s["status"] in STATUSES and s["converged"] == (s["status"] == "converged")
        assert code == {"converged": 0, "not_converged": 0}.get(s["status"], 1), (code, s)
        wrote = [x for x in err.splitlines() if x.startswith("wrote ")]
        assert 1 <= len(wrote) <= 2  # the outputs, and flight.mcap with a report
        for line in wrote:
            for name in line.split("/")[-1].split(", "):
                assert (o / name).is_file(), (name, wrote)


arg_values = st.one_of(
    st.text(max_size=6),
    st.sampled_from(["abc", "1.5", "-5", "0", "nan", "inf", "1e308", "-1", "", "--"]),
)


@settings(FUZZ, max_examples=40 * SCALE)
@given(
    st.sampled_from(
        [
            ("run", "--duration"),
            ("run", "--seed"),
            ("run", "--controller"),
            ("check", "--samples"),
            ("campaign", "--runs"),
            ("bus", "--duration"),
            ("compare", "--controllers"),
        ]
    ),
    arg_values,
)
def test_a_bad_argument_is_one_line_naming_the_option_and_exit_2(command_option, value):
    command, option = command_option
    valid = {
        ("run", "--seed"): r"\d+",
        ("run", "--controller"): r"gmpc|geometric|pid",
        ("check", "--samples"): r"\d+",
        ("campaign", "--runs"): r"\d+",
        ("compare", "--controllers"): r"[a-z, ]+",
    }
    if re.fullmatch(valid.get((command, option), r"\d*\.?\d+(e-?\d+)?"), value.strip()):
        value = value + "x"  # keep it invalid: valid values would fly (slow, not a fuzz)
    with tempfile.TemporaryDirectory() as d:
        o = Path(d) / "o"
        extra = ["--out", str(o)] if command in ("run", "campaign", "compare") else []
        code, out, err = call([command, "paper-flight", f"{option}={value}", *extra])
        assert code == 2, (code, out, err)
        assert_named_error(err, "error: ")
        named = (option, option.strip("-"), "duration_s", "simulation.seed", "controller.kind")
        assert any(n in err for n in named), err
        assert not o.exists()
