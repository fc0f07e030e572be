"""A fleet across two hosts, and only those who belong.

Two network namespaces that the test creates, joined by a veth pair (addresses only
inside them, removed at the end): "shore" runs a router, netem and the recorder; "sea"
runs a router and the vehicles. Every process runs inside a namespace; nothing in the
root namespace connects to their addresses: the test reads logs and the recording.
Every link is TLS with mutual authentication, and the routers enforce the fleet's
access control. Skipped, with the reason, where `ip netns` is not allowed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleet.secure import make_certs
from shoal import messages as m
from shoal.protocol import schema_documents
from tests.integration.fleetproc import PAPER, ROOT
from viz.analysis import analyze
from viz.mcap_io import read_recording

IDS = ("auv1", "auv2", "auv3")
SHORE_IP, SEA_IP = "10.231.7.1", "10.231.7.2"
ROUTER_PORT = 7448
LOCAL = f"tls/127.0.0.1:{ROUTER_PORT}"          # each namespace's own loopback


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


@pytest.fixture
def hosts():
    """Two namespaces, shore and sea, with a veth between them; torn down afterwards."""
    tag = f"{os.getpid() % 100000}"
    shore, sea = f"shoal-shore-{tag}", f"shoal-sea-{tag}"
    try:
        probe = _ip("netns", "add", shore, check=False)
    except FileNotFoundError:
        pytest.skip("no `ip` command (iproute2) here")
    if probe.returncode != 0:
        pytest.skip(f"`ip netns add` is not allowed here: {probe.stderr.strip()}")
    try:
        _ip("netns", "add", sea)
        a, b = f"shva{tag}", f"shvb{tag}"
        _ip("link", "add", a, "type", "veth", "peer", "name", b)
        _ip("link", "set", a, "netns", shore)
        _ip("link", "set", b, "netns", sea)
        for ns, dev, addr in ((shore, a, SHORE_IP), (sea, b, SEA_IP)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield shore, sea
    finally:
        for ns in (shore, sea):
            _ip("netns", "del", ns, check=False)


class Hosts:
    def __init__(self, tmp: Path, shore: str, sea: str) -> None:
        self.tmp, self.ns = tmp, {"shore": shore, "sea": sea}
        self.procs: dict[str, subprocess.Popen] = {}
        self.certs = tmp / "certs"
        make_certs(self.certs, "paper", ["router-shore", "router-sea", "netem", "recorder", *IDS, "auv8"])

    def spawn(self, name: str, host: str, argv: list[str],
              python: list[str] | None = None) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115 - the child owns it
        cmd = python or [sys.executable, "-m", "fleet.cli", *argv]
        p = subprocess.Popen(["ip", "netns", "exec", self.ns[host], *cmd], stdout=log,
                             stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        log.close()
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def wait_log(self, name: str, needle: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.log(name):
                return
            if self.procs[name].poll() is not None:
                break
            time.sleep(0.1)            # polling a file another process writes; bounded by the deadline
        raise AssertionError(f"{name}: no {needle!r} within {timeout_s} s: {self.log(name)[-800:]}")

    def routers(self) -> None:
        tls = ["--tls", str(self.certs), "-s", str(PAPER), "--vehicles", "auv8"]
        self.spawn("router-shore", "shore", ["router", *tls, "--host", "shore", "--peer", "sea", "-l", LOCAL,
                                             "-l", f"tls/{SHORE_IP}:{ROUTER_PORT}"])
        self.wait_log("router-shore", "access control default deny", 30)
        self.spawn("router-sea", "sea", ["router", *tls, "--host", "sea", "--peer", "shore", "-l", LOCAL,
                                         "-e", f"tls/{SHORE_IP}:{ROUTER_PORT}"])
        self.wait_log("router-sea", "access control default deny", 30)

    def start_fleet(self, *, rtf: float, duration_s: float, hosted: bool = False, extra=()) -> Path:
        """Routers on both hosts; netem and the recorder on shore, the vehicles at sea (each
        its own process, or ``hosted``: one process, each vehicle its own TLS session);
        ``extra``: more arguments for every one of them but the routers."""
        out = self.tmp / "run.mcap"
        dur = ["--set", f"clock.duration_s={duration_s}", *extra]
        self.routers()
        self.spawn("netem", "shore", ["netem", "-s", str(PAPER), "--rtf", str(rtf), *self.client("netem"),
                                      "--require", "recorder", "--exit-at-end", *dur])
        self.spawn("record", "shore", ["record", "-s", str(PAPER), "-o", str(out), *self.client("recorder"),
                                       "--exit-at-end", *dur])
        if hosted:
            self.spawn("host", "sea", ["agent", "-s", str(PAPER), "--ids", ",".join(IDS),
                                       *self.client("host"), *dur])
            return out
        for v in IDS:
            self.spawn(v, "sea", ["agent", "-s", str(PAPER), "--id", v, *self.client(v), *dur])
        return out

    def client(self, ident: str) -> list[str]:
        return ["-m", "client", "-e", LOCAL, "--tls", str(self.certs)]

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.fixture
def fleet(hosts, tmp_path):
    h = Hosts(tmp_path, *hosts)
    yield h
    h.close()


def test_the_paper_converges_across_two_hosts_over_tls(fleet, paper_300):
    out = fleet.start_fleet(rtf=50, duration_s=300)
    for name in ("netem", "record", *IDS):
        assert fleet.procs[name].wait(timeout=120) == 0, fleet.log(name)[-1500:]
    rec = read_recording(out)
    co = analyze(rec).report["coordination"]
    assert co["worst_final"] < 0.01
    # the same run, fate for fate and sample by sample, as in one process
    ref = paper_300                                    # the session's in-process reference run
    navs = lambda r: sorted((n.vehicle_id, n.t_ns, n) for _, n in r.of_type(m.Nav))  # noqa: E731
    fates = lambda r: sorted((e.src, e.dst, e.seq, e.fate) for _, e in r.of_type(m.ChannelEvent))  # noqa: E731
    ref_rec = read_recording(ref)
    assert navs(rec) == navs(ref_rec)
    assert fates(rec) == fates(ref_rec)


def test_hosted_vehicles_each_present_their_own_certificate_and_equal_one_process_each(fleet, paper_300):
    """Issue 24: one process at sea hosts the three vehicles, each on its own client session with
    its own certificate (the routers let each speak only as itself); the run is the same."""
    out = fleet.start_fleet(rtf=50, duration_s=300, hosted=True)
    for name in ("netem", "record", "host"):
        assert fleet.procs[name].wait(timeout=120) == 0, fleet.log(name)[-1500:]
    host = fleet.log("host")
    assert "3 vehicles in this process" in host and "each on its own session" in host
    rec = read_recording(out)
    navs = lambda r: sorted((n.vehicle_id, n.t_ns, n) for _, n in r.of_type(m.Nav))  # noqa: E731
    fates = lambda r: sorted((e.src, e.dst, e.seq, e.fate) for _, e in r.of_type(m.ChannelEvent))  # noqa: E731
    ref_rec = read_recording(paper_300)
    assert navs(rec) == navs(ref_rec)
    assert fates(rec) == fates(ref_rec)
    assert not [k for k, v in (rec.metadata.get("shoal.recorder") or {}).items()
                if k.startswith("rejected.") and int(v)]


INTRUDER = """
import json, sys, time
import msgspec
from shoal import messages as m
from shoal.zbus import ZenohBus, ZenohSettings
from shoal.keys import Keys
from fleet.secure import TlsFiles
K = Keys("paper")
def session(ident):
    return ZenohBus(ZenohSettings(mode="client", connect=[sys.argv[1]], listen=[],
                                  tls=TlsFiles.in_dir(sys.argv[2], ident).zenoh_settings()))
