"""``shoal sweep``: a scenario over a grid of ``--set`` values and seeds, one deterministic run
each, in parallel; a table of metrics (CSV, parquet), a summary and plots."""

from __future__ import annotations

import contextlib
import importlib.util
import sys
from pathlib import Path

from fleet.common import EXIT_OK, InputError, Parser, cannot_write, float_arg

EXIT_INTERRUPTED = 130
ENGINE_CHOICES = ("auto", "scalar", "batched")
RECORD_REASON = "--record: recorded runs go through shoal sim's recorder (the scalar engine)"


def _positive_int(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def register(sub) -> None:
    p: Parser = sub.add_parser(
        "sweep", help="run a scenario over a grid of values and seeds, in parallel: a table and plots",
        description="Run SCENARIO once for every combination of the --grid values and every seed, each "
        "run deterministic and in process as `shoal sim` runs it (no recording unless --record). "
        "Writes DIR/runs.csv and DIR/runs.parquet (one row per run: the grid values, seed, "
        "settle_1_s, settle_01_s, final_error, fleet_speed, speed_ratio, delivery_ratio, "
        "max_path_error_m, wall_s, engine, status = ok or the error, config), prints a summary (each "
        "point over its seeds; the runs each engine ran) and draws DIR/lines.png (and DIR/heatmap.png "
        "for two keys). Every point is validated before any run starts (and which engine runs it: "
        "--engine). Resumable: the same command again runs only the rows missing (Ctrl-C keeps the "
        "rows done).",
    )
    p.add_argument("scenario", metavar="SCENARIO", nargs="?", help="scenario TOML (or give --spec)")
    p.add_argument("--spec", metavar="FILE",
                   help="a sweep file (scenarios/sweeps/*.toml): scenario, set, grid, seeds, out, reference")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=VALUES",
                   help="sweep a --set key over a list (channel.latency_s=0,2.5,5; coordination.law=eq6,"
                   "stamped) or a range START:STOP:COUNT (0:10:11: 11 points, both ends); repeatable: "
                   "every combination is run")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value for every run (as shoal sim --set; repeatable)")
    p.add_argument("--seeds", type=_positive_int, metavar="N",
                   help="seeds per point: the scenario's seed, seed+1, ..., seed+N-1 (default 1)")
    p.add_argument("--out", "-o", metavar="DIR",
                   help="the sweep's folder (required unless the spec names one)")
    p.add_argument("--workers", type=_positive_int, metavar="N",
                   help="local processes (default: every core of this machine; 1 runs in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask distributed cluster, e.g. tcp://HOST:8786 (pip install "
                   "'shoal[cluster]'; its workers need shoal installed); same table as local")
    p.add_argument("--engine", choices=ENGINE_CHOICES, default="auto",
                   help="auto (the default): every run the batched engine supports (fleet.batched: many runs "
                   "stepped at once, the same values) runs on it, the rest on the scalar engine (shoal sim's "
                   "loop), the summary says why; batched: refuse (exit 2) if a point is not supported; "
                   "scalar: every run on the scalar engine. A batched run's wall_s is its batch's wall time "
                   "divided among the batch's runs")
    p.add_argument("--batch-size", type=_positive_int, metavar="N",
                   help="runs per unit of the batched engine (default: as few units as keep every worker "
                   "busy, each at most 2e6 vehicle x nav samples, ~50 paper runs of 1000 s; smaller "
                   "units show progress sooner and lose less to Ctrl-C)")
    p.add_argument("--record", action="store_true",
                   help="record every run to DIR/recordings/<grid values>_seed=<N>.mcap (for shoal analyze; "
                   "on the scalar engine)")
    p.add_argument("--after-s", type=float_arg(strictly_positive=False), default=300.0, metavar="S",
                   help="max_path_error_m is over t >= S of simulation time, as shoal analyze --after-s "
                   "(default 300)")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the rows whose status is an error (by default a rerun keeps them)")
    p.add_argument("--no-plots", action="store_true", help="write no figures")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from fleet.progress import ProgressBar
    from fleet.sweep import backends, report
    from fleet.sweep.engines import NUMPY_MIN_LANES, Unit, UnitContext, batched_units, run_cost
    from fleet.sweep.grid import GridError, expand, from_args, from_spec
    from fleet.sweep.reference import FORMULAS
    from fleet.sweep.table import Table

    try:
        if args.spec:
            if args.scenario or args.grid:
                raise InputError("--spec names the scenario and the grid: give neither SCENARIO nor --grid")
            sweep = from_spec(args.spec)
            sweep.overrides += args.overrides
        else:
            if not args.scenario:
                raise InputError("give SCENARIO and at least one --grid KEY=VALUES, or --spec FILE")
            if not args.grid:
                raise InputError("no --grid KEY=VALUES: nothing to sweep "
                                 "(e.g. --grid channel.latency_s=0:10:11)")
            sweep = from_args(args.scenario, args.overrides, args.grid, 1)
        if args.seeds is not None:
            sweep.seeds = args.seeds
        runs, scenarios = expand(sweep)
    except GridError as exc:
        raise InputError(str(exc)) from None
    out = args.out or sweep.default_out
    if not out:
        raise InputError("--out DIR: where to write the sweep's table and plots")
    out = Path(out)
    reference = {p: {m: FORMULAS[name](scn) for m, name in sweep.reference.items()}
                 for p, scn in scenarios.items()}

    fallback = _fallbacks(args, sweep.keys, scenarios)      # point -> why the scalar engine runs it

    if args.scheduler and args.workers:
        raise InputError("--workers N is for local processes: a Dask cluster (--scheduler) has its own")
    if args.scheduler:
        backend = backends.Dask(args.scheduler)
    else:
        backend = backends.Local(args.workers or backends.default_workers())
    why: dict[int, str] = {r.index: fallback[r.point] for r in runs if r.point in fallback}
    interrupted = False
    with backend:               # a Dask cluster is reached before the folder is touched
        table = Table(out, sweep.keys, sweep.config_hash)
        table.load()
        todo = [r for r in runs if not table.done(r, args.retry_failed)]
        record_dir = None
        if args.record:
            record_dir = out.resolve() / "recordings"     # absolute: Dask workers write there too
            try:
                record_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise cannot_write(record_dir, exc) from None
        on_batched = [r for r in todo if args.engine != "scalar" and r.point not in fallback]
        costs = {p: run_cost(scn) for p, scn in scenarios.items()}
        min_lanes = 1
        if on_batched and importlib.util.find_spec("numba") is None:     # numpy's kernel
            min_lanes = NUMPY_MIN_LANES
            lanes = sum(costs[r.point].vehicles for r in on_batched)
            if args.engine == "auto" and lanes < NUMPY_MIN_LANES:
                for r in on_batched:
                    why[r.index] = (f"numba is not installed and the batch would have {lanes} vehicles: "
                                    f"numpy's kernel beats the scalar engine from {NUMPY_MIN_LANES} "
                                    "(pip install 'shoal[fast]')")
                on_batched = []
        batched_ids = {r.index for r in on_batched}
        b_units = batched_units(on_batched, [costs[r.point] for r in on_batched], backend.workers, min_lanes,
                                args.batch_size)
        units = b_units + [Unit("scalar", (r,)) for r in todo if r.index not in batched_ids]
        ctx = UnitContext(scenario_text=sweep.scenario_text, source=str(sweep.scenario_path),
                          after_s=args.after_s, record_dir=str(record_dir) if record_dir else None,
                          keys=tuple(sweep.keys))
        if isinstance(backend, backends.Local):
            backend.workers = min(backend.workers, max(1, len(units)))
            backend.name = f"local, {backend.workers} process{'es' if backend.workers > 1 else ''}"
        n_points = len(scenarios)
        split = ""
        if on_batched:
            n_b, n_s = len(b_units), len(todo) - len(on_batched)
            split = (f" ({len(on_batched)} on the batched engine in {n_b} unit{'s' if n_b != 1 else ''}, "
                     f"{n_s} on the scalar engine)")
        print(f"sweep: {len(runs)} runs ({n_points} point{'s' if n_points != 1 else ''} x {sweep.seeds} "
              f"seed{'s' if sweep.seeds != 1 else ''}), {len(runs) - len(todo)} in {table.csv} already, "
              f"{len(todo)} to run on {backend.name}{split}", file=sys.stderr, flush=True)
        progress = None if args.quiet or not todo else ProgressBar(f"sweep {out.name}", unit="runs")
        by_index = {r.index: r for r in todo}
        done = 0
        try:
            with contextlib.closing(backend.map(units, ctx)) as results:
                for rows in results:
                    for row in rows:
                        table.add(by_index[row["index"]], row)
                    done += len(rows)
                    if progress is not None:
                        progress(done, len(todo))
        except KeyboardInterrupt:
            interrupted = True
            if progress is not None and progress.tty:
                progress.stream.write("\n")
        finally:
            table.close()
    rows = table.finish(runs)
    lines = [f"table: {table.csv} ({len(rows)} of {len(runs)} rows)", table.write_parquet(rows)]
    pts = report.points(sweep.keys, sweep.points(), sweep.seeds, rows, reference)
    print(report.summary(sweep.keys, pts))
    ran = [(row["engine"], why.get(r.index)) for r in runs if (row := table.rows.get(r.key(table.config)))]
    print(report.engines(ran))
    if not args.no_plots and not interrupted and rows:
        files = report.write_plots(sweep.keys, sweep.grid, pts, out)
        lines.append("plots: " + (", ".join(str(f) for f in files) if files
                                  else "none (plots are drawn for one or two grid keys)"))
    for line in lines:
        print(line, file=sys.stderr)
    if interrupted:
        print(f"shoal sweep: interrupted with {len(rows)} of {len(runs)} runs in {table.csv}; "
              "the same command again runs the rest", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK


def _fallbacks(args, keys, scenarios) -> dict:
    """Each grid point the scalar engine must run, with the reason (``fleet.batched.unsupported``'s
    line); ``--engine batched`` refuses the first one instead (exit 2)."""
    from fleet.sweep.grid import canonical

    if args.batch_size is not None and (args.engine == "scalar" or args.record):
        raise InputError("--batch-size is the batched engine's: "
                         + ("--engine scalar" if args.engine == "scalar" else "--record")
                         + " runs every run on the scalar engine (drop --batch-size)")
    if args.engine == "scalar":
        return {}
    if args.record:
        if args.engine == "batched":
            raise InputError("--engine batched: --record records every run through shoal sim's recorder, on "
                             "the scalar engine: drop --record, or give --engine auto")
        return dict.fromkeys(scenarios, RECORD_REASON)
    from fleet.batched import unsupported

    out = {}
    for point, scn in scenarios.items():
        reason = unsupported(scn)
        if reason is None:
            continue
        if args.engine == "batched":
            where = " ".join(f"{k}={canonical(v)}" for k, v in zip(keys, point, strict=True))
            raise InputError(f"--engine batched: --grid point {where}: {reason} "
                             "(--engine auto runs such points on the scalar engine)")
        out[point] = reason
    return out
