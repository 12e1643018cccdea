"""What a campaign randomises, and how one run is rebuilt from (seed, index).

Distributions (``--vary FIELD=DISTRIBUTION``):
- ``uniform(a, b)``: uniform on [a, b] (a <= b);
- ``normal(mu, sigma)``: Gaussian (sigma >= 0);
- ``choice(x, y, ...)``: one of the values with equal probability (numbers, true/false
  or words);
- ``const(x)``: always x (e.g. to switch a default randomisation off).

FIELD is either one of the named campaign parameters of :data:`PARAMETERS` (they
overwrite its default distribution) or a scalar field of the scenario as a dotted path,
with ``[i]`` for list items: ``limits.speed_max_mps``, ``initial.velocity_mps[0]``,
``sub_uav[1].thrust_max_n``, ``controller.pid.position_kp_per_s2``.

The named parameters are grouped; ``--randomize`` picks the groups that get their
default distributions (``initial`` by default):
- initial: position offset from the target (north/east +-12 m, down +-3 m), yaw
  +-180 deg, tilt uniform in [0, limits.tilt_max_deg] about a horizontal axis of
  uniform azimuth (R = Rz(yaw) exp(tilt a^), a = (cos az, sin az, 0));
- target: position offset from the base target (+-5, +-5, +-2 m), yaw and tilt as above;
- mismatch: the controller side (outer controller, allocation, sub-UAV loops) is built
  from a copy of the scenario whose masses (MP and every sub-UAV) are scaled by
  ``mass_scale`` (0.8..1.2) and inertia tensors by ``inertia_scale`` (0.7..1.3); the
  plant's thrust is ``thrust_gain`` (0.9..1.1) x the command (``simulation.thrust_gain``);
  the controller is told the gain's upper bound as the actuators' declared tolerance
  (``controller.gmpc.thrust_gain_max``), never the sampled gain;
- disturbance: a steady body-horizontal wind force (0..3 N, uniform azimuth), random
  walks (force 0..0.5 N/sqrt(s), torque 0..0.05 N m/sqrt(s)) and gusts (0..0.2 /s,
  peaks 0..5 N and 0..0.3 N m).
Every run also gets its own ``simulation.seed`` (the disturbance's random stream).

Reproducibility: each field of run ``index`` is drawn from its own generator,
``default_rng(SeedSequence(seed, spawn_key=(index, crc32(field))))``, so a run depends
on (seed, index) and its own fields only (adding a ``--vary`` leaves the other draws of
every run unchanged), and any run can be rebuilt alone.
"""

from __future__ import annotations

import math
import re
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from iap.errors import CampaignError
from iap.scenario.loader import validate_scenario
from iap.scenario.schema import Scenario
from iap.so3 import attitude_error_angle_rad, matrix_from_rotvec

GROUPS = ("initial", "target", "mismatch", "disturbance")
DEFAULT_GROUPS = ("initial",)
_SEED_FIELD = "simulation.seed"


# ---- distributions ---------------------------------------------------------------------


@dataclass(frozen=True)
class Distribution:
    kind: str  # "uniform" | "normal" | "choice" | "const"
    args: tuple
    text: str  # as written, for campaign.json and messages

    @property
    def upper(self) -> float:
        """The largest value it gives (normal: mu + 3 sigma)."""
        if self.kind == "uniform":
            return float(self.args[1])
        if self.kind == "normal":
            return float(self.args[0] + 3.0 * self.args[1])
        return float(max(self.args))

    def sample(self, rng: np.random.Generator) -> Any:
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            return float(rng.normal(self.args[0], self.args[1]))
        if self.kind == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        return self.args[0]


_DIST_RE = re.compile(r"^\s*(uniform|normal|choice|const)\s*\((.*)\)\s*$", re.DOTALL)
_USAGE = "uniform(a,b), normal(mu,sigma), choice(x,y,...) or const(x)"


def _atom(text: str) -> float | bool | str:
    t = text.strip().strip("'\"")
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    try:
        x = float(t)
    except ValueError:
        return t
    return int(x) if re.fullmatch(r"[+-]?\d+", t) else x


