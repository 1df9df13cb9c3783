"""Campaign specifications: a TOML file -> a deterministic list of runs.

A campaign is ``draws x grid cells`` flights.  Each *draw* ``d = 0..N-1`` takes
its random values from its own generator ``default_rng(SeedSequence([seed, d]))``
(so draw 7 is the same whatever N, and ``--runs`` can grow a finished
campaign), and every draw is flown once in every *grid cell* (the Cartesian
product of the ``[grid]`` lists): the cells see the same flights (common random
numbers), e.g. the NIS and the paper detector side by side on the same noise,
helix and fault time.  ::

    [campaign]
    name = "smoke"
    description = "..."
    runs = 4                 # draws N (default for --runs)
    seed = 1                 # seed of the draws

    [fixed]                  # one value for every run
    duration_s = 40.0

    [grid]                   # lists; every combination is flown by every draw
    fault_mode = ["none", "zero"]

    [random]                 # per draw; see DISTRIBUTIONS
    fault_time_s = {uniform = [10.0, 30.0]}
    mass_factor = {uniform = [0.9, 1.1]}
    noise = {choice = ["paper", "mems"]}

    [[case]]                 # optional named variants (several keys together);
    label = "nis default"    # cells = cases x grid combinations
    [[case]]
    label = "paper"
    detector_mode = "paper"

A key may appear in one section only (the same key may be set by several cases).  Keys not given take the defaults of
:class:`RunParams` (the paper's Scenario 2: helix of Table 3, Table 5 filter,
default NIS detector, gyro total failure at 30 s, 200 s); ``seed`` (sensor
noise and gusts) is drawn per draw unless given.  Random draws are made in the
order the keys are listed in ``[random]``.

Distributions: ``{uniform = [lo, hi]}``, ``{loguniform = [lo, hi]}`` (lo > 0),
``{normal = [mean, std]}``, ``{integers = [lo, hi]}`` (both included),
``{choice = [v1, v2, ...]}``.

Every error is a :class:`SpecError` (a ``ValueError``) naming the section and key.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from cosim.studies.campaign.presets import (DEFAULT_PRESET, PRESET_KEY, canonical_key, check_preset,
                                           check_schema_option, preset_fill, resolve_campaign_preset, schema_only,
                                           split_options)
from cosim.studies.campaign.params import (PARAM_FIELDS, RunParams, SpecError, check_value, make_params,
                                           param_kind, params_hash)

DISTRIBUTIONS = ("uniform", "loguniform", "normal", "integers", "choice")


# ---------------------------------------------------------------- distributions
@dataclass(frozen=True)
class Distribution:
    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator):
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        if self.kind == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.kind == "integers":
            return int(rng.integers(a[0], a[1], endpoint=True))
        return a[int(rng.integers(0, len(a)))]


def _parse_distribution(name: str, raw: Any, where: str) -> Distribution:
    w = f"{where}.{name}"
    if not isinstance(raw, dict) or len(raw) != 1:
        raise SpecError(f"{w}: expected one distribution table, e.g. {{uniform = [lo, hi]}}; "
                        f"kinds: {', '.join(DISTRIBUTIONS)}")
    (kind, args), = raw.items()
    if kind not in DISTRIBUTIONS:
        raise SpecError(f"{w}: unknown distribution {kind!r}; allowed: {', '.join(DISTRIBUTIONS)}")
    if not isinstance(args, list) or not args:
        raise SpecError(f"{w}: {kind} needs a non-empty list")
    if kind == "choice":
        vals = tuple(check_value(name, v, w) for v in args)
        return Distribution(kind, vals)
    if len(args) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                             for v in args):
        raise SpecError(f"{w}: {kind} needs [a, b], two finite numbers; got {args!r}")
    a, b = args
    if kind in ("uniform", "loguniform", "integers") and a > b:
        raise SpecError(f"{w}: {kind} [{a}, {b}]: low > high")
    if kind == "loguniform" and a <= 0:
        raise SpecError(f"{w}: loguniform needs low > 0, got {a}")
    if kind == "normal" and b < 0:
        raise SpecError(f"{w}: normal std must be >= 0, got {b}")
    if kind == "integers":
        if param_kind(name) is not int or not all(isinstance(v, int) for v in args):
            raise SpecError(f"{w}: integers needs an integer key and integer bounds")
    elif param_kind(name) is not float:
        raise SpecError(f"{w}: {kind} draws numbers, but {name} is a {param_kind(name).__name__}; use choice")
    # bounds must be valid values themselves (normal: the mean)
    check_value(name, a if kind != "normal" else a, w)
    if kind != "normal":
        check_value(name, b, w)
    return Distribution(kind, (a, b))


# ---------------------------------------------------------------- spec
@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: id, draw index, grid cell and parameters."""

    run_id: str
    draw: int
    cell: int
    cell_label: str
    params: RunParams
    case_label: str = ""
    #: the estimator preset the spec named for this run (its entries are in ``params``)
    estimator_preset: str = "paper"

    def params_hash(self) -> str:
        return params_hash(self.params)


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    description: str
    runs: int
    seed: int
    fixed: dict
    grid: dict           # name -> tuple of values (declaration order kept)
    cases: tuple         # ((label, {name: value}), ...); empty: one unnamed case
    random: dict         # name -> Distribution (declaration order kept)
    source: dict         # the raw TOML content (for the manifest)

    @property
    def cells(self) -> list[dict]:
        """Grid cells in order: list of {key: value}; one empty cell without a grid."""
        keys = list(self.grid)
        combos = [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k] for k in keys))]
        cases = self.cases or (("", {}),)
        return [{**vals, **g} for _, vals in cases for g in combos]

    @property
    def cell_labels(self) -> list[str]:
        keys = list(self.grid)
        combos = list(itertools.product(*(self.grid[k] for k in keys)))
        cases = self.cases or (("", {}),)
        out = []
        for lab, _ in cases:
            for combo in combos:
                parts = ([lab] if lab else []) + [f"{k}={_fmt(v)}" for k, v in zip(keys, combo)]
                out.append(", ".join(parts) or "all")
        return out

    def n_runs(self, draws: Optional[int] = None) -> int:
        return (self.runs if draws is None else draws) * len(self.cells)

    def expand(self, draws: Optional[int] = None) -> list[RunSpec]:
        """All runs, draw-major: deterministic for the spec's seed, draw d independent of N."""
        n = self.runs if draws is None else draws
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise SpecError(f"runs = {n!r}: must be an integer >= 1")
        cells = self.cells
        labels = self.cell_labels
        n_combo = len(cells) // max(1, len(self.cases) or 1)
        case_labels = [lab for lab, _ in (self.cases or (("", {}),)) for _ in range(n_combo)]
        out = []
        for d in range(n):
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, d]))
            # the default noise seed first, so adding a [random] key does not change it
            drawn = {"seed": int(rng.integers(0, 2**31 - 1))}
            for k, dist in self.random.items():
                drawn[k] = check_value(k, dist.draw(rng), f"campaign {self.name!r} draw {d}: random.{k}")
            for c, cell in enumerate(cells):
                values = {**drawn, **self.fixed, **cell}
                where = f"campaign {self.name!r} draw {d} cell {c}"
                preset = values.pop(PRESET_KEY, DEFAULT_PRESET)
                try:
                    values.update(preset_fill(preset, values))
                except ValueError as exc:
                    raise SpecError(f"{where}: {exc}") from None
                p = make_params(split_options(values), where)
                out.append(RunSpec(f"d{d:05d}-c{c:03d}", d, c, labels[c], p, case_labels[c],
                                   resolve_campaign_preset(preset, values)))
        return out


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


