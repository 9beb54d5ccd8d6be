"""What a campaign runs: the parameters a run may vary, and their expansion into runs.

A campaign is one scenario plus

- ``fixed`` settings (``--set KEY=VALUE``), the same for every run;
- a ``grid`` (``--grid KEY=V1,V2,...``): the cartesian product of its value lists;
- an optional random ``sample`` of ``points`` parameter points, each drawing every
  ``uniform`` key uniformly in [lo, hi] and every ``choice`` key from its list (generator seeded
  by ``sample_seed``, so the sample is the same every time);
- ``seeds`` (``--vary seed --runs N``): every point is run with N consecutive seeds, from the
  fixed ``seed`` (default 0) on.

The runs are grid × sample points × seeds. A run is identified by its scenario and parameter
values alone (:attr:`RunSpec.run_id`), never by its position in the list, so a re-run of the
same (or an extended) campaign recognises the runs it already has.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpc_track.models.errors import MpcTrackError


class CampaignError(MpcTrackError, ValueError):
    """A campaign specification that cannot be run: an unknown parameter, a bad value, a
    malformed TOML file. The message names the key and what is allowed."""


TARGETS = ("scenario", "stationary", "fish")  # the scenario's own target, a fixed tag, a swimming fish
MAX_BOATS = 12
_ALPHA_OF_BOAT = re.compile(r"alpha_(\d+)")


def _solvers() -> tuple[str, ...]:
    from mpc_track.planner import SOLVERS  # casadi: imported only when a spec is checked

    return tuple(SOLVERS)


def _estimators() -> tuple[str, ...]:
    from mpc_track.services.sim.simulation import ESTIMATORS

    return tuple(ESTIMATORS)


@dataclass(frozen=True)
class Parameter:
    """One thing a run may vary: its type, the check of a value and, in words, what is allowed."""

    kind: type
    allowed: str
    check: Callable[[Any], bool] = lambda value: True
    choices: Callable[[], tuple[str, ...]] | None = None

    def coerce(self, key: str, value):
        """``value`` (a TOML value, or command-line text) as this parameter's type, checked."""
        if isinstance(value, str) and self.kind is not str:
            try:
                value = self.kind(value) if self.kind is float else int(value, 10)
            except ValueError:
                raise CampaignError(f"{key}: {value!r} is not a {self.kind.__name__}; "
                                    f"allowed: {self.allowed}") from None
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise CampaignError(f"{key}: {value!r} is not a {self.kind.__name__}; allowed: {self.allowed}")
        if self.kind is int and not float(value).is_integer():
            raise CampaignError(f"{key}: {value!r} is not an integer; allowed: {self.allowed}")
        value = self.kind(value)
        choices = self.choices() if self.choices else None
        if (choices is not None and value not in choices) or not self.check(value):
            raise CampaignError(f"{key}: {value!r} is not allowed; allowed: {self.allowed}")
        return value


def _positive(v) -> bool:
    return math.isfinite(v) and v > 0


def _nonnegative(v) -> bool:
    return math.isfinite(v) and v >= 0


PARAMETERS: dict[str, Parameter] = {
    "seed": Parameter(int, "an integer >= 0", lambda v: v >= 0),
    "duration_s": Parameter(float, "simulated seconds > 0", _positive),
    "radius_m": Parameter(float, "formation radius in metres > 0", _positive),
    "alpha": Parameter(float, "movement weight >= 0 (1/s), the same for every boat", _nonnegative),
    "n": Parameter(int, f"fleet size, an integer 3..{MAX_BOATS}", lambda v: 3 <= v <= MAX_BOATS),
    "solver": Parameter(str, "one of the planner backends (ipopt, sqp, lm, newton)", choices=_solvers),
    "estimator": Parameter(str, "cascade (TDOA on the pings) or truth (true target + noise)", choices=_estimators),
    "estimator_sigma_m": Parameter(float, "noise of the truth estimator per axis, metres >= 0", _nonnegative),
    "gps_sigma_m": Parameter(float, "GPS noise of the boats' reports per axis, metres >= 0", _nonnegative),
    "toa_sigma_s": Parameter(float, "time-of-arrival noise, seconds >= 0", _nonnegative),
    "multipath_probability": Parameter(float, "probability of a multipath arrival, 0..1",
                                       lambda v: 0 <= v <= 1),
    "target": Parameter(str, "scenario (its own path), stationary (a fixed tag) or fish (a random walk)",
                        choices=lambda: TARGETS),
}
_ALPHA_OF_BOAT_PARAMETER = Parameter(float, "movement weight of boat K (0-based) >= 0 (1/s)", _nonnegative)
NUMERIC = {key for key, p in PARAMETERS.items() if p.kind is not str} | {"alpha_K"}


