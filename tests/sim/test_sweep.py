"""``shoal sweep`` end to end: the table, resuming, a run that raises, Ctrl-C, the Dask
backend against local value for value, the metrics against ``shoal analyze`` of the same run
recorded, the eq6 reference sweep against v_L / (1 + k tau_eff), and the engines: batched
(the default, ``--engine auto``, for every point it supports) and scalar giving the same
table, the fallback and its reason, ``--engine batched`` refusing a point it cannot run."""

from __future__ import annotations

import contextlib
import csv
import io
import os
import signal
import subprocess
import sys
import time

import pytest

from fleet.cli import main
from fleet.sweep.metrics import METRICS
from tests.conftest import PAPER, ROOT
from tests.docs_tables import printed, table
from viz.analysis import TRAFFIC

pytestmark = pytest.mark.slow          # a long run: `make check` leaves it out

SHORT = ["--set", "clock.duration_s=60"]
GRID = ["--grid", "channel.latency_s=0,5", "--grid", "coordination.law=eq6,stamped"]


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def _values(rows):
    """A row's values, whichever engine ran it."""
    return [{k: v for k, v in r.items() if k not in ("wall_s", "engine")} for r in rows]


def test_a_small_sweep_writes_one_row_per_run_in_grid_order(tmp_path):
    out = tmp_path / "s"
    code, stdout, stderr = _run(["sweep", str(PAPER), *GRID, "--seeds", "2", *SHORT, "--out", str(out),
                                 "--workers", "2", "-q"])
    assert code == 0, stderr
    rows = _rows(out / "runs.csv")
    assert list(rows[0]) == ["channel.latency_s", "coordination.law", "seed", *METRICS, "wall_s", "engine",
                             "status", "config"]
    assert {r["engine"] for r in rows} == {"batched"}                # --engine auto: all supported
    assert [(r["channel.latency_s"], r["coordination.law"], r["seed"]) for r in rows] == [
        (lat, law, seed) for lat in ("0", "5") for law in ("eq6", "stamped") for seed in ("1", "2")]
    assert all(r["status"] == "ok" for r in rows)
    for r in rows:
        assert float(r["speed_ratio"]) == pytest.approx(float(r["fleet_speed"]) / 0.5, rel=1e-12)
        assert float(r["delivery_ratio"]) == 0.25                     # up 2.5 s of every 10 s
        assert r["max_path_error_m"] == ""                            # the run ends before --after-s 300
        assert float(r["wall_s"]) > 0
    by = {(r["channel.latency_s"], r["coordination.law"]): float(r["fleet_speed"]) for r in rows}
    assert by[("5", "eq6")] < 0.46 < 0.499 < by[("5", "stamped")]     # eq6 slows with the delay
    # the paper's channel has no randomness: the seeds agree
    assert _without_wall(rows[0::2]) == [{**r, "seed": "1"} for r in _without_wall(rows[1::2])]
    pq = pytest.importorskip("pyarrow.parquet").read_table(out / "runs.parquet").to_pylist()
    assert [(r["channel.latency_s"], r["coordination.law"], r["seed"]) for r in pq][:2] == [
        (0, "eq6", 1), (0, "eq6", 2)]
    assert [r["fleet_speed"] for r in pq] == [float(r["fleet_speed"]) for r in rows]
    assert pq[0]["settle_1_s"] is None
    # the summary: a header and one line per point
    lines = stdout.strip().splitlines()
    assert lines[0].split()[:4] == ["channel.latency_s", "coordination.law", "runs", "ok"]
    assert [ln.split()[:3] for ln in lines[1:-1]] == [[lat, law, "2/2"] for lat in ("0", "5")
                                                     for law in ("eq6", "stamped")]
    assert lines[-1] == "engines: 8 runs on the batched engine"
    assert (out / "lines.png").stat().st_size > 10_000 and (out / "heatmap.png").stat().st_size > 10_000