_SECTIONS = ("campaign", "fixed", "grid", "random", "case")
_CAMPAIGN_KEYS = ("name", "description", "runs", "seed")


def parse_spec(raw: dict, where: str = "campaign spec") -> CampaignSpec:
    """Validate a parsed TOML document (see the module docstring)."""
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a TOML table")
    for k in raw:
        if k not in _SECTIONS:
            raise SpecError(f"{where}: unknown section [{k}]; allowed: {', '.join(_SECTIONS)}")
        if k == "case":
            if not isinstance(raw[k], list) or not all(isinstance(c, dict) for c in raw[k]):
                raise SpecError(f"{where}: case must be an array of tables ([[case]])")
        elif not isinstance(raw[k], dict):
            raise SpecError(f"{where}: [{k}] must be a table")
    camp = raw.get("campaign", {})
    for k in camp:
        if k not in _CAMPAIGN_KEYS:
            raise SpecError(f"{where}: unknown key campaign.{k}; allowed: {', '.join(_CAMPAIGN_KEYS)}")
    name = camp.get("name", "campaign")
    desc = camp.get("description", "")
    runs = camp.get("runs", 10)
    seed = camp.get("seed", 1)
    if not isinstance(name, str) or not isinstance(desc, str):
        raise SpecError(f"{where}: campaign.name and campaign.description must be strings")
    if not isinstance(runs, int) or isinstance(runs, bool) or runs < 1:
        raise SpecError(f"{where}: campaign.runs = {runs!r}, must be an integer >= 1")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SpecError(f"{where}: campaign.seed = {seed!r}, must be an integer >= 0")
    seen: dict[str, str] = {}

    def claim(key, section):
        if key in seen:
            raise SpecError(f"{where}: key {key!r} is in both [{seen[key]}] and [{section}]")
        seen[key] = section

    def check(k, v, w):
        if k == PRESET_KEY:
            return check_preset(v, w)
        return check_schema_option(k, v, w) if schema_only(k) else check_value(k, v, w)

    fixed = {}
    for k, v in raw.get("fixed", {}).items():
        k = canonical_key(k, f"{where}: fixed")
        claim(k, "fixed")
        fixed[k] = check(k, v, f"{where}: fixed")
    grid = {}
    for k, v in raw.get("grid", {}).items():
        k = canonical_key(k, f"{where}: grid")
        claim(k, "grid")
        if not isinstance(v, list) or not v:
            raise SpecError(f"{where}: grid.{k} must be a non-empty list of values")
        vals = tuple(check(k, x, f"{where}: grid.{k}") for x in v)
        if len(set(vals)) != len(vals):
            raise SpecError(f"{where}: grid.{k} has repeated values")
        grid[k] = vals
    cases = []
    case_keys: set = set()
    for j, c in enumerate(raw.get("case", [])):
        c = dict(c)
        label = c.pop("label", f"case {j}")
        if not isinstance(label, str) or not label:
            raise SpecError(f"{where}: case[{j}].label must be a non-empty string")
        if label in [lab for lab, _ in cases]:
            raise SpecError(f"{where}: case[{j}].label {label!r} is used twice")
        vals = {}
        for k, v in c.items():
            k = canonical_key(k, f"{where}: case[{j}]")
            if k in seen and seen[k] != "case":
                raise SpecError(f"{where}: key {k!r} is in both [{seen[k]}] and case[{j}]")
            vals[k] = check(k, v, f"{where}: case[{j}] ({label})")
            case_keys.add(k)
        cases.append((label, vals))
    for k in case_keys:
        seen[k] = "case"
    rnd = {}
    for k, v in raw.get("random", {}).items():
        k = canonical_key(k, f"{where}: random")
        claim(k, "random")
        if k not in PARAM_FIELDS:
            raise SpecError(f"{where}: random: unknown key {k!r}; allowed: {', '.join(PARAM_FIELDS)}")
        rnd[k] = _parse_distribution(k, v, f"{where}: random")
    spec = CampaignSpec(name, desc, runs, seed, fixed, grid, tuple(cases), rnd, raw)
    spec.expand(1)            # every cell of the first draw must be a valid run
    return spec


def load_spec(path) -> CampaignSpec:
    """Read and validate a campaign TOML file."""
    from cosim.flight.scenarios import read_toml
    p = Path(path)
    return parse_spec(read_toml(p, "campaign spec", SpecError), f"campaign spec {p.name}")


def spec_from_source(raw: dict) -> CampaignSpec:
    return parse_spec(raw, "campaign manifest")