def parameter(key: str) -> Parameter:
    """The :class:`Parameter` called ``key``; ``alpha_K`` is boat K's α (0-based)."""
    if key in PARAMETERS:
        return PARAMETERS[key]
    match = _ALPHA_OF_BOAT.fullmatch(key)
    if match and int(match.group(1)) < MAX_BOATS:
        return _ALPHA_OF_BOAT_PARAMETER
    raise CampaignError(f"unknown campaign parameter {key!r}; known: {', '.join(PARAMETERS)}, "
                        f"alpha_K (boat K's alpha, K = 0..{MAX_BOATS - 1})")


def describe_parameters() -> str:
    """One line per parameter: its name and what it allows (for ``--list-parameters``)."""
    rows = [(key, p.allowed) for key, p in PARAMETERS.items()] + [("alpha_K", _ALPHA_OF_BOAT_PARAMETER.allowed)]
    return "\n".join(f"{key:22s} {allowed}" for key, allowed in rows)


def _value_list(where: str, key: str, values) -> tuple:
    """A grid's or a choice's values for ``key``: at least one, each checked, none repeated."""
    values = tuple(values) if isinstance(values, (list, tuple)) else (values,)
    if not values:
        raise CampaignError(f"{where} {key}: give at least one value")
    out = tuple(parameter(key).coerce(key, v) for v in values)
    if len(set(out)) != len(out):
        raise CampaignError(f"{where} {key}: a value is repeated in {list(out)}")
    return out


