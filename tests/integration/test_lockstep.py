"""The lockstep clock (`--rtf max`): real processes, as fast as the slowest, equal to `shoal sim`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from fleet.commands.up import free_port
from fleet.common import EXIT_WITHOUT
from fleet.runner import run
from netem import bellhop
from shoal import messages as m
from shoal import scenario as sc
from tests.integration.fleetproc import PAPER, ROOT, wait_for_line
from viz.analysis import analyze
from viz.mcap_io import read_recording

IDS = ("auv1", "auv2", "auv3")
ACOUSTIC = ROOT / "scenarios" / "acoustic.toml"
SHALLOW = ROOT / "scenarios" / "shallow-bellhop.toml"


def nav_samples(rec):
    return sorted((n.vehicle_id, n.t_ns, n) for _, n in rec.of_type(m.Nav))


def fates(rec):
    """Every fate with everything the channel decided about it."""
    return sorted((e.src, e.dst, e.seq, e.fate, e.reason or "", e.t_ns, e.t_rx_ns or 0, e.range_m or 0.0,
                   e.snr_db or 0.0) for _, e in rec.of_type(m.ChannelEvent))


def up_max(tmp_path, scenario, *sets, timeout=300):
    out = tmp_path / "up.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "up", str(scenario), "--rtf", "max", "--out", str(out),
         "--no-view", "--no-analyze", *[a for s in sets for a in ("--set", s)]],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, (tmp_path / "up.logs" / "netem.log").read_text()


def sim(tmp_path, scenario, *sets):
    out = tmp_path / "sim.mcap"
    run(sc.load(scenario, list(sets)), out)
    return read_recording(out)


@pytest.mark.parametrize("scenario", [PAPER, ACOUSTIC], ids=["paper", "acoustic"])
def test_lockstep_fleet_decides_every_fate_and_nav_sample_as_shoal_sim(tmp_path, scenario):
    out, netem_log = up_max(tmp_path, scenario)
    live, ref = read_recording(out), sim(tmp_path, scenario)
    assert not live.truncated
    assert len(nav_samples(ref)) == 3 * 10_000
    assert nav_samples(live) == nav_samples(ref)         # every field of every sample, bit for bit
    assert fates(live) and fates(live) == fates(ref)
    windows = [w for _, w in live.of_type(m.Window)]
    assert windows[-1].final and windows[-1].t0_ns == 1000 * 10**9
    assert all(a.t1_ns == b.t0_ns for a, b in zip(windows, windows[1:-1], strict=False))   # no gap
    assert "lockstep clock, windows of up to" in netem_log
    finals = {s.id: s for _, s in live.of_type(m.Stats) if s.final}
    assert all(finals[v].counters["frames_used_late"] == 0 for v in IDS)
    assert finals["netem"].counters["submitted_late"] == finals["netem"].counters["released_late"] == 0
    if scenario == PAPER:                                  # 5 s latency, ideal modem: 5 s windows
        assert "windows of up to 5 s" in netem_log and len(windows) == 201
    else:                                                  # 0.5 s + 0.7 s, cut at pending deliveries
        assert "windows of up to 1.2 s" in netem_log and "half-duplex" in netem_log
        assert max(w.t1_ns - w.t0_ns for w in windows) == 1_200_000_000


def test_lockstep_bellhop_fleet_decides_every_fate_as_shoal_sim(tmp_path, monkeypatch):
    """The BELLHOP scenario as processes over Zenoh equals ``shoal sim``, sample by sample
    and fate by fate: the bit-error drops of auv1's links in the thermocline among them.
    The table is built once, by the in-process sim, into a cache directory the processes
    share (netem reads it: the file is not written again). Lockstep, because a paced netem
    may take a vehicle's first frame before the nav that puts its receivers somewhere."""
    pytest.importorskip("pelagic")
    cache = tmp_path / "cache"
    monkeypatch.setenv("SHOAL_CACHE_DIR", str(cache))       # the processes inherit it
    monkeypatch.setattr(bellhop, "_MEMO", {})                 # built here, not taken from a memo
    sets = ("clock.duration_s=60",)
    ref = sim(tmp_path, SHALLOW, *sets)
    (table,) = (cache / "bellhop").glob("*.npz")
    built = table.stat()
    out, _ = up_max(tmp_path, SHALLOW, *sets, timeout=120)
    after = table.stat()
    assert (after.st_ino, after.st_mtime_ns) == (built.st_ino, built.st_mtime_ns)
    assert list((cache / "bellhop").glob("*.npz")) == [table]
    live = read_recording(out)
    assert len(nav_samples(ref)) == 3 * 600
    assert nav_samples(live) == nav_samples(ref)
    assert fates(live) == fates(ref)
    said = [reason or fate for _, _, _, fate, reason, *_ in fates(ref)]
    assert said.count("delivered") >= 20 and said.count("bit_errors") >= 5, said


