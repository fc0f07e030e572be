"""A sweep's definition: the scenario, its ``--set`` overrides, the grid and the seeds; and
its expansion into runs, each validated before any starts.

``--grid KEY=VALUES``: ``KEY`` is any ``--set`` key; ``VALUES`` is a list (``0,2.5,5``,
``eq6,stamped``: each item a TOML value or a bare word, as ``--set`` reads it) or a range
``START:STOP:COUNT`` (``0:10:11``: 11 evenly spaced numbers, both ends included).

A spec file (``shoal sweep --spec FILE``) holds the same in TOML::

    scenario = "../paper.toml"          # relative to the spec file
    set = ['coordination.law="eq6"']    # --set overrides, applied before the grid
    seeds = 1
    out = "runs/sweeps/eq6"             # the default --out
    [grid]
    "channel.latency_s" = "0:10:11"     # a range or list as on the command line, or a TOML list
    [reference]
    fleet_speed = "eq6"                 # a formula of fleet.sweep.reference, drawn and tabled beside
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shoal import scenario as sc

MAX_POINTS = 1_000_000
RANGE_RE = re.compile(r"^[^,]*:[^,]*(:[^,]*)?$")


class GridError(ValueError):
    """Bad grid or spec input: one line naming the key and what to do."""


Value = bool | int | float | str


def canonical(v: Value) -> str:
    """A grid value's text: the CSV cell, the resume key, and the ``--set`` value."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def override_text(v: Value) -> str:
    """The TOML form of a value for ``--set`` (strings quoted: ``"eq6"``)."""
    return json.dumps(v) if isinstance(v, str) else canonical(v)


def _number(text: str, what: str, key: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise GridError(f"--grid {key}: range {what} {text.strip()!r} is not a number "
                        "(a range is START:STOP:COUNT, e.g. 0:10:11)") from None
    if not math.isfinite(x):
        raise GridError(f"--grid {key}: range {what} {text.strip()!r} must be finite")
    return x


def parse_values(key: str, text: str) -> list[Value]:
    """``VALUES`` of one ``--grid`` key: a list ``a,b,c`` or a range ``START:STOP:COUNT``."""
    text = text.strip()
    if not text:
        raise GridError(f"--grid {key}: no values (give a list such as 0,2.5,5 or a range such as 0:10:11)")
    if RANGE_RE.match(text):
        parts = text.split(":")
        if len(parts) != 3:
            raise GridError(f"--grid {key}: range {text!r} needs START:STOP:COUNT, e.g. 0:10:11")
        lo, hi = _number(parts[0], "start", key), _number(parts[1], "stop", key)
        try:
            n = int(parts[2])
        except ValueError:
            raise GridError(f"--grid {key}: range count {parts[2].strip()!r} is not a whole number "
                            "(a range is START:STOP:COUNT, e.g. 0:10:11)") from None
        if n < 1:
            raise GridError(f"--grid {key}: range {text!r} is empty (COUNT must be at least 1)")
        if n == 1 and lo != hi:
            raise GridError(f"--grid {key}: range {text!r} has one point but START != STOP")
        if n > MAX_POINTS:
            raise GridError(f"--grid {key}: range {text!r} has more than {MAX_POINTS} points")
        return [float(f"{x:.12g}") for x in np.linspace(lo, hi, n)]
    items = [t.strip() for t in text.split(",")]
    if any(not t for t in items):
        raise GridError(f"--grid {key}: empty item in the list {text!r}")
    return _normalise(key, [sc.parse_value(t) for t in items])


def _normalise(key: str, values: list[Any]) -> list[Value]:
    out: list[Value] = []
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise GridError(f"--grid {key}: value {v!r} must be finite")
        if not isinstance(v, bool | int | float | str):
            raise GridError(f"--grid {key}: value {v!r} is not a number, boolean or word")
        out.append(v)
    # numbers of one key share a type: 0,2.5,5 is 0.0, 2.5, 5.0
    if any(isinstance(v, float) for v in out) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in out):
        out = [float(v) for v in out]
    if len({canonical(v) for v in out}) != len(out):
        raise GridError(f"--grid {key}: a value is given twice")
    return out


def parse_grid_arg(text: str) -> tuple[str, list[Value]]:
    if "=" not in text:
        raise GridError(f"--grid {text!r}: expected KEY=VALUES, e.g. channel.latency_s=0:10:11")
    key, _, values = text.partition("=")
    key = key.strip()
    if not key or not all(p.strip() for p in key.split(".")):
        raise GridError(f"--grid {text!r}: empty key")
    if key == "seed":
        raise GridError("--grid seed: seeds are swept with --seeds N (the scenario's seed, seed+1, ...)")
    return key, parse_values(key, values)


@dataclass
class Sweep:
    scenario_path: Path
    scenario_text: str
    overrides: list[str]
    grid: dict[str, list[Value]]
    seeds: int = 1
    reference: dict[str, str] = field(default_factory=dict)
    spec_path: Path | None = None
    default_out: str | None = None

    @property
    def keys(self) -> list[str]:
        return list(self.grid)

    @property
    def config_hash(self) -> str:
        """Of the scenario text and the overrides: rows of another scenario are not reused."""
        h = hashlib.sha256(self.scenario_text.encode())
        h.update(b"\0" + "\0".join(self.overrides).encode())
        return h.hexdigest()[:12]

    def points(self) -> list[tuple[Value, ...]]:
        return list(itertools.product(*self.grid.values()))