def test_a_rerun_runs_only_what_is_missing(tmp_path):
    out = tmp_path / "s"
    argv = ["sweep", str(PAPER), *GRID, *SHORT, "--out", str(out), "--workers", "1", "-q", "--no-plots",
            "--engine", "scalar"]
    assert _run(argv)[0] == 0
    first = _rows(out / "runs.csv")
    assert {r["engine"] for r in first} == {"scalar"}
    code, _, stderr = _run(argv)
    assert code == 0 and "4 runs (4 points x 1 seed), 4 in" in stderr and "0 to run" in stderr
    assert _rows(out / "runs.csv") == first                          # nothing ran again: same wall_s too
    # drop one row (and leave a row cut short, as a crash would): only that one runs again
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(first[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(first[:2] + first[3:])
        fh.write("5,stamped,1,,,0.1")
    code, _, stderr = _run(argv)
    assert code == 0 and "3 in" in stderr and "1 to run" in stderr
    again = _rows(out / "runs.csv")
    assert _without_wall(again) == _without_wall(first)
    assert [r["wall_s"] for i, r in enumerate(again) if i != 2] == [r["wall_s"] for i, r in enumerate(first)
                                                                    if i != 2]
    # a grid with one more value runs only the new points; another --set reuses nothing
    code, _, stderr = _run([*argv[:2], "--grid", "channel.latency_s=0,5,8", *argv[4:-2]])   # batched
    assert code == 0 and "6 runs" in stderr and "2 to run" in stderr
    assert [r["engine"] for r in _rows(out / "runs.csv")[:6]] == ["scalar"] * 4 + ["batched"] * 2
    code, _, stderr = _run([*argv, "--set", "coordination.k=0.2"])
    assert code == 0 and "4 to run" in stderr
    assert len(_rows(out / "runs.csv")) == 10        # the other scenario's rows are kept, not reused


def test_a_run_that_raises_is_recorded_with_its_error_and_the_sweep_goes_on(tmp_path):
    out = tmp_path / "s"
    # a vehicle of 1 g surging with 10 N diverges at t = 0.05 s (tests/sim/test_divergence.py)
    code, stdout, stderr = _run(["sweep", str(PAPER), "--grid", "vehicle.auv2.params.m11=0.001,31.87", *SHORT,
                                 "--out", str(out), "--workers", "1", "-q"])
    assert code == 0, stderr
    bad, good = _rows(out / "runs.csv")
    assert bad["status"].startswith("DivergedError: auv2 diverged at t = 0.05 s")
    assert all(bad[m] == "" for m in METRICS)
    assert good["status"] == "ok" and float(good["fleet_speed"]) > 0.4
    assert "failed (1): vehicle.auv2.params.m11=0.001 seed=1: DivergedError" in stdout
    # a rerun keeps the failed row; --retry-failed runs it again (and it fails again)
    assert "0 to run" in _run(["sweep", str(PAPER), "--grid", "vehicle.auv2.params.m11=0.001,31.87", *SHORT,
                               "--out", str(out), "-q"])[2]
    assert "1 to run" in _run(["sweep", str(PAPER), "--grid", "vehicle.auv2.params.m11=0.001,31.87", *SHORT,
                               "--out", str(out), "-q", "--retry-failed"])[2]


def _wait_for(cond, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)                # polling a condition, not a guess at a duration


@pytest.mark.parametrize("n, engine", [
    (21, ["--engine", "scalar", "--set", "clock.duration_s=100"]),
    # batched units of one run of 500 s (~0.25 s each: long enough to interrupt)
    (11, ["--engine", "batched", "--batch-size", "1", "--set", "clock.duration_s=500"]),
], ids=["scalar", "batched"])
def test_ctrl_c_keeps_the_rows_done_and_a_rerun_resumes(tmp_path, n, engine):
    out = tmp_path / "s"
    argv = ["sweep", str(PAPER), "--grid", f"channel.latency_s=0:10:{n}", *engine,
            "--out", str(out), "--workers", "2", "-q", "--no-plots"]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "fleet.cli", *argv], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        csv_path = out / "runs.csv"
        _wait_for(lambda: csv_path.exists() and len(csv_path.read_text().splitlines()) >= 2, 60,
                  "a first row in runs.csv")
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted with" in stderr and "the same command again runs the rest" in stderr
    done = _rows(out / "runs.csv")
    assert 1 <= len(done) < n and all(r["status"] == "ok" for r in done)
    assert {r["engine"] for r in done} == {engine[1]}
    lat = [float(r["channel.latency_s"]) for r in done]
    assert lat == sorted(lat)                                   # rewritten in grid order
    assert stdout.strip()                                       # the summary of what was done
    code, _, stderr = _run(argv)
    assert code == 0 and f"{len(done)} in" in stderr and f"{n - len(done)} to run" in stderr
    final = _rows(out / "runs.csv")
    assert len(final) == n and {r["channel.latency_s"]: r for r in final}.keys() >= {
        r["channel.latency_s"] for r in done}
    before = {d["channel.latency_s"] for d in done}
    assert _without_wall([r for r in final if r["channel.latency_s"] in before]) == _without_wall(done)


def test_the_dask_backend_gives_the_same_table_as_local(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the cluster extra: pip install 'shoal[cluster]'")
    argv = ["sweep", str(PAPER), *GRID, "--seeds", "2", *SHORT, "-q", "--no-plots"]
    assert _run([*argv, "--out", str(tmp_path / "local"), "--workers", "2"])[0] == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, scheduler_port=0) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        code, _, stderr = _run([*argv, "--out", str(tmp_path / "dask"),
                                "--scheduler", cluster.scheduler_address, "--batch-size", "3"])
        assert code == 0, stderr
        assert "dask scheduler tcp://127.0.0.1:" in stderr and "(2 workers)" in stderr
        assert "8 on the batched engine in 3 units" in stderr
        code, _, stderr = _run([*argv, "--out", str(tmp_path / "dask-scalar"),
                                "--scheduler", cluster.scheduler_address, "--engine", "scalar"])
        assert code == 0, stderr
    local, dask = _rows(tmp_path / "local" / "runs.csv"), _rows(tmp_path / "dask" / "runs.csv")
    assert len(local) == 8 and _without_wall(dask) == _without_wall(local)
    assert {r["engine"] for r in dask} == {"batched"}
    assert _values(_rows(tmp_path / "dask-scalar" / "runs.csv")) == _values(local)


def test_the_metrics_agree_with_shoal_analyze_of_the_recorded_run(tmp_path):
    import json

    out = tmp_path / "s"
    code, _, stderr = _run(["sweep", str(PAPER), "--grid", "coordination.law=remark6", "--set",
                            "clock.duration_s=200", "--after-s", "100", "--record", "--out", str(out), "-q",
                            "--no-plots"])
    assert code == 0, stderr
    [row] = _rows(out / "runs.csv")
    rec = out / "recordings" / "coordination.law=remark6_seed=1.mcap"
    code, report, _ = _run(["analyze", str(rec), "--json", "--after-s", "100"])
    assert code == 0
    rep = json.loads(report)
    co = rep["coordination"]
    # analyze prints settle times to 0.01 s, errors to 1e-4, speeds to 1e-5; nav is quantised at 1e-6
    assert float(row["settle_1_s"]) == pytest.approx(co["worst_settle_1_s"], abs=0.006)
    assert float(row["settle_01_s"]) == pytest.approx(co["worst_settle_0.1_s"], abs=0.006)
    assert 90 < float(row["settle_1_s"]) < 100 and 170 < float(row["settle_01_s"]) < 180  # the paper's
    assert float(row["final_error"]) == pytest.approx(co["worst_final"], abs=5e-5 + 2e-6)
    assert float(row["fleet_speed"]) == pytest.approx(rep["speed"]["fleet_mean_gamma_dot_last_fifth"],
                                                      abs=5e-6 + 1e-7)
    assert float(row["speed_ratio"]) == pytest.approx(rep["speed"]["ratio_to_v_L"], abs=5e-6 + 1e-7)
    assert float(row["delivery_ratio"]) == pytest.approx(rep["channel"]["delivery_ratio"], abs=5e-5)
    worst_path = max(v["cg_distance_max_after_m"] for v in rep["path"]["vehicles"].values())
    assert float(row["max_path_error_m"]) == pytest.approx(worst_path, abs=5e-5 + 2e-6)


def test_the_eq6_reference_sweep_runs_at_v_L_over_1_plus_k_tau_eff(tmp_path):
    """scenarios/sweeps/eq6.toml as shipped: 11 delays, 1000 s each (~25 s on 2 cores)."""
    out = tmp_path / "eq6"
    code, stdout, stderr = _run(["sweep", "--spec", str(ROOT / "scenarios" / "sweeps" / "eq6.toml"),
                                 "--out", str(out), "-q", "--no-plots"])
    assert code == 0, stderr
    rows = _rows(out / "runs.csv")
    assert [float(r["channel.latency_s"]) for r in rows] == [float(t) for t in range(11)]
    k, v_L, hold = 0.1, 0.5, (0.5 - 0.05) / 2     # CONTROL.md: the hold adds (period - dt)/2 to tau
    for r in rows:
        tau_eff = float(r["channel.latency_s"]) + hold
        assert float(r["fleet_speed"]) == pytest.approx(v_L / (1 + k * tau_eff), rel=0.01), r
        assert float(r["delivery_ratio"]) == 1.0                     # no failures
    assert "fleet_speed expected" in stdout.splitlines()[0]
    # the README's table of this sweep, figure by figure
    shown = table("delay τ [s]")
    assert [float(c[0]) for c in shown] == [float(r["channel.latency_s"]) for r in rows]
    for (_, speed, formula, ratio), r in zip(shown, rows, strict=True):
        expected = v_L / (1 + k * (float(r["channel.latency_s"]) + hold))
        assert speed == printed(float(r["fleet_speed"]), speed)
        assert formula == printed(expected, formula)
        assert ratio == printed(float(r["fleet_speed"]) / expected, ratio)


def test_without_pyarrow_the_csv_is_written_and_one_line_says_how_to_get_parquet(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)            # import pyarrow now raises ImportError
    out = tmp_path / "s"
    code, _, stderr = _run(["sweep", str(PAPER), "--grid", "coordination.k=0.1,0.2", "--set",
                            "clock.duration_s=10", "--out", str(out), "--workers", "1", "-q", "--no-plots"])
    assert code == 0, stderr
    assert len(_rows(out / "runs.csv")) == 2 and not (out / "runs.parquet").exists()
    assert "runs.parquet not written: it needs pyarrow, pip install 'shoal[sweep]'" in stderr


def test_the_batched_and_the_scalar_engine_give_the_same_table(tmp_path):
    """Every row's values, a diverged run's status included (auv2 of 1 g: tests/sim/test_divergence.py)."""
    grid = ["--grid", "vehicle.auv2.params.m11=0.001,31.87", "--grid", "coordination.law=eq6,stamped"]
    tables, outs = {}, {}
    for engine in ("scalar", "batched"):
        code, outs[engine], stderr = _run(["sweep", str(PAPER), *grid, *SHORT, "--out",
                                           str(tmp_path / engine), "--workers", "1", "-q", "--no-plots",
                                           "--engine", engine])
        assert code == 0, stderr
        tables[engine] = _rows(tmp_path / engine / "runs.csv")
    scalar, batched = tables["scalar"], tables["batched"]
    assert _values(batched) == _values(scalar)
    assert [r["engine"] for r in scalar] == ["scalar"] * 4
    assert [r["engine"] for r in batched] == ["batched"] * 4
    assert [r["status"][:37] for r in batched] == ["DivergedError: auv2 diverged at t = 0"] * 2 + ["ok"] * 2
    assert all(float(r["wall_s"]) > 0 for r in batched)
    assert outs["batched"].splitlines()[:-1] == outs["scalar"].splitlines()[:-1]      # the same summary
    assert outs["scalar"].splitlines()[-1] == "engines: 4 runs on the scalar engine"
    assert outs["batched"].splitlines()[-1] == "engines: 4 runs on the batched engine"


def test_auto_leaves_a_point_the_batched_engine_cannot_run_to_the_scalar_one_and_says_why(tmp_path):
    grid = ["--grid", "channel.fragment=false,true", "--seeds", "2", "--set", "clock.duration_s=10"]
    out = tmp_path / "s"
    code, stdout, stderr = _run(["sweep", str(PAPER), *grid, "--out", str(out), "-q", "--no-plots"])
    assert code == 0, stderr
    assert "(2 on the batched engine in 1 unit, 2 on the scalar engine)" in stderr
    rows = _rows(out / "runs.csv")
    assert [(r["channel.fragment"], r["engine"]) for r in rows] == [
        ("false", "batched"), ("false", "batched"), ("true", "scalar"), ("true", "scalar")]
    assert stdout.splitlines()[-2:] == [
        "engines: 2 runs on the batched engine, 2 runs on the scalar engine",
        "scalar engine for 2 runs: channel.fragment: the link layer (fragmentation) is scalar-only"]
    # --engine batched refuses, naming the point, before anything runs or is written
    code, _, stderr = _run(["sweep", str(PAPER), *grid, "--out", str(tmp_path / "b"), "--engine", "batched"])
    assert code == 2 and not (tmp_path / "b").exists()
    assert stderr.strip().splitlines() == [
        "shoal sweep: error: --engine batched: --grid point channel.fragment=true: channel.fragment: "
        "the link layer (fragmentation) is scalar-only (--engine auto runs such points on the scalar engine)"]
    for bad, what in ((["--engine", "batched", "--record"], "--engine batched: --record"),
                      (["--engine", "scalar", "--batch-size", "4"], "--batch-size is the batched engine's")):
        code, _, stderr = _run(["sweep", str(PAPER), "--grid", "coordination.k=0.1,0.2", "--out",
                                str(tmp_path / "c"), *bad])
        assert code == 2 and what in stderr and len(stderr.strip().splitlines()) == 1, stderr


def test_without_numba_a_batch_too_small_for_numpys_kernel_runs_scalar(tmp_path, monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else
                        find_spec(name, *a))
    code, stdout, stderr = _run(["sweep", str(PAPER), "--grid", "coordination.k=0.1,0.2", "--set",
                                 "clock.duration_s=10", "--out", str(tmp_path / "s"), "-q", "--no-plots"])
    assert code == 0, stderr
    assert [r["engine"] for r in _rows(tmp_path / "s" / "runs.csv")] == ["scalar", "scalar"]
    assert stdout.splitlines()[-1] == ("scalar engine for 2 runs: numba is not installed and the batch would "
                                       "have 6 vehicles: numpy's kernel beats the scalar engine from 64 "
                                       "(pip install 'shoal[fast]')")


@pytest.mark.parametrize("gone", [("engine", *TRAFFIC), TRAFFIC], ids=["before-engine", "before-traffic"])
def test_a_table_from_before_the_engine_or_the_broadcast_columns_is_resumed(tmp_path, gone):
    out = tmp_path / "s"
    argv = ["sweep", str(PAPER), "--grid", "coordination.k=0.1,0.2", "--set", "clock.duration_s=10",
            "--out", str(out), "-q", "--no-plots", "--engine", "scalar"]
    assert _run(argv)[0] == 0
    rows = _rows(out / "runs.csv")
    assert all(r["frames_sent"] == "60" and r["traffic_ratio"] == "1.0" for r in rows)   # 3 x 10 s / 0.5 s
    old = [c for c in rows[0] if c not in gone]
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=old, lineterminator="\n", extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    code, _, stderr = _run(argv)
    assert code == 0 and "2 in" in stderr and "0 to run" in stderr, stderr
    # read as the scalar engine's, the columns it did not have empty, written back
    assert _rows(out / "runs.csv") == [{**r, **dict.fromkeys(TRAFFIC, "")} for r in rows]


def test_a_plugin_that_raises_gives_its_row_the_line_shoal_sim_says_on_either_engine(tmp_path, monkeypatch):
    """A vectorised law that raises in the batch: the run is run again on the scalar engine, whose
    row names the plugin, the vehicle and t; the other point of the sweep is unharmed."""
    (tmp_path / "fragile.py").write_text(
        "import numpy as np\n"
        "class Law:\n"
        "    def __init__(self, params, ctx):\n"
        "        self.v_L, self.limit = ctx.v_L, params.get('limit', 1e9)\n"
        "    def rate(self, t_ns, gamma, heard):\n"
        "        if gamma > self.limit:\n"
        "            raise OverflowError('past the limit')\n"
        "        return self.v_L\n"
        "    @classmethod\n"
        "    def batch(cls, laws):\n"
        "        return _B(laws)\n"
        "class _B:\n"
        "    def __init__(self, laws):\n"
        "        self.v_L, self.limit = np.array([w.v_L for w in laws]), np.array([w.limit for w in laws])\n"
        "    def rate(self, idx, t_ns, gamma, heard):\n"
        "        if (gamma > self.limit[idx]).any():\n"
        "            raise OverflowError('past the limit')\n"
        "        return self.v_L[idx].copy()\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.syspath_prepend(str(tmp_path))
    rows = {}
    for engine in ("scalar", "batched"):
        code, _, stderr = _run(["sweep", str(PAPER), "--grid", "coordination.params.limit=80,1000",
                                "--set", 'coordination.law="fragile:Law"', "--set", "clock.duration_s=20",
                                "--engine", engine, "--out", str(tmp_path / engine), "--workers", "1", "-q",
                                "--no-plots"])
        assert code == 0, stderr
        rows[engine] = {r["coordination.params.limit"]: r for r in _rows(tmp_path / engine / "runs.csv")}
    for engine in rows:
        assert rows[engine]["1000"]["status"] == "ok"
        assert rows[engine]["80"]["status"] == ("PluginFailedError: auv1 stopped at t = 1.00 s: its law "
                                                "fragile:Law raised OverflowError: past the limit"), engine
    assert rows["batched"]["1000"]["engine"] == "batched" and rows["batched"]["80"]["engine"] == "scalar"


def test_the_current_and_drift_sweep_runs_on_the_batched_engine(tmp_path):
    """scenarios/sweeps/current-drift.toml (a constant current's speed against the DVL's scale
    error, dead reckoning): ``auto`` gives every point to the batched engine (which runs them as
    the scalar one does: tests/sim/test_batched.py)."""
    code, out, stderr = _run(["sweep", "--spec", str(ROOT / "scenarios" / "sweeps" / "current-drift.toml"),
                              "--set", "clock.duration_s=20", "--seeds", "1", "--out", str(tmp_path / "cd"),
                              "--workers", "1", "-q", "--no-plots"])
    assert code == 0, stderr
    rows = _rows(tmp_path / "cd" / "runs.csv")
    assert len(rows) == 12 and {r["engine"] for r in rows} == {"batched"}
    assert {r["status"] for r in rows} == {"ok"}
    assert out.splitlines()[-1] == "engines: 12 runs on the batched engine"
