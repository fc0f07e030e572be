"""The live fleet: real OS processes over Zenoh on loopback, faults injected."""

from __future__ import annotations

import copy
import dataclasses
import signal
import subprocess
import sys
import time

import msgspec
import pytest
from mcap.reader import make_reader

from fleet.commands.up import free_port
from fleet.runner import run
from shoal import messages as m
from shoal import scenario as sc
from tests.figure_data import all_figure_data
from tests.integration.fleetproc import PAPER, ROOT, wait_for_line
from viz.analysis import analyze, format_report
from viz.mcap_io import read_recording

IDS = ("auv1", "auv2", "auv3")


def test_shoal_up_reproduces_the_in_process_run(tmp_path, paper_300):
    """`shoal up` at rtf 50 (make demo's) gives `shoal sim`'s run: every nav sample and every
    fate, field for field; the same figures (their data: series, labels, colours, not pixels)
    and the same report, whatever order the vehicles' messages reached the recorder in."""
    out = tmp_path / "up.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "up", str(PAPER), "--rtf", "50", "--duration-s", "300",
         "--out", str(out), "--web-port", str(free_port()), "--grpc-port", str(free_port())],
        capture_output=True, text=True, timeout=120, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "coordination error" in proc.stdout          # the analyze summary at the end
    # what the README says make demo ends with
    assert "live run (paced): fidelity defects: none (every frame used at its arrival time)" in proc.stdout
    assert "watch it at http://127.0.0.1:" in proc.stderr and "viewer failed" not in proc.stderr
    live_rec, ref_rec = read_recording(out), read_recording(paper_300)
    navs = lambda r: sorted((n.vehicle_id, n.t_ns, n) for _, n in r.of_type(m.Nav))  # noqa: E731
    assert navs(live_rec) == navs(ref_rec)
    # ranges too: every frame decided with its nav, or its range said unknown and counted
    ref_rec = without_ranges(ref_rec, ranges_said_unknown(live_rec, ref_rec, proc.stderr))
    fates = lambda r: sorted((e.src, e.dst, e.seq, e) for _, e in r.of_type(m.ChannelEvent))  # noqa: E731
    assert fates(live_rec) == fates(ref_rec)
    live, ref = analyze(live_rec), analyze(ref_rec)
    assert list(live.series) == list(ref.series) == list(IDS)
    assert all_figure_data(live) == all_figure_data(ref)
    assert run_report(live.report) == run_report(ref.report)


def without_ranges(rec, unknown: set):
    """``rec`` with the fates and deliveries of ``unknown`` ((src, dst, seq)) rangeless."""
    def blank(msg):
        if isinstance(msg, m.ChannelEvent) and (msg.src, msg.dst, msg.seq) in unknown:
            return msgspec.structs.replace(msg, range_m=None)
        if isinstance(msg, m.AcommsRx) and (msg.src, msg.vehicle_id, msg.seq) in unknown:
            return msgspec.structs.replace(msg, range_m=None)
        return msg
    return dataclasses.replace(rec, messages=[(k, blank(x)) for k, x in rec.messages]) if unknown else rec


def ranges_said_unknown(live, ref, stderr: str) -> set:
    """The fates a paced run recorded without the range ``shoal sim`` gives: as many as shoal
    up's last line said (``ranges unknown``: a receiver's nav came after the frame's deadline,
    on a loaded machine; no fate of the paper's channel depends on a range), none if it said
    nothing."""
    known = {(e.src, e.dst, e.seq) for _, e in ref.of_type(m.ChannelEvent) if e.range_m is not None}
    unknown = {(e.src, e.dst, e.seq) for _, e in live.of_type(m.ChannelEvent) if e.range_m is None} & known
    last = [ln for ln in stderr.splitlines() if "fidelity defects:" in ln][-1]
    said = int(last.split("ranges unknown:")[1]) if "ranges unknown:" in last else 0
    assert said == len(unknown), (last, sorted(unknown)[:10])
    return unknown


def run_report(report: dict) -> str:
    """The report's text of the run itself: without what netem said of each process (when
    its token came and went: live only) and the live run's own section (pacing, fidelity)."""
    rep = copy.deepcopy(report)
    for v in rep["presence"]["vehicles"].values():
        v["netem"] = []
    rep.pop("live", None)
    return format_report(rep)


