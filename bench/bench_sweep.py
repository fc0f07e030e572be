"""Sweep throughput: the scalar engine on two processes against the batched engine (issue 13).

The same N runs of the paper scenario (1000 s each; run i has seed i and coordination.k
spread over 0.05..0.15, so no two are alike), in this one process, one after the other:

1. the scalar engine (``fleet.trace.collect``), the runs shared by a pool of two
   processes (this machine has two cores);
2. the batched engine (``fleet.batched.run_batch``), all runs stepped together in this
   process (``--batched-processes 2``: the batch split in two halves, one per process),
   with numba's kernel when it is installed (``shoal[fast]``), else numpy's
   (``--kernel`` chooses). Its wall time includes compiling numba's kernel.

Prints each engine's wall time, runs per second and microseconds per vehicle-step (wall
time over runs x vehicles x steps), the ratio of the throughputs, and checks that the two
engines agree on every run (gamma and positions within 1e-9, every fate).

With ``--sweeps`` (issue 24) it times whole ``shoal sweep`` commands instead, each engine
in turn (``--engine scalar``, then the default ``auto``, which runs these on the batched
engine), as a user runs them: a process each, start-up, units, metrics and the table included
(``--no-plots``), on every core. Shapes (``--cases``, comma-separated):

- ``line5``: 12 runs of 5 vehicles in line abreast on straight lines, 700 s (the stamped
  law, 5 s latency, Bernoulli loss: ``channel.bernoulli.p`` = 0, 0.2, 0.4, 0.6 x 3 seeds;
  ``bench/fleets.py``);
- ``paper200``: 200 paper runs of 1000 s (``coordination.k`` = 0.05..0.15 in 20 x 10 seeds);
- ``helix24``: 24 paper runs of 1000 s (3 vehicles on the helix; ``coordination.k`` x 3 seeds);
- ``acoustic24``, ``acoustic200``: 24 and 200 runs of scenarios/acoustic.toml, 1000 s (the real
  channel: airtime, Mackenzie, the SNR chain, bursts, half-duplex, SINR collisions, TDMA;
  ``coordination.k`` x 3 and x 10 seeds). Not in the default ``--cases``.

Each prints both engines' wall and CPU time (of every process the command started), the
ratio, and the load average (``os.getloadavg``) before each command: the machine is shared,
so the ratios within one run of this script are what compare. The commands run as an
installed shoal does, with its bytecode cached (``PYTHONDONTWRITEBYTECODE`` is dropped for
them: it costs each process ~0.3 s of compiling), after a warm-up sweep on each engine.

Usage: python bench/bench_sweep.py [--runs 200] [--duration 1000] [--kernel auto|numba|numpy]
                                   [--batched-processes 1] [--skip-scalar]
       python bench/bench_sweep.py --sweeps [--cases line5,paper200,helix24]
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fleet.batched import numba_kernel, run_batch  # noqa: E402
from fleet.trace import collect  # noqa: E402
from shoal import scenario as sc  # noqa: E402

PAPER = ROOT / "scenarios" / "paper.toml"
ACOUSTIC = ROOT / "scenarios" / "acoustic.toml"


def scenario(i: int, n: int, duration: float) -> sc.Scenario:
    return sc.load(PAPER, [f"seed={i}", f"coordination.k={0.05 + 0.1 * i / max(1, n - 1):.6f}",
                           f"clock.duration_s={duration}"])


def _scalar(args):
    """One scalar run, and the CPU time it took (the load of others on the machine counts
    in wall time, not in CPU time)."""
    i, n, duration = args
    c0 = time.process_time()
    tr = collect(scenario(i, n, duration))
    return tr, time.process_time() - c0


def _batched(args):
    lo, hi, n, duration, kernel = args
    c0 = time.process_time()
    traces = run_batch([scenario(i, n, duration) for i in range(lo, hi)], kernel=kernel)
    return traces, time.process_time() - c0


# --sweeps: name -> (scenario, shoal sweep's arguments, runs); the scenario is written by
# bench/fleets.py when it is None
CASES = {
    "line5": (None, ["--grid", "channel.bernoulli.p=0,0.2,0.4,0.6", "--seeds", "3"], 12),
    "paper200": (PAPER, ["--grid", "coordination.k=0.05:0.15:20", "--seeds", "10"], 200),
    "helix24": (PAPER, ["--grid", "coordination.k=0.05:0.15:8", "--seeds", "3"], 24),
    "acoustic24": (ACOUSTIC, ["--grid", "coordination.k=0.05:0.15:8", "--seeds", "3"], 24),
    "acoustic200": (ACOUSTIC, ["--grid", "coordination.k=0.05:0.15:20", "--seeds", "10"], 200),
}


def _subreaper() -> None:
    """Orphans come to this process (Linux): the sweep's forkserver, which reaps its workers,
    outlives the sweep by a moment and would take their CPU time with it."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)     # PR_SET_CHILD_SUBREAPER
    except (OSError, AttributeError):
        pass


