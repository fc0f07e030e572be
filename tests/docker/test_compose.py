"""The compose fleet: a vehicle added at run time, a network fault, `down` mid-run.

Each test is its own compose project (network, containers, recording), driven like a
user would: `up -d`, `run --rm agent ...`, `docker network disconnect/connect`, `down`.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import time

import pytest
from composectl import Compose, wait_for
from mcap.reader import make_reader

from fleet.common import DEFAULT_RECOVERY, EXIT_LOST
from shoal import messages as m
from viz.mcap_io import read_recording

IDS = ("auv1", "auv2", "auv3")
# the one-liner, after `docker compose run --rm agent`
AUV4 = ("--id", "auv4", "--path", "helix", "--path-offset", "0,0,5", "--start", "5,-25,10",
        "--gamma0", "60", "--hears", "auv3", "--heard-by", "auv3")


_projects = itertools.count()


@pytest.fixture
def fleet():
    made: list[Compose] = []

    def make(**kw) -> Compose:
        c = Compose(f"shoal-test-{os.getpid()}-{next(_projects)}", **kw)
        c.recording.unlink(missing_ok=True)
        made.append(c)
        return c

    yield make
    for c in made:
        print(c.logs()[-6000:])            # shown by pytest when the test failed
        c.down()


def sim_time_s(c: Compose) -> float | None:
    """The latest nav time in the recording as it is being written (flushed every second)."""
    try:
        rec = read_recording(c.recording)
    except (OSError, ValueError):
        return None
    times = [n.t_ns for _, n in rec.of_type(m.Nav)]
    return max(times) * 1e-9 if times else None


def membership(rec, vid: str) -> list[tuple[float, str]]:
    return [(e.t_ns * 1e-9, e.change) for _, e in rec.of_type(m.Membership) if e.vehicle_id == vid]


def test_added_vehicle_joins_and_a_disconnected_vehicle_rejoins(fleet):
    # 1100 s: auv1, cut off from t = 150 s for 30 s of wall time, runs ahead alone (24 in γ at
    # t = 600 s in one run) and is heard again 1-17 s of wall time after the reconnect (17 s:
    # at t = 640 s in one CI run, which then ended at 800 s with |γ2 − γ3| = 0.165, not yet
    # settled): the run leaves it 300 s or more to converge again
    rtf, duration = 10.0, 1100.0
    c = fleet(rtf=rtf, opts=f"--set clock.duration_s={duration:g}")
    c("up", "-d")
    wait_for(lambda: (sim_time_s(c) or 0) >= 10, 120, "the fleet to run")

    # the documented one-liner, detached here so the test can go on
    c("run", "-d", "--rm", "agent", *AUV4)
    wait_for(lambda: "view: drawing auv4" in c.logs("view"), 60, "auv4 in the viewer")

    # cut auv1 off the fleet's network for 30 s of wall time
    wait_for(lambda: (sim_time_s(c) or 0) >= 150, 60, "t = 150 s")
    auv1 = c.container("auv1")
    subprocess.run(["docker", "network", "disconnect", c.network, auv1], check=True, timeout=60)
    cut_at = time.monotonic()
    t_cut = sim_time_s(c)
    lost = lambda: any(ch == "lost" for _, ch in membership(read_recording(c.recording), "auv1"))  # noqa: E731
    wait_for(lost, 25, "netem to record auv1 lost")
    time.sleep(max(0.0, 30.0 - (time.monotonic() - cut_at)))       # the fault lasts 30 s
    subprocess.run(["docker", "network", "connect", c.network, auv1], check=True, timeout=60)
    t_back = sim_time_s(c)

    # what auv1 put while it was cut off never came: a Gap per key of auv1's, said, exit 4
    assert c.wait_exit("record", timeout_s=(duration - t_back) / rtf + 120) == EXIT_LOST, c.logs("record")
    assert "record: data lost:" in c.logs("record")
    for s in ("netem", *IDS):
        assert c.wait_exit(s, timeout_s=60) == 0, s
    rec = read_recording(c.recording)
    assert not rec.truncated
    gaps = [g for _, g in rec.of_type(m.Gap)]
    assert gaps and all(g.key.startswith("shoal/paper/auv1/") for g in gaps), [g.key for g in gaps]
    nav_lost = sum(g.missing for g in gaps if g.key == "shoal/paper/auv1/nav")

    # netem recorded auv1 lost during the cut, then joined again after it
    events = membership(rec, "auv1")
    lost_t = [t for t, ch in events if ch == "lost"]
    joined_t = [t for t, ch in events if ch == "joined"]
    assert lost_t and t_cut - 1 <= lost_t[0] <= t_cut + 5 * rtf, (t_cut, events)
    assert any(t > lost_t[0] for t in joined_t), events

    nav: dict[str, list[m.Nav]] = {}
    for _, n in rec.of_type(m.Nav):
        nav.setdefault(n.vehicle_id, []).append(n)
    # the others carried on: every nav of auv2 and auv3, 10 Hz from 0 to the end
    for v in ("auv2", "auv3"):
        assert len(nav[v]) == int(duration * 10), v
    # auv1 went silent during the cut and is heard again after it (the times read from the
    # file while it is written trail the fleet by about a second of wall time). Of the cut the
    # file holds only what the recorder fetched from auv1's cache once it was back (--cache:
    # none by default): at most its last --cache nav before the reconnect, one run of them,
    # every 0.1 s; the rest is the gap
    t1 = [n.t_ns * 1e-9 for n in nav["auv1"]]
    during = [t for t in t1 if t_cut + 2.5 * rtf < t < t_back]
    assert len(during) <= DEFAULT_RECOVERY, (len(during), during[:3])
    assert all(abs(b - a - 0.1) < 1e-6 for a, b in zip(during, during[1:], strict=False)), during
    print(f"figures: {len(during)} nav of auv1 from the cut recovered from its cache")
    # heard again (shoal's connect retry period is at most 1 s; with Zenoh's default backoff,
    # up to 4 s, this took up to 12.7 s of wall time), then every nav to the end
    back = [t for t in t1 if t > t_back]
    assert back, f"auv1 not heard again after the reconnect at t = {t_back}"
    print(f"figures: auv1 heard again {(back[0] - t_back) / rtf:.1f} s of wall time after the reconnect")
    assert round(max(t1), 1) == duration - 0.1 and len(back) == round((duration - back[0]) * 10)
    # and what never came is what the gap on auv1's nav key counts
    assert len(t1) + nav_lost == int(duration * 10), (len(t1), nav_lost)
    # ... and converges again: final coordination errors against its neighbour, and auv4's
    last = {v: ns[-1] for v, ns in nav.items()}
    assert set(last) == {"auv1", "auv2", "auv3", "auv4"}
    assert all(n.t_ns == last["auv1"].t_ns for n in last.values())
    assert abs(last["auv1"].gamma - last["auv2"].gamma) < 0.1
    assert abs(last["auv2"].gamma - last["auv3"].gamma) < 0.1
    assert abs(last["auv4"].gamma - last["auv3"].gamma) < 0.1      # the added vehicle, with its neighbour
    print(f"figures: cut at t = {t_cut:.1f} s, back at {t_back:.1f} s; netem: auv1 {events}; final "
          f"|g1-g2| {abs(last['auv1'].gamma - last['auv2'].gamma):.4f}, |g4-g3| "
          f"{abs(last['auv4'].gamma - last['auv3'].gamma):.4f}")
    # auv4 was routed by netem: frames between auv3 and auv4 have fates
    links = {(e.src, e.dst) for _, e in rec.of_type(m.ChannelEvent)}
    assert {("auv3", "auv4"), ("auv4", "auv3")} <= links


def test_down_mid_run_loses_no_recorded_data(fleet):
    c = fleet(rtf=5.0)
    c("up", "-d")
    wait_for(lambda: (sim_time_s(c) or 0) >= 30, 120, "t = 30 s")
    t_down = sim_time_s(c)
    c("down", timeout_s=180)                     # SIGTERM, 30 s grace for the recorder
    with open(c.recording, "rb") as fh:          # a finished file: summary, statistics, indexes
        summary = make_reader(fh).get_summary()
    rec = read_recording(c.recording)
    assert summary is not None and not rec.truncated
    assert summary.statistics.message_count == rec.message_count
    for v in IDS:
        times = sorted(n.t_ns for _, n in rec.of_type(m.Nav) if n.vehicle_id == v)
        assert times[0] == 0 and times[-1] * 1e-9 >= t_down
        assert len(times) == times[-1] // 100_000_000 + 1, v          # none missing up to the last


@pytest.mark.skipif(os.geteuid() != 0, reason="making a folder owned by another uid needs root")
@pytest.mark.parametrize("owner", [0, 4321], ids=["runs-owned-by-root-0755", "runs-owned-by-another-uid"])
def test_the_recording_belongs_to_whoever_owns_runs(fleet, tmp_path, owner):
    """`docker compose up` on a clone owned by root (or anyone): the recorder still writes."""
    runs = tmp_path / "runs"
    runs.mkdir()
    os.chown(runs, owner, owner)
    os.chmod(runs, 0o755)
    c = fleet(rtf=20.0, opts="--set clock.duration_s=60", runs=runs)
    c("up", "-d")
    assert c.wait_exit("record", timeout_s=180) == 0, c.logs("record")
    st = c.recording.stat()
    assert (st.st_uid, st.st_gid) == (owner, owner)
    assert f"running as uid {owner or 1000}" in c.logs("record")
    rec = read_recording(c.recording)
    assert not rec.truncated
    for v in IDS:
        assert sum(1 for _, n in rec.of_type(m.Nav) if n.vehicle_id == v) == 600, v


def test_netem_does_not_start_a_run_without_its_recorder(fleet, tmp_path):
    c = fleet(rtf=20.0, runs=tmp_path / "runs",
              env={"SHOAL_READY_TIMEOUT_S": "10", "SHOAL_CLOCK_TIMEOUT_S": "30"})
    c("up", "-d", "netem", *IDS)                 # everything but the recorder (and the viewer)
    assert c.wait_exit("netem", timeout_s=120) == 1
    netem = c.logs("netem")
    assert "recorder did not come within 10 s" in netem and "not starting" in netem
    for v in IDS:                                # the vehicles give up too, and say why
        assert c.wait_exit(v, timeout_s=120) == 1, v
        assert "no fleet clock" in c.logs(v)
    assert not c.recording.exists()


def test_the_secure_compose_fleet_runs_across_two_networks_over_tls(fleet):
    """docker-compose.secure.yml: routers on two networks, every role a TLS client of its
    network's router under the fleet's access control; the paper converges, recorded."""
    c = fleet(rtf=25.0, opts="--set clock.duration_s=300", file="docker-compose.secure.yml")
    c("up", "-d")
    assert c.wait_exit("record", timeout_s=300 / 25 + 240) == 0, c.logs("record")
    assert c.wait_exit("netem", timeout_s=60) == 0, c.logs("netem")
    logs = c.logs("router-shore", "router-sea")
    assert logs.count("access control default deny") == 2, logs
    rec = read_recording(c.recording)
    navs = [n for _, n in rec.of_type(m.Nav)]
    assert {n.vehicle_id for n in navs} == set(IDS) and len(navs) == 3 * 3000
    last = {n.vehicle_id: n.gamma for n in navs if n.t_ns == max(x.t_ns for x in navs)}
    assert max(last.values()) - min(last.values()) < 0.01
    events = [e for _, e in rec.of_type(m.ChannelEvent)]
    assert {(e.src, e.dst) for e in events} == {("auv1", "auv2"), ("auv2", "auv1"), ("auv2", "auv3"),
                                                ("auv3", "auv2")}


def test_a_plugin_in_a_mounted_folder_runs_in_every_vehicle_container(fleet, tmp_path):
    """SHOAL_PLUGINS (default examples/plugins) is on every container's PYTHONPATH: a law named
    module:Class runs in the vehicles' containers as it does in process (netem, the recorder and
    the viewer read the scenario without building it)."""
    import sys

    from fleet.runner import run as run_sim
    from shoal import scenario as sc

    sets = ["coordination.law=shoal_saturated:SaturatedConsensus", "coordination.params.k_c=0.2",
            "clock.duration_s=300"]
    c = fleet(rtf=20.0, opts=" ".join(f"--set {s}" for s in sets), runs=tmp_path / "runs")
    c("up", "-d")
    assert c.wait_exit("record", timeout_s=300 / 20 + 240) == 0, c.logs("record")
    for v in IDS:
        assert c.wait_exit(v, timeout_s=60) == 0, c.logs(v)
    rec = read_recording(c.recording)
    assert rec.scenario["coordination"]["law"] == "shoal_saturated:SaturatedConsensus"
    sys.path.insert(0, str(c.root / "examples" / "plugins"))
    try:
        ref = tmp_path / "sim.mcap"
        run_sim(sc.load(c.root / "scenarios" / "paper.toml", sets), ref)
    finally:
        sys.path.remove(str(c.root / "examples" / "plugins"))
    last = lambda r: {n.vehicle_id: n.gamma for _, n in r.of_type(m.Nav) if n.t_ns == 299_900_000_000}  # noqa: E731
    live, sim = last(rec), last(read_recording(ref))
    assert live.keys() == sim.keys() == set(IDS)
    # the same law (paced in containers: equal unless a frame was used late, then within 1e-3)
    assert all(abs(live[v] - sim[v]) < 1e-3 for v in IDS), (live, sim)
    assert max(live.values()) - min(live.values()) < 0.1


def test_the_hosted_fleet_runs_the_scenarios_vehicles_in_one_container(fleet, tmp_path):
    """Profile "hosted": auv1-3 in one container (shoal agent --ids), each its own participant:
    netem waits for each by its own token, each publishes its own nav, announce and Stats."""
    c = fleet(rtf=20.0, opts="--set clock.duration_s=60", runs=tmp_path / "runs",
              env={"SHOAL_IDS": "auv1..auv3"})
    c("--profile", "hosted", "up", "-d", "netem", "record", "fleet")
    assert c.wait_exit("record", timeout_s=60 / 20 + 240) == 0, c.logs("record")
    assert c.wait_exit("fleet", timeout_s=60) == 0, c.logs("fleet")
    host = c.logs("fleet")
    assert "host auv1..auv3: 3 vehicles in this process" in host
    assert "3 of 3 vehicles ran, 1200-1200 steps each" in host
    rec = read_recording(c.recording)
    assert not rec.truncated
    for v in IDS:
        assert sum(1 for _, n in rec.of_type(m.Nav) if n.vehicle_id == v) == 600, v
    assert {a.vehicle_id for _, a in rec.of_type(m.Announce)} == set(IDS)
    assert {s.id for _, s in rec.of_type(m.Stats) if s.final} >= set(IDS)