def test_kill_9_a_vehicle_then_it_rejoins(live, tmp_path):
    f = live(rtf=20.0).start_fleet(IDS, 600, tmp_path / "run.mcap", until_s=20.0)
    f.procs["auv3"].send_signal(signal.SIGKILL)
    killed = time.monotonic()
    # the token's lease is 1 s: netem says "lost" about 1 s after the kill on a quiet
    # machine; the deadline is generous so that a stalled VM does not fail the test
    f.wait_for(lambda: any(ev.vehicle_id == "auv3" and ev.change == "lost" for _, ev in f.membership),
               15, "netem to report auv3 lost")
    lost_at = next(t for t, ev in f.membership if ev.vehicle_id == "auv3" and ev.change == "lost")
    assert lost_at > killed
    t_kill = f.t_s("auv1")
    f.wait_for(lambda: f.t_s("auv1") >= t_kill + 40 and f.t_s("auv2") >= t_kill + 40, 10,
               "auv1 and auv2 to carry on")
    assert f.procs["auv1"].poll() is None and f.procs["auv2"].poll() is None
    f.start_agent("auv3", "--duration-s", "600")
    # (joined after the kill: the watcher may have subscribed after netem's first joins)
    # a new process: on a loaded machine (make test-loaded) it takes seconds to start
    f.wait_for(lambda: any(ev.vehicle_id == "auv3" and ev.change == "joined" and t > killed
                           for t, ev in f.membership), 60, "auv3 to rejoin")
    f.wait_for(lambda: f.t_s("auv3") > t_kill + 40, 30, "auv3 to step again")
    gap = f.coordination_error(IDS)
    assert gap > 5.0                                    # it restarted from its initial state
    f.wait_for(lambda: f.coordination_error(IDS) < 0.5, 40, "auv3 to converge again")
    # while it was gone netem gave it no fates (it did, 800 in 150 s, before): from its
    # last nav on until it came back, nothing was routed to it, and again after
    assert f.stop("record") == 0
    rec = read_recording(tmp_path / "run.mcap")
    changes = [ev for _, ev in rec.of_type(m.Membership) if ev.vehicle_id == "auv3" and ev.role == "agent"]
    lost = next(ev.t_ns for ev in changes if ev.change == "lost")
    back = next(ev.t_ns for ev in changes if ev.change == "joined" and ev.t_ns > lost)
    last_nav = max(n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == "auv3" and n.t_ns < lost)
    to_auv3 = [ev.t_tx_ns for _, ev in rec.of_type(m.ChannelEvent) if ev.dst == "auv3"]
    assert not [t for t in to_auv3 if last_nav + 100_000_000 <= t < back - 1_000_000_000]
    assert any(t < last_nav for t in to_auv3) and any(t > back for t in to_auv3)


