"""Faults beyond kill -9 (issue 23): a slow, narrow or reset Zenoh link (a userspace proxy,
``faultproxy``) and a partition between two hosts (iptables DROP inside a network namespace).
A lockstep run that survives a fault equals ``shoal sim``; one that cannot says so: netem
exits 5 naming who it went on without, and the recording's analysis is incomplete."""

from __future__ import annotations

import shutil
import subprocess
import time

import pytest

from fleet.common import EXIT_LOST, EXIT_WITHOUT
from fleet.runner import run
from shoal import messages as m
from shoal import scenario as sc
from tests.integration.faultproxy import FaultProxy
from tests.integration.fleetproc import PAPER, wait_for_line
from tests.integration.test_secure import LOCAL, ROUTER_PORT, SHORE_IP, Hosts, hosts  # noqa: F401 - the fixture
from viz.analysis import analyze
from viz.mcap_io import read_recording

IDS = ("auv1", "auv2", "auv3")


def navs(rec):
    return sorted((n.vehicle_id, n.t_ns, n) for _, n in rec.of_type(m.Nav))


def fates(rec):
    return sorted((e.src, e.dst, e.seq, e.fate, e.reason or "", e.t_ns)
                  for _, e in rec.of_type(m.ChannelEvent))


def lockstep_through_proxy(live, tmp_path, duration_s: float):
    """netem, the recorder, auv1 and auv3 on netem's port; auv2 through the proxy."""
    out = tmp_path / "run.mcap"
    f = live(rtf="max", sets=[f"clock.duration_s={duration_s:g}"])
    proxy = FaultProxy(int(f.endpoint.rsplit(":", 1)[1]))
    f.start_netem("--wait-for", "recorder")
    f.start_recorder(out)
    for v in IDS:
        extra = ("-e", proxy.endpoint) if v == "auv2" else ()
        f.spawn(v, ["agent", "-s", str(PAPER), "--id", v, *(extra or ("-e", f.endpoint)), *f.sets])
    f.watch()
    return f, proxy, out


@pytest.mark.parametrize("fault", ["delay", "throttle"])
def test_lockstep_through_a_slow_or_narrow_link_equals_shoal_sim(live, tmp_path, fault):
    f, proxy, out = lockstep_through_proxy(live, tmp_path, 300)
    try:
        if fault == "delay":
            proxy.delay_s = 0.02                    # 20 ms each way, on every chunk
        else:
            proxy.rate_bps = 100_000                # 100 kB/s each way
        for name in ("netem", "record", *IDS):
            assert f.procs[name].wait(timeout=300) == 0, f.log(name)[-1500:]
    finally:
        proxy.close()
    assert proxy.connections >= 1 and proxy.bytes > 100_000        # auv2's link was the proxy's
    live_rec = read_recording(out)
    ref = tmp_path / "sim.mcap"
    run(sc.load(PAPER, ["clock.duration_s=300"]), ref)
    ref_rec = read_recording(ref)
    assert navs(live_rec) == navs(ref_rec) and fates(live_rec) == fates(ref_rec)
    assert analyze(live_rec).report["completeness"]["complete"]


def test_a_reset_link_in_lockstep_is_said_never_passed_off_as_the_discrete_run(live, tmp_path):
    """auv2's TCP link reset mid-run: either its session went (netem goes on without it, exit 5,
    the analysis says so) or it came back within the lease and nothing was lost (exit 0, and
    then the run equals shoal sim): never exit 0 over a run that is not the discrete one."""
    f, proxy, out = lockstep_through_proxy(live, tmp_path, 1500)
    try:
        f.wait_for(lambda: f.t_s("auv2") >= 300, 120, "auv2 to reach t = 300 s")
        assert proxy.reset() >= 1
        rc = f.procs["netem"].wait(timeout=300)
        for name in ("record", *IDS):
            f.procs[name].wait(timeout=120)
    finally:
        proxy.close()
    rec = read_recording(out)
    rep = analyze(rec).report
    if rc == 0:
        # the session came back within its lease (seen on a loaded machine): nothing was lost,
        # and the run is the discrete one, sample for sample, or it may not say 0
        ref = tmp_path / "sim.mcap"
        run(sc.load(PAPER, ["clock.duration_s=1500"]), ref)
        ref_rec = read_recording(ref)
        assert navs(rec) == navs(ref_rec) and fates(rec) == fates(ref_rec), f.log("netem")[-1500:]
        assert rep["completeness"]["complete"]
        return
    assert rc == EXIT_WITHOUT, f.log("netem")[-1500:]
    assert "the lockstep run went on without auv2" in f.log("netem")
    assert not rep["completeness"]["complete"]
    assert any("went on without" in x for x in rep["completeness"]["missing"]), rep["completeness"]


