"""Many vehicles per process (issue 24, item 1): ``shoal agent --ids`` and ``shoal up
--vehicles-per-process``. A hosted vehicle is its own participant on the bus (keys, token,
announce, Stats, lockstep reports): the run equals ``shoal sim`` and, from outside, looks like
one process per vehicle; one that stops, or a host that is killed, loses only its own."""

from __future__ import annotations

import signal
import subprocess
import sys

from fleet.common import EXIT_RUNTIME, EXIT_WITHOUT
from fleet.runner import run
from shoal import messages as m
from shoal import scenario as sc
from tests.integration.fleetproc import PAPER, ROOT
from viz.mcap_io import read_recording

IDS = ("auv1", "auv2", "auv3")


def nav_samples(rec):
    return sorted((n.vehicle_id, n.t_ns, n) for _, n in rec.of_type(m.Nav))


def fates(rec):
    return sorted((e.src, e.dst, e.seq, e.fate, e.reason or "", e.t_ns, e.t_rx_ns or 0)
                  for _, e in rec.of_type(m.ChannelEvent))


def six_vehicles(tmp_path):
    sys.path.insert(0, str(ROOT / "bench"))
    from fleets import write_fleet_toml

    return write_fleet_toml(6, tmp_path / "fleet6.toml")


def test_hosted_vehicles_in_lockstep_equal_shoal_sim_and_each_is_its_own_participant(tmp_path):
    fleet = six_vehicles(tmp_path)
    out = tmp_path / "up.mcap"
    sets = ["--set", "clock.duration_s=200"]
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "up", str(fleet), "--rtf", "max", "--out", str(out), "--no-view",
         "--no-analyze", "--vehicles-per-process", "4", *sets],
        capture_output=True, text=True, timeout=300, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "6 vehicles in 2 agent processes (up to 4 vehicles each" in proc.stderr
    logs = tmp_path / "up.logs"
    assert sorted(p.name for p in logs.glob("*.log")) == ["host+v0.log", "host+v4.log", "netem.log",
                                                          "record.log"]
    host = (logs / "host+v0.log").read_text()
    assert "host v0..v3: 4 vehicles in this process" in host
    assert "4 of 4 vehicles ran, 4000-4000 steps each; 0 frames used after their arrival time" in host
    live = read_recording(out)
    ref_out = tmp_path / "sim.mcap"
    run(sc.load(fleet, ["clock.duration_s=200"]), ref_out)
    ref = read_recording(ref_out)
    assert len(nav_samples(ref)) == 6 * 2000
    assert nav_samples(live) == nav_samples(ref)
    assert fates(live) and fates(live) == fates(ref)
    # each its own participant: its own announce, final Stats and lockstep reports on its own key
    finals = {s.id for _, s in live.of_type(m.Stats) if s.final}
    assert {f"v{i}" for i in range(6)} <= finals
    announced = {a.vehicle_id for _, a in live.of_type(m.Announce)}
    assert announced == {f"v{i}" for i in range(6)}
    done = {d.id for _, d in live.of_type(m.Done)}
    assert {f"v{i}" for i in range(6)} <= done
    assert "rejecting" not in (logs / "netem.log").read_text()     # no report named another's keys


def test_a_hosted_vehicle_that_stops_stops_alone(live, tmp_path, monkeypatch):
    (tmp_path / "plugs").mkdir()
    (tmp_path / "plugs" / "boom.py").write_text(
        "class Law:\n"
        "    def __init__(self, params, ctx):\n"
        "        self.v_L, self.vid = ctx.v_L, ctx.vehicle_id\n"
        "    def rate(self, t_ns, gamma, heard):\n"
        "        if self.vid == 'auv3' and t_ns >= 40_000_000_000:\n"
        "            raise ArithmeticError('gain schedule ran out')\n"
        "        return self.v_L\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "plugs"))           # the processes inherit it
    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=['coordination.law="boom:Law"', "clock.duration_s=300"])
    f.start_netem("--wait-for", "recorder")
    f.start_recorder(out)
    host = f.spawn("host", ["agent", "-s", str(PAPER), "--ids", "auv1..auv3", "-e", f.endpoint, *f.sets])
    assert host.wait(timeout=300) == EXIT_RUNTIME, f.log("host")
    text = f.log("host")
    assert "auv3: stopped alone: auv3 stopped at t = 40.00 s: its law boom:Law raised ArithmeticError" in text
    assert "2 of 3 vehicles ran, " in text and "-6000 steps each" in text
    assert f.procs["netem"].wait(timeout=120) == EXIT_WITHOUT, f.log("netem")
    assert "the lockstep run went on without auv3" in f.log("netem")
    assert f.procs["record"].wait(timeout=120) == 0, f.log("record")
    rec = read_recording(out)
    last = {v: max(n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == v) for v in IDS}
    assert last["auv1"] == last["auv2"] == 299_900_000_000
    assert last["auv3"] == 39_900_000_000
    [(_, failed)] = rec.of_type(m.PluginFailed)
    assert (failed.vehicle_id, failed.plugin) == ("auv3", "boom:Law")


def test_a_killed_host_loses_its_own_vehicles_only(live, tmp_path):
    fleet = six_vehicles(tmp_path)
    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=["clock.duration_s=2500"], fleet="paper", scenario=fleet)
    f.start_netem("--wait-for", "recorder", "--lease-s", "30")
    f.start_recorder(out)
    f.spawn("a", ["agent", "-s", str(fleet), "--ids", "v0..v2", "-e", f.endpoint, *f.sets])
    b = f.spawn("b", ["agent", "-s", str(fleet), "--ids", "v3..v5", "-e", f.endpoint, *f.sets])
    f.watch()
    f.wait_for(lambda: all(f.t_s(f"v{i}") >= 500 for i in range(6)), 240, "the fleet to reach t = 500 s")
    b.send_signal(signal.SIGKILL)
    assert f.procs["a"].wait(timeout=300) == 0, f.log("a")
    assert f.procs["netem"].wait(timeout=120) == EXIT_WITHOUT, f.log("netem")
    assert "the lockstep run went on without v3, v4, v5" in f.log("netem")
    assert f.procs["record"].wait(timeout=120) == 0, f.log("record")
    rec = read_recording(out)
    # lost mid-run: host b's three (host a's tokens go too, at the end, once its vehicles are done)
    lost = {e.vehicle_id for _, e in rec.of_type(m.Membership)
            if e.change == "lost" and e.t_ns < 2400 * 10**9}
    assert lost == {"v3", "v4", "v5"}
    last = {f"v{i}": max(n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == f"v{i}") for i in range(6)}
    assert all(last[f"v{i}"] == 2499_900_000_000 for i in range(3))
    assert all(last[f"v{i}"] < 2400 * 10**9 for i in range(3, 6))