def test_netem_restart_keeps_the_clock_and_coordination_resumes(live, tmp_path):
    f = live(rtf=20.0).start_fleet(IDS, 600, until_s=10.0)
    clock = [m.decode(b, m.ClockInfo) for b in f.bus.query(f.keys.clock, 2.0)]          # netem: the owner
    assert f.stop("netem") == 0
    t_stop = f.t_s("auv2")
    f.wait_for(lambda: all(f.t_s(v) >= t_stop + 20 for v in IDS), 10, "vehicles to go on without netem")
    assert all(f.nav[v].neighbours_active == 0 and f.nav[v].gamma_dot == 0.5 for v in IDS)
    assert all(f.procs[v].poll() is None for v in IDS)
    delivered = f.delivered
    f.start_netem()
    f.wait_for(lambda: f.delivered > delivered, 15, "deliveries to resume after the restart")
    after = [m.decode(b, m.ClockInfo).epoch_wall_ns for b in f.bus.query(f.keys.all_clocks, 2.0)]
    assert len(after) == 4                              # netem and the three agents answer
    assert set(after) == {clock[0].epoch_wall_ns}       # one clock, before and after
    assert "joined the running clock" in f.log("netem")
    f.wait_for(lambda: any(f.nav[v].neighbours_active > 0 for v in IDS), 10, "neighbours heard again")
    # coordination resumes: the gap the fleet kept while netem was away (it ran at v_L
    # from t = 10 s, far from converged) closes again, as in the paper's run
    assert f.coordination_error(IDS) > 5.0
    f.wait_for(lambda: f.coordination_error(IDS) < 0.5, 40, "the fleet to converge after the restart")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_recorder_stopped_mid_run(live, tmp_path, sig):
    out = tmp_path / "run.mcap"
    f = live(rtf=20.0).start_fleet(IDS, 600, out, until_s=60.0)
    t_at_signal = max(f.t_s(v) for v in IDS)
    f.procs["record"].send_signal(sig)
    f.procs["record"].wait(timeout=15)
    rec = read_recording(out)
    navs = [n for _, n in rec.of_type(m.Nav)]
    last = max(n.t_ns for n in navs) * 1e-9
    if sig == signal.SIGTERM:
        assert f.procs["record"].returncode == 0
        with open(out, "rb") as fh:                     # a finished file: summary and all
            summary = make_reader(fh).get_summary()
        assert summary is not None and summary.statistics.message_count == rec.message_count
        assert not rec.truncated
        assert last >= t_at_signal - 1.0
    else:
        # the recorder flushes at least every second of wall time, so about one second
        # (x rtf of sim time) is lost; the bound allows a 1 s stall of this VM on top
        assert last >= t_at_signal - 2.0 * f.rtf
        assert analyze(rec).report["run"]["vehicles"] == list(IDS)
        fixed = tmp_path / "fixed.mcap"
        proc = subprocess.run([sys.executable, "-m", "fleet.cli", "recover", str(out), "--out", str(fixed)],
                              capture_output=True, text=True, timeout=60, cwd=ROOT, check=False)
        assert proc.returncode == 0, proc.stderr
        with open(fixed, "rb") as fh:
            assert make_reader(fh).get_summary().statistics.message_count == rec.message_count
        assert read_recording(fixed).messages == rec.messages
    for v in IDS:                                       # nothing missing before the end: every 0.1 s
        times = sorted(n.t_ns for n in navs if n.vehicle_id == v)
        assert times == list(range(0, times[-1] + 1, 100_000_000)), v


def test_two_fleets_on_one_network_do_not_mix(live, tmp_path):
    """Two fleets with the same vehicle ids on one Zenoh network, the second started far
    from the first's gammas: were one frame of either heard by the other, its vehicles
    would move differently. Each fleet's recording equals its own in-process run, sample
    by sample and fate by fate."""
    other = ["--set", "fleet.name=other", "--set", "vehicle.auv1.gamma0=120",
             "--set", "vehicle.auv3.gamma0=30"]
    a = live(rtf=20.0)
    a.start_netem()
    b = live(rtf=20.0, fleet="other", endpoint=a.endpoint)
    b.spawn("netem-b", ["netem", "-s", str(PAPER), "--rtf", "20", "-l", "tcp/127.0.0.1:0",
                        "-e", a.endpoint, *other])
    a.start_recorder(tmp_path / "a.mcap")
    b.spawn("record-b", ["record", "-s", str(PAPER), "-o", str(tmp_path / "b.mcap"), "-e", a.endpoint,
                         *other])
    for v in IDS:
        a.start_agent(v, "--duration-s", "40")
        b.spawn(f"{v}-b", ["agent", "-s", str(PAPER), "--id", v, "-e", a.endpoint, "--duration-s", "40",
                           *other])
    for name in [*IDS, *(f"{v}-b" for v in IDS)]:
        proc = a.procs.get(name) or b.procs[name]
        assert proc.wait(timeout=60) == 0, name
    a.stop("record")
    b.stop("record-b")
    navs = lambda r: sorted((n.vehicle_id, n.t_ns, n) for _, n in r.of_type(m.Nav))  # noqa: E731
    fates = lambda r: sorted((e.src, e.dst, e.seq, e.fate, e.t_tx_ns) for _, e in r.of_type(m.ChannelEvent))  # noqa: E731
    for name, sets in (("a", []), ("b", [o for o in other if o != "--set"])):
        live_rec = read_recording(tmp_path / f"{name}.mcap")
        ref = tmp_path / f"{name}-sim.mcap"
        run(sc.load(PAPER, ["clock.duration_s=40", *sets]), ref)
        ref_rec = read_recording(ref)
        assert len(navs(live_rec)) == 3 * 400             # 40 s at 10 Hz, t = 0 ... 39.9 s
        assert navs(live_rec) == navs(ref_rec), name
        assert fates(live_rec) == fates(ref_rec), name
    # and the two runs differ, so that a mix would have shown
    assert navs(read_recording(tmp_path / "a.mcap")) != navs(read_recording(tmp_path / "b.mcap"))