def parse_distribution(field: str, text: str) -> Distribution:
    """Parse one distribution; a bad one raises CampaignError at ``vary.FIELD``."""
    where = f"vary.{field}"
    m = _DIST_RE.match(text)
    if not m:
        raise CampaignError(where, _USAGE, text)
    kind, body = m.group(1), m.group(2)
    items = [s for s in (p.strip() for p in body.split(",")) if s]
    if kind in ("uniform", "normal"):
        try:
            a, b = (float(x) for x in items)
        except ValueError:
            raise CampaignError(where, f"{kind}(number, number)", text) from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise CampaignError(where, f"{kind}() of finite numbers", text)
        if kind == "uniform" and a > b:
            raise CampaignError(where, "uniform(a, b) with a <= b", text)
        if kind == "normal" and b < 0:
            raise CampaignError(where, "normal(mu, sigma) with sigma >= 0", text)
        return Distribution(kind, (a, b), text.strip())
    values = tuple(_atom(x) for x in items)
    if kind == "const" and len(values) != 1:
        raise CampaignError(where, "const(one value)", text)
    if kind == "choice" and not values:
        raise CampaignError(where, "choice(at least one value)", text)
    return Distribution(kind, values, text.strip())


def parse_vary(specs: list[str]) -> dict[str, str]:
    """``["FIELD=DIST", ...]`` -> {FIELD: DIST text}, each distribution checked."""
    out: dict[str, str] = {}
    for spec in specs:
        field, sep, dist = spec.partition("=")
        field = field.strip()
        if not sep or not field:
            raise CampaignError("vary", f"FIELD=DISTRIBUTION with DISTRIBUTION {_USAGE}", spec)
        if field in out:
            raise CampaignError(f"vary.{field}", "each field at most once", spec)
        parse_distribution(field, dist)
        out[field] = dist.strip()
    return out


# ---- the named parameters --------------------------------------------------------------


@dataclass(frozen=True)
class Parameter:
    name: str
    group: str
    default: Callable[[Scenario], str]  # default distribution text, from the base scenario
    doc: str


def _u(a: float, b: float) -> Callable[[Scenario], str]:
    return lambda sc: f"uniform({a:g},{b:g})"


def _tilt(sc: Scenario) -> str:
    return f"uniform(0,{sc.limits.tilt_max_deg:g})"


PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in [
        Parameter("initial_offset_north_m", "initial", _u(-12, 12), "initial - target, north"),
        Parameter("initial_offset_east_m", "initial", _u(-12, 12), "initial - target, east"),
        Parameter("initial_offset_down_m", "initial", _u(-3, 3), "initial - target, down"),
        Parameter("initial_yaw_deg", "initial", _u(-180, 180), "initial yaw"),
        Parameter("initial_tilt_deg", "initial", _tilt, "initial tilt from level"),
        Parameter("initial_tilt_azimuth_deg", "initial", _u(-180, 180), "axis of the tilt"),
        Parameter("target_offset_north_m", "target", _u(-5, 5), "target shift, north"),
        Parameter("target_offset_east_m", "target", _u(-5, 5), "target shift, east"),
        Parameter("target_offset_down_m", "target", _u(-2, 2), "target shift, down"),
        Parameter("target_yaw_deg", "target", _u(-180, 180), "target yaw"),
        Parameter("target_tilt_deg", "target", _tilt, "target tilt from level"),
        Parameter("target_tilt_azimuth_deg", "target", _u(-180, 180), "axis of the tilt"),
        Parameter("mass_scale", "mismatch", _u(0.8, 1.2), "controller's masses / true"),
        Parameter("inertia_scale", "mismatch", _u(0.7, 1.3), "controller's inertias / true"),
        Parameter("thrust_gain", "mismatch", _u(0.9, 1.1), "thrust produced / commanded"),
        Parameter("wind_force_n", "disturbance", _u(0, 3), "steady body-horizontal force"),
        Parameter("wind_azimuth_deg", "disturbance", _u(-180, 180), "its direction in body"),
        Parameter("force_random_walk_n_per_sqrt_s", "disturbance", _u(0, 0.5), "force random walk"),
        Parameter(
            "torque_random_walk_nm_per_sqrt_s", "disturbance", _u(0, 0.05), "torque random walk"
        ),
        Parameter("gust_rate_per_s", "disturbance", _u(0, 0.2), "gust arrival rate"),
        Parameter("gust_force_peak_n", "disturbance", _u(0, 5), "gust force peak"),
        Parameter("gust_torque_peak_nm", "disturbance", _u(0, 0.3), "gust torque peak"),
    ]
}


def parse_groups(text: str) -> tuple[str, ...]:
    """``"initial,mismatch"`` -> groups; ``"none"`` or "" -> ()."""
    groups = tuple(g.strip() for g in text.split(",") if g.strip() and g.strip() != "none")
    bad = [g for g in groups if g not in GROUPS]
    if bad:
        raise CampaignError("randomize", f"comma-separated groups from {list(GROUPS)}", text)
    return groups


# ---- scenario paths --------------------------------------------------------------------