def test_a_channel_with_no_delay_runs_one_step_windows_and_says_so(tmp_path):
    sets = ("channel.latency_s=0", "clock.duration_s=20")
    out, netem_log = up_max(tmp_path, PAPER, *sets)
    assert "smallest delay is zero" in netem_log and "one-step windows" in netem_log
    live, ref = read_recording(out), sim(tmp_path, PAPER, *sets)
    windows = [w for _, w in live.of_type(m.Window) if not w.final]
    assert len(windows) == 400 and {w.t1_ns - w.t0_ns for w in windows} == {50_000_000}
    assert nav_samples(live) == nav_samples(ref) and fates(live) == fates(ref)


def test_a_vehicle_killed_in_lockstep_is_let_go_and_the_others_finish(live, tmp_path):
    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=["clock.duration_s=2500"]).start_fleet(IDS, 2500, out, until_s=500,
                                                                     netem_args=("--lease-s", "30"))
    f.procs["auv3"].send_signal(signal.SIGKILL)
    for v in ("auv1", "auv2"):
        assert f.procs[v].wait(timeout=120) == 0, f.log(v)
    # the run went on without auv3: not the discrete run, and netem says so in its exit code
    assert f.procs["netem"].wait(timeout=60) == EXIT_WITHOUT, f.log("netem")
    assert "the lockstep run went on without auv3" in f.log("netem")
    assert f.procs["record"].wait(timeout=60) == 0, f.log("record")
    assert "no answer within" not in f.log("netem")       # let go when its token went, not by the lease
    rec = read_recording(out)
    assert any(e.vehicle_id == "auv3" and e.change == "lost" for _, e in rec.of_type(m.Membership))
    last = {v: max(n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == v) for v in IDS}
    assert last["auv1"] == last["auv2"] == 2499_900_000_000 and last["auv3"] < 2000 * 10**9


def test_a_vehicle_joins_a_lockstep_fleet_at_a_window_and_converges(live, tmp_path):
    # The run is long (a loaded machine may take half a minute to start auv4's process, and the
    # fleet runs ~150x real time); the test ends it once auv4 has run 2500 s beside the others.
    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=["clock.duration_s=40000"]).start_fleet(IDS, 40000, out, until_s=300)
    f.start_agent("auv4", "--path", "helix", "--path-offset", "0,0,5", "--start", "5,-25,10",
                  "--gamma0", "60", "--hears", "auv3", "--heard-by", "auv3")
    f.wait_for(lambda: "auv4" in f.nav, 120, "auv4 to step")
    joined = f.t_s("auv4")
    f.wait_for(lambda: all(f.t_s(v) >= joined + 2500 for v in (*IDS, "auv4")), 240,
               "the fleet with auv4 to run 2500 s more")
    assert f.stop("netem") == 0, f.log("netem")
    for v in (*IDS, "auv4"):
        assert f.stop(v) == 0, f.log(v)
    assert f.stop("record") == 0, f.log("record")
    rec = read_recording(out)
    starts = {w.t0_ns for _, w in rec.of_type(m.Window)}
    first4 = min(n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == "auv4")
    assert first4 >= 300 * 10**9 and first4 in starts         # it entered at the start of a window
    last = {n.vehicle_id: n for _, n in sorted(rec.of_type(m.Nav), key=lambda x: x[1].t_ns)}
    assert abs(last["auv4"].gamma - last["auv3"].gamma) < 0.1    # and converged with its neighbour
    assert abs(last["auv1"].gamma - last["auv3"].gamma) < 0.1


