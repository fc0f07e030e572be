"""Engines and the unit of work.

An engine runs a list of scenarios and returns their traces: ``list[Scenario] ->
list[Trace]``. A backend (``fleet.sweep.backends``) hands each worker a *unit*, a list of
runs, and the worker calls ``run_unit``: it builds the scenarios, calls the engine, and
returns one row of metrics per run. A unit the engine raises on is run again one scenario
at a time, so one bad run costs only its own row (``status`` = the error).

Only the scalar engine is here (a loop over ``fleet.trace.collect``). The batched engine
(``fleet.batched.run_batch``, which returns the same ``Trace`` objects) plugs into
``ENGINES`` with the unit size it wants: nothing else changes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fleet.sweep.grid import RunSpec
from fleet.sweep.metrics import METRICS, metrics
from fleet.trace import Trace, collect
from shoal import scenario as sc

Engine = Callable[[list[sc.Scenario]], list[Trace]]


def scalar(scenarios: list[sc.Scenario]) -> list[Trace]:
    """The scalar engine: each scenario in turn, in process, exactly as ``shoal sim`` runs it."""
    return [collect(scn) for scn in scenarios]


# name -> (engine, runs per unit). Units of one run balance the load best for the scalar
# engine; a batched engine wants many runs per unit.
ENGINES: dict[str, tuple[Engine, int]] = {
    "scalar": (scalar, 1),
}


@dataclass(frozen=True)
class UnitContext:
    """What every unit of one sweep shares (sent once per unit: small)."""

    scenario_text: str
    source: str
    engine: str = "scalar"
    after_s: float = 300.0
    record_dir: str | None = None      # --record: each run's MCAP in this folder
    keys: tuple[str, ...] = ()         # the grid's keys (the recordings' names)


def error_text(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ").replace("\r", " ").strip()
    return text if len(text) <= 300 else text[:297] + "..."


def recording_name(run: RunSpec, keys: list[str]) -> str:
    parts = [f"{k}={v}" for k, v in zip(keys, run.point, strict=True)] + [f"seed={run.seed}"]
    return "_".join("".join(c if c.isalnum() or c in "._=-" else "-" for c in p) for p in parts) + ".mcap"


def _row(run: RunSpec, scn: sc.Scenario, trace: Trace, ctx: UnitContext) -> dict:
    return {"index": run.index, **metrics(trace, scn, ctx.after_s), "wall_s": trace.wall_s, "status": "ok"}


def _failed(run: RunSpec, exc: BaseException, wall_s: float) -> dict:
    return {"index": run.index, **dict.fromkeys(METRICS), "wall_s": wall_s, "status": error_text(exc)}


def run_unit(runs: list[RunSpec], ctx: UnitContext) -> list[dict]:
    """The worker's function: the rows of ``runs`` (never raises for a run that fails)."""
    raw = sc.parse_toml(ctx.scenario_text, source=ctx.source)
    rows: list[dict] = []
    todo: list[tuple[RunSpec, sc.Scenario]] = []
    for run in runs:
        try:
            todo.append((run, sc.from_raw(raw, list(run.overrides))))
        except Exception as exc:    # validated before the sweep started: only a changed file
            rows.append(_failed(run, exc, 0.0))
    if ctx.record_dir is not None:      # --record: each run through the recorder
        for run, scn in todo:
            out = Path(ctx.record_dir) / recording_name(run, list(ctx.keys))
            t0 = time.perf_counter()
            try:
                rows.append(_row(run, scn, collect(scn, out=out, scenario_toml=ctx.scenario_text), ctx))
            except Exception as exc:
                rows.append(_failed(run, exc, time.perf_counter() - t0))
        return rows
    engine, _ = ENGINES[ctx.engine]
    if len(todo) > 1:
        try:
            traces = engine([scn for _, scn in todo])
            done = [_row(run, scn, tr, ctx) for (run, scn), tr in zip(todo, traces, strict=True)]
        except Exception:
            pass                                # find the one that fails: each alone
        else:
            return rows + done
    for run, scn in todo:
        rows.extend(run_unit_one(run, scn, engine, ctx))
    return rows


def run_unit_one(run: RunSpec, scn: sc.Scenario, engine: Engine, ctx: UnitContext) -> list[dict]:
    t0 = time.perf_counter()
    try:
        [trace] = engine([scn])
        return [_row(run, scn, trace, ctx)]
    except Exception as exc:
        return [_failed(run, exc, time.perf_counter() - t0)]