# -- two hosts: a partition (iptables DROP inside the sea namespace), a router restarted ----

def partition(host_ns: str, peer_ip: str, on: bool) -> None:
    """DROP (or stop dropping) everything between this namespace and ``peer_ip``."""
    verb = "-I" if on else "-D"
    for chain, flag in (("INPUT", "-s"), ("OUTPUT", "-d")):
        subprocess.run(["ip", "netns", "exec", host_ns, "iptables", verb, chain, flag, peer_ip, "-j", "DROP"],
                       check=True, capture_output=True, timeout=30)


@pytest.fixture
def two_hosts(hosts, tmp_path):  # noqa: F811 - the fixture imported above
    if shutil.which("iptables") is None:
        pytest.skip("no iptables here")
    probe = subprocess.run(["ip", "netns", "exec", hosts[1], "iptables", "-L", "-n"], capture_output=True,
                           text=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip(f"iptables is not allowed in a namespace here: {probe.stderr.strip()}")
    h = Hosts(tmp_path, *hosts)
    yield h
    h.close()


@pytest.mark.parametrize("cut_s", [3.0, 9.0], ids=["shorter-than-the-lease", "longer-than-the-lease"])
def test_a_partition_between_hosts_in_lockstep(two_hosts, cut_s):
    """Shorter than the 5 s lease: TCP and the sessions hold, the run waits, and equals
    ``shoal sim``. Longer: the sea's sessions expire, netem goes on without them and exits 5."""
    h = two_hosts
    out = h.start_fleet(rtf="max", duration_s=3000)
    h.wait_log("netem", "lockstep clock, windows", 90)
    time.sleep(2.0)                      # the fault's schedule: 2 s into the run ...
    partition(h.ns["sea"], SHORE_IP, True)
    try:
        time.sleep(cut_s)                # ... cut for cut_s of wall time
    finally:
        partition(h.ns["sea"], SHORE_IP, False)
    rc = h.procs["netem"].wait(timeout=600)
    h.procs["record"].wait(timeout=300)
    if cut_s >= 5.0:
        # cut off past their sessions' lease, the vehicles missed the run's end; they wait for
        # a (restarted) netem to grant them windows, as shoal up would stop them, the test does
        for v in IDS:
            h.procs[v].terminate()
    for v in IDS:
        h.procs[v].wait(timeout=60)
    rec = read_recording(out)
    if cut_s < 5.0:
        assert rc == 0, h.log("netem")[-1500:]
        ref = h.tmp / "sim.mcap"
        run(sc.load(PAPER, ["clock.duration_s=3000"]), ref)
        ref_rec = read_recording(ref)
        assert navs(rec) == navs(ref_rec) and fates(rec) == fates(ref_rec)
        assert analyze(rec).report["completeness"]["complete"]
    else:
        assert rc == EXIT_WITHOUT, h.log("netem")[-1500:]
        assert "the lockstep run went on without" in h.log("netem")
        assert not analyze(rec).report["completeness"]["complete"]


def router_restarted(h, cache: int):
    """The paper paced at rtf 10 for 200 s across two hosts over TLS, every process given
    ``--cache``; the sea's router killed (SIGKILL) 3 s into the run and started again 2 s
    later: the vehicles run on (a paced fleet runs free without netem) and their clients
    reconnect. Returns the exit codes and the recording."""
    out = h.start_fleet(rtf=10, duration_s=200, extra=["--cache", str(cache)])
    h.wait_log("netem", "clock starts", 90)
    time.sleep(3.0)                                # the fault's schedule: 3 s into the run ...
    router = h.procs["router-sea"]
    router.kill()
    router.wait(timeout=30)
    time.sleep(2.0)                                # ... down for 2 s of wall time (20 s of the run)
    tls = ["--tls", str(h.certs), "-s", str(PAPER), "--vehicles", "auv8"]
    h.spawn("router-sea", "sea", ["router", *tls, "--host", "sea", "--peer", "shore", "-l", LOCAL,
                                  "-e", f"tls/{SHORE_IP}:{ROUTER_PORT}"])
    codes = {name: h.procs[name].wait(timeout=180) for name in IDS}
    codes |= {name: h.procs[name].wait(timeout=120) for name in ("netem", "record")}
    return codes, read_recording(out)


@pytest.mark.parametrize("cache", [0, 1000], ids=["no-cache", "cache-1000"])
def test_a_router_restarted_in_a_paced_run_is_recovered_or_a_recorded_loss(two_hosts, cache):
    """What the vehicles put while no route was there is either fetched again from their
    caches (``--cache``; under TLS each role answers for its own keys' caches only) or a
    ``Gap`` per key once their numbers come again, and the recorder exits 4: never a short
    file that passes. Without a cache it is always a loss. With one it is a race, measured
    in three runs of ``--cache 1000`` (the outage, 2.8 s of wall time, is 281 nav of each
    vehicle: within the cache): twice nothing recovered, once auv2's and auv3's nav recovered
    and auv1's not. The recorder asks the moment the first message after the outage comes,
    which can be before the new router has passed the publisher's cache queryable on: no
    one answers, and Zenoh does not ask again. Also seen, with and without a cache: after
    the restart the sea's puts came through for ~3 s of the run and then no more (their
    tokens alive at netem): a loss at the tail, which no later number reveals; the analysis
    names each vehicle whose recording ends short."""
    h = two_hosts
    codes, rec = router_restarted(h, cache)
    assert all(codes[name] == 0 for name in (*IDS, "netem")), codes
    gaps = [g for _, g in rec.of_type(m.Gap)]
    done = analyze(rec).report["completeness"]
    if cache and codes["record"] == 0:           # recovered: the whole run, and said so
        assert not gaps and done["complete"]
        per_vehicle = {v: sum(1 for _, n in rec.of_type(m.Nav) if n.vehicle_id == v) for v in IDS}
        assert per_vehicle == dict.fromkeys(IDS, 2000)
        return
    assert codes["record"] == EXIT_LOST, h.log("record")[-1500:]
    assert "record: data lost:" in h.log("record")
    keys = {g.key for g in gaps}
    assert gaps and keys <= {f"shoal/paper/{v}/{k}" for v in IDS
                             for k in ("nav", "acomms/tx", "announce", "stats")}, keys
    assert not done["complete"] and done["messages_missing"] == sum(g.missing for g in gaps)
    # every vehicle whose nav stopped before the end is named: the loss at the tail is said too
    last = {v: max((n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == v), default=0) for v in IDS}
    short = [v for v in IDS if last[v] < 199_800_000_000]
    said = " ".join(done["missing"])
    assert all(f"{v} {last[v] * 1e-9:g} s" in said for v in short), (short, done["missing"])


def test_the_recorder_killed_and_restarted_in_lockstep_is_said_in_both_files(live, tmp_path):
    """kill -9 the recorder mid-run and start another: netem goes on without the observer (its
    token went) and exits 5; the first file is readable to its last flush, the second begins
    where the new recorder joined; neither passes for the whole run."""
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    f = live(rtf="max", sets=["clock.duration_s=3000"]).start_fleet(IDS, 3000, first, until_s=300)
    f.procs["record"].kill()
    f.procs["record"].wait(timeout=30)
    f.spawn("record2", ["record", "-s", str(PAPER), "-o", str(second), "-e", f.endpoint, *f.sets])
    assert f.procs["netem"].wait(timeout=300) == EXIT_WITHOUT, f.log("netem")[-1500:]
    assert "the lockstep run went on without recorder" in f.log("netem")
    for name in ("record2", *IDS):
        assert f.procs[name].wait(timeout=120) == 0, f.log(name)[-1500:]
    one, two = analyze(read_recording(first)).report, analyze(read_recording(second)).report
    assert one["run"]["truncated"] and not one["completeness"]["complete"]
    assert not two["completeness"]["complete"]
    assert any("begins at" in x for x in two["completeness"]["missing"]), two["completeness"]


def paced_with_the_recorder_through_proxy(live, tmp_path, recover: int):
    """The paper, paced at rtf 10 for 300 s; the recorder a client of netem through the fault
    proxy (a client's every message crosses its one link), its link reset once every vehicle
    has reached t = 60 s; every process given ``--cache``."""
    out = tmp_path / "run.mcap"
    f = live(rtf=10.0, sets=["clock.duration_s=300"])
    rec = ["--cache", str(recover)]
    proxy = FaultProxy(int(f.endpoint.rsplit(":", 1)[1]))
    wait_for_line(f.start_netem("--wait-for", "recorder", *rec), tmp_path / "netem.log", "listening on", 60)
    f.spawn("record", ["record", "-s", str(PAPER), "-o", str(out), "--mode", "client", "-e", proxy.endpoint,
                       *f.sets, *rec])
    for v in IDS:
        f.start_agent(v, *rec)
    f.watch()
    try:
        f.wait_for(lambda: all(f.t_s(v) >= 60 for v in IDS), 120, "the fleet to reach t = 60 s")
        assert proxy.reset() >= 1
        f.wait_for(lambda: proxy.connections >= 2, 60, "the recorder to connect again")
        codes = {name: f.procs[name].wait(timeout=180) for name in IDS}
        # a paced run's recorder and netem go on until told (as shoal up tells them at the end)
        codes |= {name: f.stop(name, timeout_s=60) for name in ("record", "netem")}
    finally:
        proxy.close()
    return f, out, codes


def test_the_recorders_link_reset_in_a_paced_run_loses_nothing_with_recovery(live, tmp_path):
    """With recovery (``--cache 256``, 256 messages a key): what the recorder missed while its link
    was down (~0.25-1 s of wall time: 2.5-10 s of the run) it fetches from each publisher's
    cache once it is back: every nav and fate of `shoal sim`, no gap, every process exit 0."""
    f, out, codes = paced_with_the_recorder_through_proxy(live, tmp_path, 256)
    assert set(codes.values()) == {0}, (codes, f.log("record")[-1500:])
    rec = read_recording(out)
    ref = tmp_path / "sim.mcap"
    run(sc.load(PAPER, ["clock.duration_s=300"]), ref)
    ref_rec = read_recording(ref)
    assert not list(rec.of_type(m.Gap))
    assert navs(rec) == navs(ref_rec) and fates(rec) == fates(ref_rec)
    assert analyze(rec).report["completeness"]["complete"]


def test_the_recorders_link_reset_in_a_paced_run_without_recovery_is_a_recorded_loss(live, tmp_path):
    """The same with ``--cache 0``: the puts made while its link was down never reach it; the
    first number after them reveals each key's loss (a ``Gap``), the recorder exits 4, and
    the recording lacks exactly what the gaps say."""
    f, out, codes = paced_with_the_recorder_through_proxy(live, tmp_path, 0)
    assert codes["record"] == EXIT_LOST, f.log("record")[-1500:]
    rec = read_recording(out)
    gaps = [g for _, g in rec.of_type(m.Gap)]
    lost_nav = 3 * 3000 - sum(1 for _ in rec.of_type(m.Nav))
    nav_gaps = sum(g.missing for g in gaps if g.key.endswith("/nav"))
    assert lost_nav > 0 and nav_gaps == lost_nav, (lost_nav, gaps)
    assert not analyze(rec).report["completeness"]["complete"]