@dataclass(frozen=True)
class RunSpec:
    """One run: a scenario name and the parameter values that differ from its defaults."""

    scenario: str
    params: tuple[tuple[str, Any], ...]  # sorted (key, value) pairs

    @property
    def values(self) -> dict[str, Any]:
        return dict(self.params)

    @property
    def run_id(self) -> str:
        """A name for the run derived from its content alone (stable across campaigns)."""
        text = json.dumps([self.scenario, self.params], sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class CampaignSpec:
    """A whole campaign (see the module docstring); validated on construction."""

    scenario: str
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, tuple] = field(default_factory=dict)
    seeds: int | None = None
    points: int = 0
    uniform: dict[str, tuple[float, float]] = field(default_factory=dict)
    choice: dict[str, tuple] = field(default_factory=dict)
    sample_seed: int = 0

    def __post_init__(self):
        if not isinstance(self.scenario, str) or not self.scenario:
            raise CampaignError("scenario: give a scenario name (mpc-track simulate --list names them)")
        object.__setattr__(self, "fixed", {k: parameter(k).coerce(k, v) for k, v in self.fixed.items()})
        grid = {key: _value_list("grid", key, values) for key, values in self.grid.items()}
        object.__setattr__(self, "grid", grid)
        uniform = {}
        for key, bounds in self.uniform.items():
            p = parameter(key)
            if p.kind is str:
                raise CampaignError(f"uniform {key}: a text parameter cannot be drawn from a range; use choice")
            if not (isinstance(bounds, (list, tuple)) and len(bounds) == 2):
                raise CampaignError(f"uniform {key}: give [lo, hi], got {bounds!r}")
            lo, hi = (p.coerce(key, b) for b in bounds)
            if not lo <= hi:
                raise CampaignError(f"uniform {key}: lo must be <= hi, got {lo} > {hi}")
            uniform[key] = (lo, hi)
        object.__setattr__(self, "uniform", uniform)
        choice = {key: _value_list("choice", key, values) for key, values in self.choice.items()}
        object.__setattr__(self, "choice", choice)
        # with vary seed, a fixed seed is the first of the N seeds, so it may be given in both
        sources = [("grid", grid), ("uniform", uniform), ("choice", choice), ("set", self.fixed)]
        if self.seeds is not None:
            sources.insert(0, ("vary", {"seed": None}))
        seen: dict[str, str] = {}
        for where, keys in sources:
            for key in keys:
                if key in seen and not (key == "seed" and {seen[key], where} == {"vary", "set"}):
                    raise CampaignError(f"{key} is given twice (in {seen[key]} and in {where}); give it once")
                seen[key] = where
        if self.seeds is not None and (isinstance(self.seeds, bool) or not isinstance(self.seeds, int)
                                       or self.seeds < 1):
            raise CampaignError(f"runs: the number of seeds must be an integer >= 1, got {self.seeds!r}")
        if isinstance(self.points, bool) or not isinstance(self.points, int) or self.points < 0:
            raise CampaignError(f"sample points must be an integer >= 0, got {self.points!r}")
        if self.points and not (uniform or choice):
            raise CampaignError("sample points given but nothing to draw: add --uniform KEY=LO:HI or --choice KEY=A,B")
        if (uniform or choice) and not self.points:
            raise CampaignError("uniform/choice ranges given but no sample points: add --sample K")
        if isinstance(self.sample_seed, bool) or not isinstance(self.sample_seed, int):
            raise CampaignError(f"sample seed must be an integer, got {self.sample_seed!r}")

    def _sample(self) -> list[dict[str, Any]]:
        if not self.points:
            return [{}]
        import numpy as np

        rng = np.random.default_rng(self.sample_seed)
        out = []
        for _ in range(self.points):
            point: dict[str, Any] = {}
            for key, (lo, hi) in self.uniform.items():  # dict order: the draw order is stable
                if parameter(key).kind is int:  # its bounds were coerced to ints
                    point[key] = int(rng.integers(int(lo), int(hi), endpoint=True))
                else:
                    point[key] = float(rng.uniform(lo, hi))
            for key, values in self.choice.items():
                point[key] = values[int(rng.integers(len(values)))]
            out.append(point)
        return out

    def runs(self) -> list[RunSpec]:
        """Every run of the campaign, grid × sample points × seeds, each once."""
        base_seed = self.fixed.get("seed", 0)
        seeds = [{}] if self.seeds is None else [{"seed": base_seed + k} for k in range(self.seeds)]
        keys = list(self.grid)
        grid = [dict(zip(keys, combo)) for combo in itertools.product(*self.grid.values())]
        runs, seen = [], set()
        for g, point, s in itertools.product(grid, self._sample(), seeds):
            run = RunSpec(self.scenario, tuple(sorted({**self.fixed, **g, **point, **s}.items())))
            if run.run_id not in seen:  # two random points may coincide (e.g. integer draws)
                seen.add(run.run_id)
                runs.append(run)
        return runs

    def to_dict(self) -> dict:
        """A TOML-shaped, JSON-serialisable description (written beside the results)."""
        return {
            "scenario": self.scenario, "set": self.fixed, "grid": {k: list(v) for k, v in self.grid.items()},
            "vary": ["seed"] if self.seeds is not None else [], "runs": self.seeds,
            "sample": {"points": self.points, "seed": self.sample_seed,
                       "uniform": {k: list(v) for k, v in self.uniform.items()},
                       "choice": {k: list(v) for k, v in self.choice.items()}},
        }


_TOP_KEYS = {"scenario", "set", "grid", "vary", "runs", "sample"}
_SAMPLE_KEYS = {"points", "seed", "uniform", "choice"}