bus = session("auv1")
got = {"own rx": 0, "auv2 rx": 0, "auv2 nav": 0}
for key, name in (("shoal/paper/auv1/acomms/rx", "own rx"), ("shoal/paper/auv2/acomms/rx", "auv2 rx"),
                  ("shoal/paper/auv2/nav", "auv2 nav")):
    bus.subscribe(key, lambda k, p, name=name: got.__setitem__(name, got[name] + 1))
# wait until the fleet is past t = 1 s (every vehicle's first nav is in): what follows are replays
moving = []
sub = bus.subscribe(K.progress, lambda k, p: moving.append(m.decode(p, m.Progress).t_ns > 10**9))
deadline = time.monotonic() + 60
while not any(moving) and time.monotonic() < deadline:
    time.sleep(0.05)                   # a condition with a deadline: the fleet's progress
sub.undeclare()
print("intruder: fleet moving", any(moving))
# the clock, forged 23 h ahead, on netem's key and on auv1's own follower key
forged = m.encode(m.ClockInfo(kind="paced", epoch_wall_ns=time.time_ns() + 23 * 3600 * 10**9, rtf=10.0))
bus.serve(K.clock, lambda: forged)
bus.serve(K.clock_of("auv1"), lambda: forged)
tx = m.encode(m.AcommsTx(t_ns=0, vehicle_id="auv2", seq=4000000000, frame=b"forged"))
nav0 = m.Nav(t_ns=0, vehicle_id="auv1", position_m=(0.0, 0.0, 0.0), quaternion=(1.0, 0.0, 0.0, 0.0),
             rpy_rad=(0.0, 0.0, 0.0), velocity_mps=(0.0, 0.0, 0.0), omega_radps=(0.0, 0.0, 0.0), gamma=0.0,
             gamma_dot=0.0, e_m=(0.0, 0.0, 0.0), e_norm_m=0.0, path_point_m=(0.0, 0.0, 0.0),
             tau=(0.0, 0.0, 0.0), neighbours_active=0)