def test_a_restarted_netem_finds_the_lockstep_clock_and_window(live, tmp_path):
    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=["clock.duration_s=20000"]).start_fleet(IDS, 20000, out, until_s=300)
    assert f.stop("netem") == 0
    f.wait_for(lambda: len({f.t_s(v) for v in IDS}) == 1, 10, "the fleet to wait at one window's end")
    stopped_at = f.t_s("auv1")
    f.start_netem()
    f.wait_for(lambda: "joined the lockstep clock" in f.log("netem"), 30, "netem to find the clock")
    f.wait_for(lambda: all(f.t_s(v) >= stopped_at + 500 for v in IDS), 60, "the fleet to go on")
    resumed = float(f.log("netem").split("joined the lockstep clock at t = ")[1].split(" s")[0])
    assert abs(resumed - stopped_at) < 10                        # where the fleet was, not at 0
    for v in IDS:
        f.stop(v)
    f.stop("record")
    rec = read_recording(out)
    for v in IDS:                 # no step lost or repeated across the restart: nav every 0.1 s
        times = sorted(n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == v)
        assert times == list(range(0, times[-1] + 1, 100_000_000)), v


def test_bad_clock_values_exit_2_with_one_line():
    netem = ["netem", "-s", str(PAPER), "-l", f"tcp/127.0.0.1:{free_port()}"]
    for argv, needle in ((["up", str(PAPER), "--rtf", "0"], "--rtf"),
                         (["up", str(PAPER), "--rtf", "1e308"], "--rtf"),
                         ([*netem, "--rtf", "lockstep"], "'max'"),
                         ([*netem, "--rtf", "max", "--lease-s", "0"], "--lease-s"),
                         (["up", str(PAPER), "--web-port", "70000"], "--web-port")):
        proc = subprocess.run([sys.executable, "-m", "fleet.cli", *argv], capture_output=True, text=True,
                              timeout=30, cwd=ROOT, check=False)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0], (argv, proc.stderr)


def test_lockstep_runs_the_link_layer_as_shoal_sim(tmp_path):
    """ARQ (acks, repetitions, outcomes) and energy through live processes: the same as in process.
    (TDMA with a guard that leaves room for the acks, broadcasts two cycles apart.)"""
    sets = ("clock.duration_s=300", "channel.arq.retries=2", "channel.mac.guard_s=2.0",
            "coordination.broadcast_period_s=38.0")
    out, _ = up_max(tmp_path, ACOUSTIC, *sets)
    live, ref = read_recording(out), sim(tmp_path, ACOUSTIC, *sets)
    every = lambda rec: sorted((e.src, e.dst, e.seq, e.fate, e.reason or "", e.t_ns, e.ack, e.attempt or 0)  # noqa: E731
                               for _, e in rec.of_type(m.ChannelEvent))
    outcomes = lambda rec: sorted((o.src, o.dst, o.seq, o.outcome, o.attempts)  # noqa: E731
                                  for _, o in rec.of_type(m.ArqOutcome))
    assert every(live) == every(ref)
    assert any(e[6] for e in every(ref)) and any(e[7] for e in every(ref))    # acks and repetitions
    assert outcomes(live) == outcomes(ref) and {o[3] for o in outcomes(ref)} >= {"acked"}
    assert nav_samples(live) == nav_samples(ref)
    final = next(s for _, s in live.of_type(m.Stats) if s.final and s.id == "netem")
    energy = {k: float(v) for k, v in ref.metadata["shoal.run"].items() if k.startswith("energy_j.")}
    assert energy and all(final.values[k] == pytest.approx(v, rel=1e-6) for k, v in energy.items())


@pytest.mark.alone
def test_sixty_vehicles_in_lockstep_equal_shoal_sim(tmp_path):
    """Issue 23, item 8: at 60 processes on two cores netem used to give up on slow but live
    participants after 5 s (16 windows in 200 s), and 1 s leases lost live processes' tokens
    under the load (17 of 61 in a 20 s run). A live one is now waited for; equality holds.
    ``shoal up`` now hosts the 60 in one process per core (``--vehicles-per-process auto``);
    60 processes are still what ``--vehicles-per-process 1`` runs (bench/bench_live.py)."""
    sys.path.insert(0, str(ROOT / "bench"))
    from fleets import write_fleet_toml

    fleet = write_fleet_toml(60, tmp_path / "fleet60.toml")
    out, netem_log = up_max(tmp_path, fleet, "clock.duration_s=20", timeout=600)
    live, ref = read_recording(out), sim(tmp_path, fleet, "clock.duration_s=20")
    assert len(nav_samples(ref)) == 60 * 200
    assert nav_samples(live) == nav_samples(ref)
    assert fates(live) and fates(live) == fates(ref)
    assert "going on without" not in netem_log and "is gone" not in netem_log
    hosts = sorted(p.name for p in (tmp_path / "up.logs").glob("host+*.log"))
    assert hosts == ["host+v0.log", "host+v30.log"] or (os.cpu_count() or 1) != 2