_PATH_PART = re.compile(r"^([A-Za-z_]\w*)((?:\[\d+\])*)$")


def _path_keys(path: str) -> list[str | int]:
    keys: list[str | int] = []
    for part in path.split("."):
        m = _PATH_PART.match(part)
        if not m:
            raise CampaignError(f"vary.{path}", "a dotted scenario path like a.b[0].c", path)
        keys.append(m.group(1))
        keys += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return keys


def _get(data: Any, keys: list[str | int], path: str) -> Any:
    node = data
    for k in keys:
        ok = (isinstance(k, str) and isinstance(node, dict) and k in node) or (
            isinstance(k, int) and isinstance(node, list | tuple) and k < len(node)
        )
        if not ok:
            raise CampaignError(
                f"vary.{path}",
                f"a named campaign parameter ({', '.join(PARAMETERS)}) or a scenario field",
                path,
            )
        node = node[k]
    return node


def _set(data: dict, keys: list[str | int], value: Any) -> None:
    node = data
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value


def _thaw(x: Any) -> Any:
    """model_dump output with tuples turned into lists, so items can be assigned."""
    if isinstance(x, dict):
        return {k: _thaw(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_thaw(v) for v in x]
    return x


def check_fields(base: Scenario, vary: dict[str, str]) -> None:
    """Every --vary field names a parameter or a scalar scenario field."""
    data = _thaw(base.model_dump())
    for field in vary:
        if field in PARAMETERS:
            continue
        value = _get(data, _path_keys(field), field)
        if isinstance(value, dict | list):
            raise CampaignError(
                f"vary.{field}", "a scalar field (a number, a word or true/false)", field
            )


# ---- building one run ------------------------------------------------------------------


def field_rng(seed: int, index: int, field: str) -> np.random.Generator:
    """The generator of one field of one run (see the module docstring)."""
    ss = np.random.SeedSequence(seed, spawn_key=(index, zlib.crc32(field.encode())))
    return np.random.default_rng(ss)


def run_seed(seed: int, index: int) -> int:
    """simulation.seed of run ``index``: 31 bits from its own stream."""
    return int(field_rng(seed, index, _SEED_FIELD).integers(2**31 - 1))


_ATTITUDE_KEYS = ("yaw_deg", "tilt_deg", "tilt_azimuth_deg")  # _rotvec's order


def _rotvec(yaw_deg: float, tilt_deg: float, azimuth_deg: float) -> tuple[float, float, float]:
    """Rotation vector of R = Rz(yaw) exp(tilt (cos az, sin az, 0)^), world from body."""
    from scipy.spatial.transform import Rotation

    az = math.radians(azimuth_deg)
    tilt = Rotation.from_rotvec(math.radians(tilt_deg) * np.array([math.cos(az), math.sin(az), 0]))
    yaw = Rotation.from_euler("z", yaw_deg, degrees=True)
    return tuple(float(x) for x in (yaw * tilt).as_rotvec())


@dataclass(frozen=True)
class CampaignSpec:
    """Everything a campaign's runs depend on (stored as campaign.json)."""

    base: dict  # the base scenario, model_dump(mode="json")
    seed: int
    groups: tuple[str, ...]
    vary: dict[str, str]  # FIELD -> distribution text (--vary)

    def distributions(self) -> dict[str, Distribution]:
        """Field -> distribution: the chosen groups' defaults, then --vary on top."""
        base = validate_scenario(self.base, "campaign base scenario")
        texts = {p.name: p.default(base) for p in PARAMETERS.values() if p.group in self.groups}
        texts |= self.vary
        return {f: parse_distribution(f, t) for f, t in texts.items()}

    def to_json(self) -> dict:
        return {
            "base": self.base,
            "seed": self.seed,
            "groups": list(self.groups),
            "vary": self.vary,
        }

    @classmethod
    def from_json(cls, d: dict) -> CampaignSpec:
        return cls(d["base"], int(d["seed"]), tuple(d["groups"]), dict(d["vary"]))


@dataclass(frozen=True)
class RunSetup:
    index: int
    params: dict[str, Any]  # field -> sampled value (plus "simulation.seed")
    scenario: Scenario  # the plant's (true) scenario
    controller_scenario: Scenario | None  # what the controller side believes (mismatch)


def sample_params(
    spec: CampaignSpec, index: int, dists: dict[str, Distribution] | None = None
) -> dict[str, Any]:
    """Run ``index``'s draws; ``dists``: spec.distributions(), if already at hand."""
    dists = spec.distributions() if dists is None else dists
    params = {f: d.sample(field_rng(spec.seed, index, f)) for f, d in dists.items()}
    params[_SEED_FIELD] = run_seed(spec.seed, index)
    return params


def build_run(spec: CampaignSpec, index: int, params: dict | None = None) -> RunSetup:
    """Run ``index`` of the campaign: its sampled parameters and its scenarios."""
    dists = spec.distributions()  # validates the base scenario: once per run
    params = sample_params(spec, index, dists) if params is None else params
    data = _thaw(spec.base)
    named = {k: v for k, v in params.items() if k in PARAMETERS}
    if "thrust_gain" in dists:  # the actuators' declared tolerance, known to the controller
        data.setdefault("controller", {}).setdefault("gmpc", {})
        data["controller"]["gmpc"]["thrust_gain_max"] = max(1.0, dists["thrust_gain"].upper)
    for field, value in params.items():
        if field not in PARAMETERS:
            _set(data, _path_keys(field), value)
    _apply_named(data, named)
    source = f"campaign run {index}"
    scenario = validate_scenario(data, source)
    controller = None
    if "mass_scale" in named or "inertia_scale" in named:
        controller = validate_scenario(_mismatched(data, named), f"{source} (controller model)")
    return RunSetup(index, params, scenario, controller)


def _apply_named(data: dict, p: dict[str, Any]) -> None:
    """Write the named parameters into the (plant's) scenario dict."""
    tgt, ini = data["target"], data["initial"]
    base_off = [x - t for x, t in zip(ini["position_m"], tgt["position_m"], strict=True)]
    off = [p.get(f"target_offset_{a}_m", 0.0) for a in ("north", "east", "down")]
    tgt["position_m"] = [float(x + d) for x, d in zip(tgt["position_m"], off, strict=True)]
    if any(f"target_{k}" in p for k in _ATTITUDE_KEYS):
        tgt["attitude_rotvec_rad"] = list(
            _rotvec(*(p.get(f"target_{k}", 0.0) for k in _ATTITUDE_KEYS))
        )
    keys = [f"initial_offset_{a}_m" for a in ("north", "east", "down")]
    if any(k in p for k in keys):  # the start moves with the target; unset axes keep theirs
        off = [p.get(k, b) for k, b in zip(keys, base_off, strict=True)]
        ini["position_m"] = [float(t + d) for t, d in zip(tgt["position_m"], off, strict=True)]
    if any(f"initial_{k}" in p for k in _ATTITUDE_KEYS):
        ini["attitude_rotvec_rad"] = list(
            _rotvec(*(p.get(f"initial_{k}", 0.0) for k in _ATTITUDE_KEYS))
        )
    if "thrust_gain" in p:
        data["simulation"]["thrust_gain"] = float(p["thrust_gain"])
    dist = data["disturbance"]
    if "wind_force_n" in p or "wind_azimuth_deg" in p:
        az = math.radians(p.get("wind_azimuth_deg", 0.0))
        f = p.get("wind_force_n", 0.0)
        dist["force_constant_n"] = [f * math.cos(az), f * math.sin(az), 0.0]
    for k in (
        "force_random_walk_n_per_sqrt_s",
        "torque_random_walk_nm_per_sqrt_s",
        "gust_rate_per_s",
        "gust_force_peak_n",
        "gust_torque_peak_nm",
    ):
        if k in p:
            dist[k] = float(p[k])


def _mismatched(data: dict, p: dict[str, Any]) -> dict:
    """The controller's copy: masses x mass_scale, inertia tensors x inertia_scale."""
    c = _thaw(data)
    m, j = float(p.get("mass_scale", 1.0)), float(p.get("inertia_scale", 1.0))
    for body in [c["platform"], *c["sub_uav"]]:
        body["mass_kg"] *= m
        body["inertia_kgm2"] = [[j * x for x in row] for row in body["inertia_kgm2"]]
    return c


def initial_errors(setup: RunSetup) -> tuple[float, float]:
    """(position error m, attitude error deg) of the run's start against its target."""
    sc = setup.scenario
    dp = np.subtract(sc.initial.position_m, sc.target.position_m)
    R0 = matrix_from_rotvec(sc.initial.attitude_rotvec_rad)
    Rd = matrix_from_rotvec(sc.target.attitude_rotvec_rad)
    return float(np.linalg.norm(dp)), math.degrees(attitude_error_angle_rad(R0, Rd))


__all__ = [
    "CampaignSpec",
    "DEFAULT_GROUPS",
    "Distribution",
    "GROUPS",
    "PARAMETERS",
    "RunSetup",
    "build_run",
    "check_fields",
    "initial_errors",
    "parse_distribution",
    "parse_groups",
    "parse_vary",
]