announce = m.encode(m.Announce(t_ns=0, vehicle_id="auv1", hears=["auv2"], heard_by=["auv3"]))
for i in range(50):
    bus.publish("shoal/paper/auv2/acomms/tx", tx)              # auv2's key: denied by the router
    bus.publish("shoal/paper/auv1/stats", b"own key %d" % i)   # auv1's own key: let through
    bus.publish(K.nav("auv1"), m.encode(nav0))                  # own key, older than its last
    bus.publish(K.announce("auv1"), announce)                   # own key, who hears it: closed
    time.sleep(0.05)                  # a stream of puts over 2.5 s (the load under test), not a wait
print("intruder: schemas", len(bus.query("shoal/paper/schemas/**", 5.0)))
print("intruder: scenario", len(bus.query("shoal/paper/scenario", 5.0)))
asker = session("auv1")               # another session: the forged queryable is not its own
print("intruder: clock", [k for k, _ in asker.query_keyed(K.clock, 2.0)])
asker.close()
# this host's router certificate, presented to this host's router by a client
try:
    rogue = session("router-sea")
    cut = m.encode(m.ChannelSet(t_ns=0, assignments=["channel.outage.down_fraction=1"]))
    for i in range(20):
        rogue.publish(K.netem_control, cut)
        time.sleep(0.05)
    rogue.close()
    print("intruder: router certificate connected")
except Exception as exc:
    print("intruder: router certificate refused", exc)