def test_paced_range_dependent_fates_equal_the_in_process_run_from_t_0(live, tmp_path):
    """Propagation on: each fate carries the sender-receiver range and the arrival time it
    gives. A paced netem holds a frame until the receivers' nav at its time is in (at t = 0
    that nav comes after the first frames: they were decided without a range before, so
    their delay lacked range / c and their range was None), so every ChannelEvent equals
    ``shoal sim``'s, field for field."""
    sets = ["channel.propagation=true", "channel.latency_s=1.0"]
    f = live(rtf=20.0, sets=["clock.duration_s=30", *sets])
    f.start_netem()
    f.start_recorder(tmp_path / "live.mcap")
    for v in IDS:
        f.start_agent(v)
    f.watch()
    for v in IDS:
        assert f.procs[v].wait(timeout=60) == 0, f.log(v)
    f.stop("record")
    assert f.stop("netem") == 0
    f.wait_for(lambda: "netem" in f.stats and f.stats["netem"].final, 15, "netem's final stats")
    ref = tmp_path / "sim.mcap"
    run(sc.load(PAPER, ["clock.duration_s=30", *sets]), ref)
    events = lambda r: sorted(((e.src, e.dst, e.seq), e) for _, e in r.of_type(m.ChannelEvent)  # noqa: E731
                              if e.t_tx_ns < 29e9)
    live_rec = read_recording(tmp_path / "live.mcap")
    live_ev, ref_ev = events(live_rec), events(read_recording(ref))
    assert [k for k, _ in live_ev] == [k for k, _ in ref_ev]
    first = [e for _, e in ref_ev if e.t_tx_ns == 0]
    assert first and all(e.range_m is not None for e in first)
    # under load (make test-loaded) a receiver's nav may come after a frame's deadline: the
    # frame is decided without it and counted, positions_late (netem's final Stats); every
    # difference is one of those (a frame has two receivers here), and a run that counted none
    # equals sim
    final = f.stats["netem"].counters
    assert final["frames"] == 3 * 60
    late = final["positions_late"]
    differ = sum(1 for a, b in zip(live_ev, ref_ev, strict=True) if a != b)
    assert differ <= 2 * late, (differ, late)
    if not late:
        assert live_ev == ref_ev


def run_to_the_end(f, out, *agent_args: str):
    """netem and the recorder with --exit-at-end, the agents with ``agent_args``; every process
    must end by itself, with exit code 0."""
    f.start_netem("--wait-for", "recorder", "--exit-at-end")
    f.spawn("record", ["record", "-s", str(PAPER), "-o", str(out), "-e", f.endpoint, *f.sets,
                       "--exit-at-end"])
    for v in IDS:
        f.start_agent(v, *agent_args)
    for name in ("netem", "record", *IDS):
        assert f.procs[name].wait(timeout=60) == 0, f.log(name)
    return f


def test_netem_and_recorder_exit_by_themselves_at_the_end(live, tmp_path):
    """--exit-at-end (what the compose fleet uses): every process ends on its own, the file
    is finished and holds the whole run, the agents' final stats included."""
    out = tmp_path / "end.mcap"
    f = run_to_the_end(live(rtf=50.0, sets=["clock.duration_s=60"]), out)
    assert "netem: the run ended at t = 60 s" in f.log("netem")
    assert "record: the run ended at t = 60 s" in f.log("record")
    rec = read_recording(out)
    assert not rec.truncated
    finals = {st.id for _, st in rec.of_type(m.Stats) if st.final}
    assert {"netem", *IDS} <= finals
    for v in IDS:
        assert sum(1 for _, n in rec.of_type(m.Nav) if n.vehicle_id == v) == 600