def _vary_seeds(vary, runs) -> int | None:
    vary = [vary] if isinstance(vary, str) else list(vary or [])
    if any(v != "seed" for v in vary):
        raise CampaignError(f"vary: only 'seed' can be varied by count (got {vary}); vary anything else "
                            "with a grid (--grid KEY=V1,V2) or a sample (--uniform KEY=LO:HI)")
    if vary and runs is None:
        raise CampaignError("vary seed needs a number of runs (--runs N): N seeds per parameter point")
    if runs is not None and not vary:
        raise CampaignError("runs N counts seeds: give vary seed (--vary seed) with it")
    return runs if vary else None


def spec_from_dict(data: dict) -> CampaignSpec:
    """A :class:`CampaignSpec` from the TOML file's tables (see ``mpc-track campaign --help``)."""
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise CampaignError(f"unknown campaign key(s) {sorted(unknown)}; allowed: {sorted(_TOP_KEYS)}")
    sample = data.get("sample", {})
    if set(sample) - _SAMPLE_KEYS:
        raise CampaignError(f"unknown key(s) {sorted(set(sample) - _SAMPLE_KEYS)} in [sample]; "
                            f"allowed: {sorted(_SAMPLE_KEYS)}")
    for table in ("set", "grid"):
        if not isinstance(data.get(table, {}), dict):
            raise CampaignError(f"{table} must be a table of KEY = value")
    return CampaignSpec(
        scenario=data.get("scenario", ""), fixed=dict(data.get("set", {})), grid=dict(data.get("grid", {})),
        seeds=_vary_seeds(data.get("vary"), data.get("runs")), points=sample.get("points", 0),
        uniform=dict(sample.get("uniform", {})), choice=dict(sample.get("choice", {})),
        sample_seed=sample.get("seed", 0),
    )


def load_toml(path) -> dict:
    """The tables of a campaign TOML file (unchecked; :func:`spec_from_dict` checks them)."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not valid TOML: {exc}") from None
    except FileNotFoundError:
        raise CampaignError(f"{path}: no such campaign file") from None


def split_assignment(text: str, option: str) -> tuple[str, str]:
    """``"KEY=VALUE"`` → (KEY, VALUE), or :class:`CampaignError` naming ``option``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise CampaignError(f"{option} takes KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()


def merge_command_line(data: dict, *, scenario=None, sets=(), grids=(), vary=None, runs=None, points=None,
                       uniforms=(), choices=(), sample_seed=None) -> dict:
    """The TOML tables ``data`` with the command line's options laid over them (the command
    line wins key by key); values stay text, :class:`CampaignSpec` types them."""
    out = {**data, "set": dict(data.get("set", {})), "grid": dict(data.get("grid", {}))}
    sample = dict(out.get("sample", {}))
    sample["uniform"], sample["choice"] = dict(sample.get("uniform", {})), dict(sample.get("choice", {}))
    if scenario is not None:
        out["scenario"] = scenario
    for text in sets:
        key, value = split_assignment(text, "--set")
        out["set"][key] = value
    for text in grids:
        key, value = split_assignment(text, "--grid")
        out["grid"][key] = [v.strip() for v in value.split(",")]
    for text in uniforms:
        key, value = split_assignment(text, "--uniform")
        lo, sep, hi = value.partition(":")
        if not sep:
            raise CampaignError(f"--uniform takes KEY=LO:HI, got {text!r}")
        sample["uniform"][key] = [lo.strip(), hi.strip()]
    for text in choices:
        key, value = split_assignment(text, "--choice")
        sample["choice"][key] = [v.strip() for v in value.split(",")]
    if vary is not None:
        out["vary"] = [vary]
    if runs is not None:
        out["runs"] = runs
    if points is not None:
        sample["points"] = points
    if sample_seed is not None:
        sample["seed"] = sample_seed
    if any(sample.values()):
        out["sample"] = sample
    return out