bus.close()
print("intruder: received", json.dumps(got))
print("intruder: done")
"""


def test_a_certificate_may_publish_only_its_own_keys_and_strangers_are_refused(fleet):
    dur = ["--set", "clock.duration_s=200"]
    out = fleet.start_fleet(rtf=10, duration_s=200)
    fleet.wait_log("netem", "clock starts", 60)
    # auv1's certificate, from the sea host, forging auv2's transmissions
    fleet.spawn("intruder", "sea", [], python=[sys.executable, "-c", INTRUDER, LOCAL, str(fleet.certs)])
    assert fleet.procs["intruder"].wait(timeout=90) == 0, fleet.log("intruder")
    said = fleet.log("intruder")
    assert f"intruder: schemas {len(schema_documents())}" in said   # fleet roles may read the schemas
    assert "intruder: scenario 1" in said                          # and the resolved scenario
    assert "intruder: clock ['shoal/paper/clock']" in said         # one answer: netem's, not its own
    # and it receives only what its certificate's vehicle may: its own deliveries (a dozen or
    # so in the seconds it listened), none of auv2's, and no other vehicle's nav
    got = json.loads(said.split("intruder: received ", 1)[1].splitlines()[0])
    assert got["own rx"] > 0 and got["auv2 rx"] == 0 and got["auv2 nav"] == 0, got
    # auv3 joins late and asks for the clock: it gets netem's, never the forged one
    fleet.spawn("late", "sea", ["agent", "-s", str(PAPER), "--id", "auv8", "--path", "helix", "--start",
                                "5,-25,10", "--hears", "auv3", *fleet.client("auv8"), *dur])
    # a certificate of another fleet's CA, and no certificate at all: refused at the door
    other = fleet.tmp / "other"
    make_certs(other, "paper", ["auv9"])
    fleet.spawn("stranger", "sea", ["agent", "-s", str(PAPER), "--id", "auv9", "--path", "helix", "--start",
                                    "5,-25,10", "--hears", "auv3", "-m", "client", "-e", LOCAL,
                                    "--tls", str(other), *dur])
    fleet.spawn("plain", "sea", ["agent", "-s", str(PAPER), "--id", "auv9", "--path", "helix", "--start",
                                 "5,-25,10", "--hears", "auv3", "-m", "client", "-e",
                                 f"tcp/127.0.0.1:{ROUTER_PORT}", *dur])
    for name in ("stranger", "plain"):
        assert fleet.procs[name].wait(timeout=60) == 2, fleet.log(name)
        assert "cannot open a zenoh session" in fleet.log(name), fleet.log(name)
    for name in ("netem", "record", *IDS, "late"):
        assert fleet.procs[name].wait(timeout=120) == 0, fleet.log(name)[-1500:]
    assert "joining at t =" in fleet.log("late") and "refusing" not in fleet.log("late")
    assert "intruder: router certificate connected" in said       # it connects, and may do nothing:
    rec = read_recording(out)
    assert not list(rec.of_type(m.ChannelChange))                   # its ChannelSet never reached netem
    topics = [k for k, _ in rec.messages]
    assert not any(e.seq == 4000000000 for _, e in rec.of_type(m.ChannelEvent))      # netem never had it
    tx2 = [t for _, t in rec.of_type(m.AcommsTx) if t.vehicle_id == "auv2"]
    assert tx2 and all(t.frame != b"forged" for t in tx2)                           # only auv2's own
    finals = {s.id: s for _, s in rec.of_type(m.Stats) if s.final}
    assert "tx_key_mismatch" not in finals["netem"].rejected                          # not even seen
    # what auv1 may rightly put, refused by what it says: replayed nav, who hears it
    assert finals["netem"].rejected["nav_not_newer"] == 50
    assert finals["netem"].rejected["announce_heard_by_closed"] == 50
    assert rec.rejected["_rejected/shoal/paper/auv1/nav"] == 50
    assert sum(1 for _, n in rec.of_type(m.Nav) if n.vehicle_id == "auv1") == 2000      # t = 0 .. 199.9 s
    assert not any(e.src == "auv1" and e.dst == "auv3" for _, e in rec.of_type(m.ChannelEvent))
    # the same process could publish on auv1's own keys (the recorder kept them, raw)
    assert rec.rejected["_rejected/shoal/paper/auv1/stats"] == 50
    assert not any("auv9" in k for k in topics)                                      # strangers: nothing
    members = {ev.vehicle_id for _, ev in rec.of_type(m.Membership) if ev.change == "joined"}
    assert "auv9" not in members and set(IDS) <= members