def _timed_sweep(scenario: Path, args: list[str], engine: str, out: Path) -> tuple[float, float]:
    """One ``shoal sweep`` command in its own process: (wall s, CPU s of it and every process
    it started: the forkserver and the workers too)."""
    shutil.rmtree(out, ignore_errors=True)
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}    # as installed: .pyc
    subprocess.run([sys.executable, "-m", "fleet.cli", "sweep", str(scenario), *args, "--engine", engine,
                    "--out", str(out), "--no-plots", "-q"], cwd=ROOT, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    while True:                 # the forkserver (reparented here) and whatever else it left
        try:
            os.waitpid(-1, 0)
        except ChildProcessError:
            break
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)


def sweeps(cases: list[str]) -> int:
    from bench.fleets import line_fleet_toml

    _subreaper()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        tmp = Path(tmp)
        line5 = line_fleet_toml(5, tmp / "line5.toml", duration_s=700.0)
        for engine in ("scalar", "auto"):       # bytecode written, numba's kernels in their disk cache
            _timed_sweep(PAPER, ["--grid", "coordination.k=0.1,0.2", "--set", "clock.duration_s=20"], engine,
                         tmp / "warm-up")
        for name in cases:
            scenario, args, n = CASES[name]
            scenario = scenario or line5
            times = {}
            tables = {}
            for engine in ("scalar", "auto"):
                load = os.getloadavg()
                wall, cpu = _timed_sweep(scenario, args, engine, tmp / f"{name}-{engine}")
                times[engine] = wall, cpu
                with open(tmp / f"{name}-{engine}" / "runs.csv", newline="") as fh:
                    tables[engine] = [{k: v for k, v in r.items() if k not in ("wall_s", "engine")}
                                      for r in csv.DictReader(fh)]
                print(f"{name}: {n} runs, --engine {engine}: {wall:.2f} s wall, {n / wall:.2f} runs/s, "
                      f"CPU {cpu:.2f} s (load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f})",
                      flush=True)
            (ws, cs), (wb, cb) = times["scalar"], times["auto"]
            same = tables["scalar"] == tables["auto"]
            print(f"{name}: batched sweep {ws / wb:.1f} x the scalar engine's by wall time, {cs / cb:.1f} x "
                  f"by CPU time (target >= 10 x); tables {'identical' if same else 'DIFFERENT'} but wall_s "
                  "and engine", flush=True)
            if not same:
                return 1
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=200, help="paper runs in the sweep (default 200)")
    ap.add_argument("--duration", type=float, default=1000.0, help="simulated seconds per run (default 1000)")
    ap.add_argument("--kernel", choices=("auto", "numba", "numpy"), default="auto",
                    help="the batched engine's vehicle kernel (auto: numba when installed)")
    ap.add_argument("--batched-processes", type=int, choices=(1, 2), default=1,
                    help="split the batch over this many processes (default 1)")
    ap.add_argument("--skip-scalar", action="store_true", help="time the batched engine only")
    ap.add_argument("--sweeps", action="store_true",
                    help="time whole shoal sweep commands on both engines instead (--cases)")
    ap.add_argument("--cases", default="line5,paper200,helix24",
                    help=f"with --sweeps: comma-separated, of {', '.join(CASES)} (default all)")
    a = ap.parse_args()
    if a.sweeps:
        cases = [c for c in a.cases.split(",") if c]
        unknown = [c for c in cases if c not in CASES]
        if unknown or not cases:
            print(f"bench_sweep: --cases: expected some of {', '.join(CASES)}", file=sys.stderr)
            return 2
        return sweeps(cases)
    if a.runs < 1 or not 0 < a.duration <= 1e5:
        print("bench_sweep: --runs must be >= 1 and --duration in (0, 1e5]", file=sys.stderr)
        return 2
    n, dur = a.runs, a.duration
    kernel = a.kernel if a.kernel != "auto" else ("numba" if numba_kernel() is not None else "numpy")
    probe = scenario(0, n, dur)
    vehicles = len(probe.vehicle)
    steps = round(dur / probe.clock.dt_s)
    vsteps = n * vehicles * steps
    print(f"{n} paper runs of {dur:g} s ({vehicles} vehicles, {steps} steps each: {vsteps:,} vehicle-steps)")

    ctx = mp.get_context("forkserver")
    scalar = None
    if not a.skip_scalar:
        t0 = time.perf_counter()
        cpu_s = 0.0
        with ctx.Pool(2) as pool:
            scalar = []
            for k, (tr, cpu) in enumerate(pool.imap(_scalar, [(i, n, dur) for i in range(n)], chunksize=1)):
                scalar.append(tr)
                cpu_s += cpu
                if (k + 1) % max(1, n // 10) == 0:
                    print(f"  scalar: {k + 1}/{n} runs, {time.perf_counter() - t0:.1f} s", flush=True)
        w_s = time.perf_counter() - t0
        print(f"scalar engine, 2 processes: {w_s:.2f} s wall, {n / w_s:.2f} runs/s, "
              f"{w_s / vsteps * 1e6:.3f} us per vehicle-step; CPU {cpu_s:.2f} s, "
              f"{cpu_s / vsteps * 1e6:.3f} us per vehicle-step on one core")

    t0 = time.perf_counter()
    if a.batched_processes == 1:
        batched, cpu_b = _batched((0, n, n, dur, kernel))
    else:
        half = (n + 1) // 2
        with ctx.Pool(2) as pool:
            parts = pool.map(_batched, [(0, half, n, dur, kernel), (half, n, n, dur, kernel)])
        batched, cpu_b = parts[0][0] + parts[1][0], parts[0][1] + parts[1][1]
    w_b = time.perf_counter() - t0
    print(f"batched engine ({kernel} kernel, {a.batched_processes} process"
          f"{'es' if a.batched_processes > 1 else ''}): {w_b:.2f} s wall, {n / w_b:.2f} runs/s, "
          f"{w_b / vsteps * 1e6:.3f} us per vehicle-step; CPU {cpu_b:.2f} s, "
          f"{cpu_b / vsteps * 1e6:.3f} us per vehicle-step on one core")
    if scalar is not None:
        # on an idle machine each engine's wall time is its CPU time over the processes it runs
        idle = (cpu_s / 2) / (cpu_b / a.batched_processes)
        print(f"ratio: batched throughput = {w_s / w_b:.1f} x the scalar engine's on 2 processes, by wall "
              f"time; {idle:.1f} x by CPU time (what an idle machine gives; target >= 10 x, moonshot "
              f"<= 1 us per vehicle-step)")
        dg = max(float(np.nanmax(np.abs(s.gamma - b.gamma))) for s, b in zip(scalar, batched, strict=True))
        dp = max(float(np.nanmax(np.abs(s.position_m - b.position_m)))
                 for s, b in zip(scalar, batched, strict=True))
        same = all(s.fates == b.fates and np.array_equal(s.e_norm_m, b.e_norm_m)
                   for s, b in zip(scalar, batched, strict=True))
        print(f"agreement: max |gamma| difference {dg:.3g}, max |position| difference {dp:.3g} m, "
              f"fates and |e| {'identical' if same else 'DIFFERENT'} in every run")
        if not (same and dg <= 1e-9 and dp <= 1e-9):
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