def test_at_the_end_netem_and_recorder_wait_for_vehicles_still_running(live, tmp_path):
    """Vehicles still stepping when the clock passes the end (behind on a loaded machine, or,
    here, told to run 10 s longer): netem keeps the channel and the recorder the file open until
    they are done. Before, both left at the end (the recorder 2 s of wall time later), and the
    last seconds of nav were lost (seen under load: 374 of 1800 nav samples recorded)."""
    out = tmp_path / "long.mcap"
    f = run_to_the_end(live(rtf=5.0, sets=["clock.duration_s=20"]), out, "--duration-s", "30")
    assert "past the end, waiting for auv1, auv2, auv3 to finish" in f.log("record")
    assert "past the end, waiting for" in f.log("netem")
    rec = read_recording(out)
    assert not rec.truncated
    for v in IDS:                                   # t = 0 ... 29.9 s: every nav sample
        assert sum(1 for _, n in rec.of_type(m.Nav) if n.vehicle_id == v) == 300
    assert {"netem", *IDS} <= {st.id for _, st in rec.of_type(m.Stats) if st.final}
    late = [ev for _, ev in rec.of_type(m.ChannelEvent) if ev.t_tx_ns >= 20e9]
    assert late and any(ev.fate == "delivered" for ev in late)      # netem still carried frames


def test_paced_faster_than_the_machine_still_uses_every_frame_on_time(tmp_path, paper_300):
    """At rtf 400 this 2-core machine cannot keep the wall clock (nearly every step starts
    late); the bounded lag keeps every vehicle within the channel's delay of the slowest,
    so the run still equals the in-process one, sample by sample."""
    out = tmp_path / "fast.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "up", str(PAPER), "--rtf", "400", "--duration-s", "300",
         "--out", str(out), "--no-view", "--no-analyze"],
        capture_output=True, text=True, timeout=120, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    live, ref = read_recording(out), read_recording(paper_300)
    navs = lambda r: sorted((n.vehicle_id, n.t_ns, n) for _, n in r.of_type(m.Nav))  # noqa: E731
    assert navs(live) == navs(ref)
    finals = {s.id: s for _, s in live.of_type(m.Stats) if s.final and s.role == "agent"}
    assert sum(s.counters["frames_used_late"] for s in finals.values()) == 0
    assert sum(s.counters["steps_held"] for s in finals.values()) > 0       # the bound did its work


def test_require_refuses_to_start_without_its_recorder_after_the_ready_timeout(live):
    f = live(rtf=20.0)
    started = time.monotonic()
    f.start_netem("--require", "recorder", "--ready-timeout-s", "3")
    for v in IDS:
        f.start_agent(v, "--clock-timeout-s", "5")
    assert f.procs["netem"].wait(timeout=60) == 1, f.log("netem")
    assert time.monotonic() - started >= 3.0             # not before the timeout it was given
    log = f.log("netem")
    waiting = next(ln for ln in log.splitlines() if "netem: waiting up to 3 s for " in ln)
    assert waiting.rstrip().endswith("recorder")
    assert "recorder did not come within 3 s and the run must not go without it" in log
    assert "clock starts" not in log                    # no clock was served
    for v in IDS:                                      # nobody ran: the agents found no clock
        assert f.procs[v].wait(timeout=90) == 1, f.log(v)


def test_wait_for_starts_without_the_absent_process_after_the_ready_timeout(live):
    f = live(rtf=20.0, sets=["clock.duration_s=40"])
    f.start_netem("--wait-for", "recorder", "--ready-timeout-s", "3", "--exit-at-end")
    for v in IDS:
        f.start_agent(v)
    for name in ("netem", *IDS):
        assert f.procs[name].wait(timeout=60) == 0, f.log(name)
    assert "netem: starting without recorder (they join when they come)" in f.log("netem")


@pytest.mark.parametrize(("scenario", "said"), [
    ("acoustic.toml", "netem: lookahead 30 ms of wall time (0.6 s of simulation time)"),
    ("paper.toml", None)], ids=["pending-fates", "final-at-once"])
def test_lookahead_is_wall_time_times_the_rtf_and_said_only_where_it_matters(live, scenario, said):
    f = live(rtf=20.0, scenario=ROOT / "scenarios" / scenario, fleet=scenario.split(".")[0])
    f.start_netem("--lookahead-ms", "30", "--ready-timeout-s", "60")
    text = wait_for_line(f.procs["netem"], f.tmp / "netem.log", "netem: waiting up to 60 s", 30)
    assert f.stop("netem") == 0
    if said:
        assert said in text
    else:                              # the paper's channel decides every fate when its frame comes
        assert "lookahead" not in f.log("netem")