def test_forged_dones_and_nav_in_a_lockstep_run_are_refused_or_said(live, tmp_path):
    """Issue 23, items 2 and 3 rerun on auv1's own keys (no TLS: anyone may put there): a
    Done naming auv2 (it let netem go on without auv2: 159 frames used late), a Done from
    beyond the window granted, Dones announcing 1000 nav that never come (the run took
    133.8 s, the recorder never ended), a nav at t = 0. The first two are refused and
    counted; the third is cut to what a step allows, waited for 10 s, written off and said
    (exit 5: the run was told something that did not happen); nav and fates equal sim."""
    from shoal.zbus import ZenohBus, ZenohSettings
    from tests.unit.test_rerun_bridge import nav

    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=["clock.duration_s=1000"]).start_fleet(IDS, 1000, out, until_s=1.0)
    k = f.keys
    intruder = ZenohBus(ZenohSettings(connect=[f.endpoint], listen=[]))
    try:
        # inside a window that is over (windows end on multiples of 5 s): no real Done's time
        t = max(5 * 10**9, int(f.t_s("auv1") * 1e9) // (5 * 10**9) * (5 * 10**9)) - 2_500_000_000
        for payload in (m.Done(t_ns=t + 5 * 10**9, seq=0, role="agent", id="auv2"),
                        m.Done(t_ns=10**15, seq=0, role="agent", id="auv1"),
                        m.Done(t_ns=t, seq=0, role="agent", id="auv1", sent={k.nav("auv1"): 1000}),
                        m.Done(t_ns=t, seq=0, role="recorder", id="auv1")):
            intruder.publish(k.done("auv1"), m.encode(payload))
        intruder.publish(k.nav("auv1"), m.encode(nav("auv1", 0, 0.0)))
    finally:
        intruder.close()
    assert f.procs["netem"].wait(timeout=300) == EXIT_WITHOUT, f.log("netem")[-1500:]
    assert "messages announced by auv1 never came within 10 s of its Done" in f.log("netem")
    for name in ("record", *IDS):
        assert f.procs[name].wait(timeout=120) == 0, f.log(name)[-1500:]
    rec, ref = read_recording(out), sim(tmp_path, PAPER, "clock.duration_s=1000")
    assert nav_samples(rec) == nav_samples(ref) and fates(rec) == fates(ref)
    netem = [s for _, s in rec.of_type(m.Stats) if s.role == "netem" and s.final][-1]
    assert netem.rejected.get("done_key_mismatch") == 1 and netem.rejected.get("done_role_mismatch") == 1
    assert netem.rejected.get("done_beyond_window") == 1 and netem.rejected.get("nav_not_newer") == 1
    assert not analyze(rec).report["completeness"]["complete"]
def test_a_member_that_lives_but_does_not_answer_is_dropped_from_the_window_and_logged(live, tmp_path):
    """A process that says hello, becomes a member, keeps its token and never answers: netem
    waits --lease-s for it, drops it from that window and says so; the fleet goes on."""
    f = live(rtf="max", sets=["clock.duration_s=2000"]).start_fleet(
        IDS, 2000, tmp_path / "run.mcap", until_s=50, netem_args=("--lease-s", "1"))
    windows: list[m.Window] = []
    f.bus.subscribe(f.keys.window, lambda k, p: (windows.append(m.decode(p, m.Window)), notify(f)))
    token = f.bus.declare_token(f.keys.alive("agent", "auv9"))
    try:
        f.bus.publish(f.keys.done("auv9"), m.encode(m.Done(t_ns=0, seq=0, role="agent", id="auv9")))  # hello
        f.wait_for(lambda: any("auv9" in w.members for w in windows), 30, "auv9 to be a member")
        first = next(w for w in windows if "auv9" in w.members)
        text = wait_for_line(f.procs["netem"], f.tmp / "netem.log",
                             "no answer within --lease-s 1 s from auv9", 30)
        said = next(ln for ln in text.splitlines() if "no answer within --lease-s 1 s from auv9" in ln)
        assert said.endswith("going on without them: this run is not the discrete one"), said
        assert f"lockstep window [{first.t0_ns * 1e-9:.2f}, {first.t1_ns * 1e-9:.2f}) s" in said
        # and the window after it was granted: the fleet went on
        f.wait_for(lambda: windows[-1].seq > first.seq, 30, "the next window")
    finally:
        token.undeclare()                       # gone for good: let go, as a dead member is
    for v in IDS:
        assert f.procs[v].wait(timeout=120) == 0, f.log(v)
    # it went on without a participant that was alive: the run is not the discrete one, and says so
    assert f.procs["netem"].wait(timeout=60) == EXIT_WITHOUT, f.log("netem")


def test_the_recorder_trails_by_one_window_and_no_more(live, tmp_path):
    """The recorder frozen (SIGSTOP, for at most 2.5 s: within the 5 s session lease): netem
    grants at most the window after the next of the last one the recorder finished, whatever
    the vehicles do, then waits; thawed, the recording is whole."""
    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=["clock.duration_s=1500"]).start_fleet(IDS, 1500, out, until_s=100)
    windows: list[m.Window] = []
    done: list[m.Done] = []
    f.bus.subscribe(f.keys.window, lambda k, p: (windows.append(m.decode(p, m.Window)), notify(f)))
    f.bus.subscribe(f.keys.done("recorder"), lambda k, p: (done.append(m.decode(p, m.Done)), notify(f)))
    f.wait_for(lambda: len(done) > 2, 30, "the recorder's answers")
    rec = f.procs["record"]
    rec.send_signal(signal.SIGSTOP)
    try:
        # what it answered before it froze has arrived within this; netem gets to the bound
        f.wait_for(lambda: windows and windows[-1].seq >= done[-1].seq + 2, 2.0, "the bound")
        held = windows[-1].seq
        # and goes no further while the recorder is frozen
        with f.cond:
            beyond = f.cond.wait_for(lambda: windows[-1].seq > done[-1].seq + 2, timeout=0.5)
        assert not beyond and held == done[-1].seq + 2, (held, done[-1].seq)
    finally:
        rec.send_signal(signal.SIGCONT)
    for v in IDS:
        assert f.procs[v].wait(timeout=300) == 0, f.log(v)
    assert f.procs["netem"].wait(timeout=60) == 0 and rec.wait(timeout=60) == 0, f.log("record")
    navs = read_recording(out).of_type(m.Nav)
    assert sum(1 for _ in navs) == 3 * 15_000               # every nav sample of the 1500 s