@dataclass(frozen=True)
class RunSpec:
    """One run: a grid point and a seed, and the overrides that make its scenario."""

    index: int
    point: tuple[Value, ...]
    seed: int
    overrides: tuple[str, ...]

    def key(self, config: str) -> tuple[str, ...]:
        return (config, *(canonical(v) for v in self.point), str(self.seed))


def from_args(scenario: str, overrides: list[str], grid_args: list[str], seeds: int) -> Sweep:
    path = Path(scenario)
    if not path.is_file():
        raise GridError(f"scenario file {str(path)!r} not found")
    grid: dict[str, list[Value]] = {}
    for text in grid_args:
        key, values = parse_grid_arg(text)
        if key in grid:
            raise GridError(f"--grid {key}: given twice (one --grid per key)")
        grid[key] = values
    return Sweep(path, path.read_text(encoding="utf-8"), list(overrides), grid, seeds)


def from_spec(spec: str) -> Sweep:
    p = Path(spec)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GridError(f"spec file {str(p)!r} not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise GridError(f"spec {str(p)!r}: cannot read it as TOML: {exc}") from None
    known = {"scenario", "set", "seeds", "out", "grid", "reference"}
    for k in raw:
        if k not in known:
            raise GridError(f"spec {p}: unknown key {k!r} (known: {', '.join(sorted(known))})")
    if not isinstance(raw.get("scenario"), str):
        raise GridError(f"spec {p}: scenario: expected the scenario file's path (relative to the spec)")
    scn_path = (p.parent / raw["scenario"]).resolve()
    if not scn_path.is_file():
        raise GridError(f"spec {p}: scenario {raw['scenario']!r}: no such file ({scn_path})")
    sets = raw.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        raise GridError(f"spec {p}: set: expected a list of KEY=VALUE strings")
    seeds = raw.get("seeds", 1)
    if not isinstance(seeds, int) or isinstance(seeds, bool) or not 1 <= seeds <= MAX_POINTS:
        raise GridError(f"spec {p}: seeds: expected a whole number >= 1")
    table = raw.get("grid")
    if not isinstance(table, dict) or not table:
        raise GridError(f"spec {p}: grid: expected a table of KEY = VALUES")
    grid: dict[str, list[Value]] = {}
    for key, values in table.items():
        if key == "seed":
            raise GridError(f"spec {p}: grid.seed: seeds are swept with seeds = N")
        if isinstance(values, str):
            grid[key] = parse_values(key, values)
        elif isinstance(values, list) and values:
            grid[key] = _normalise(key, values)
        else:
            raise GridError(f"spec {p}: grid.{key}: expected a list or a range string such as \"0:10:11\"")
    reference = raw.get("reference", {})
    from fleet.sweep.reference import FORMULAS
    if not isinstance(reference, dict):
        raise GridError(f"spec {p}: reference: expected a table of METRIC = FORMULA")
    for metric, name in reference.items():
        if name not in FORMULAS:
            raise GridError(f"spec {p}: reference.{metric}: unknown formula {name!r} "
                            f"(known: {', '.join(sorted(FORMULAS))})")
    out = raw.get("out")
    if out is not None and not isinstance(out, str):
        raise GridError(f"spec {p}: out: expected a folder path")
    return Sweep(scn_path, scn_path.read_text(encoding="utf-8"), list(sets), grid, seeds,
                 reference=dict(reference), spec_path=p, default_out=out)


def expand(sweep: Sweep) -> tuple[list[RunSpec], dict[tuple[Value, ...], sc.Scenario]]:
    """Every grid point x seed as a run; every point's scenario built (validated) first.

    Raises ``GridError`` naming the first point that fails, before anything runs."""
    raw = sc.parse_toml(sweep.scenario_text, source=str(sweep.scenario_path))
    try:
        base = sc.from_raw(raw, sweep.overrides)
    except sc.ScenarioError as exc:
        raise GridError(f"{sweep.scenario_path}: {exc}") from None
    n = math.prod(len(v) for v in sweep.grid.values()) * sweep.seeds
    if n > MAX_POINTS:
        raise GridError(f"the grid has {n} runs, more than {MAX_POINTS}: split it")
    if base.seed + sweep.seeds > 2**63:
        raise GridError(f"--seeds {sweep.seeds}: seed {base.seed} + {sweep.seeds} passes 2^63")
    runs: list[RunSpec] = []
    scenarios: dict[tuple[Value, ...], sc.Scenario] = {}
    for point in sweep.points():
        sets = [f"{k}={override_text(v)}" for k, v in zip(sweep.keys, point, strict=True)]
        try:
            scenarios[point] = sc.from_raw(raw, [*sweep.overrides, *sets])
        except sc.ScenarioError as exc:
            where = " ".join(sets)
            raise GridError(f"--grid point {where}: {exc}") from None
        for s in range(sweep.seeds):
            seed = base.seed + s
            runs.append(RunSpec(len(runs), point, seed, (*sweep.overrides, *sets, f"seed={seed}")))
    return runs, scenarios