def notify(f) -> None:
    with f.cond:
        f.cond.notify_all()


NAVIGATION = ROOT / "scenarios" / "navigation.toml"


def estimates(rec):
    return sorted((e.vehicle_id, e.t_ns, e) for _, e in rec.of_type(m.NavEstimate))


def test_lockstep_fleet_with_currents_navigation_and_a_surface_node_is_shoal_sim(tmp_path):
    """Everything of docs/OCEAN.md at once, as processes over Zenoh: a Gauss-Markov current,
    the observer's compensation, dead reckoning corrected by OWTT ranges from a surface node,
    one vehicle broadcasting its estimate (frame layout 2) for the others' ranges: every nav,
    every estimate and every fate as ``shoal sim`` has them, bit for bit."""
    sets = ("clock.duration_s=120", 'ocean.current.kind="gauss-markov"', "ocean.current.speed_mps=0.25",
            "ocean.current.speed_sigma_mps=0.05", "ocean.current.direction_deg=80.0",
            "ocean.current.direction_sigma_deg=10.0", 'path_following.current_compensation="observer"',
            "vehicle.auv2.navigation.broadcast_position=true",
            'vehicle.auv2.navigation.kind="dead_reckoning"',
            "vehicle.auv2.navigation.dvl.scale_sigma=0.01", "vehicle.auv2.navigation.owtt.sigma_m=1.0")
    out, _ = up_max(tmp_path, NAVIGATION, *sets)
    live, ref = read_recording(out), sim(tmp_path, NAVIGATION, *sets)
    assert not live.truncated
    assert len(nav_samples(ref)) == 4 * 1200
    assert nav_samples(live) == nav_samples(ref)
    assert len(estimates(ref)) == 3 * 1200 and estimates(live) == estimates(ref)
    assert fates(live) and fates(live) == fates(ref)
    last = {e.vehicle_id: e for _, _, e in estimates(ref)}
    assert all(last[v].ranges_used >= 3 for v in ("auv1", "auv3"))      # from the buoy and auv2
    assert last["auv2"].ranges_used >= 2                                 # from the buoy
    finals = {s.id: s for _, s in live.of_type(m.Stats) if s.final}
    assert all(finals[v].counters["frames_used_late"] == 0 for v in IDS)
