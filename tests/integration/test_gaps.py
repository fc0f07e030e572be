"""Nothing lost, and proven (issue 23): every put is numbered on its key; a number that never
comes is a ``gap``, recorded with its key and range, and ``shoal analyze`` says the run is
incomplete. Two Zenoh sessions on loopback (free port, multicast off)."""

from __future__ import annotations

import threading
import time

from fleet.commands.up import free_port
from fleet.compose import compose
from shoal import messages as m
from shoal import scenario as sc
from shoal.bus import TrackedBus
from shoal.keys import Keys
from shoal.zbus import ZenohBus, ZenohSettings
from tests.integration.fleetproc import PAPER
from tests.unit.test_rerun_bridge import nav
from viz.analysis import analyze, format_report
from viz.mcap_io import McapRunWriter, read_recording

K = Keys("paper")


def wait_for(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.02)       # polling a condition another thread makes true, bounded by the deadline
    raise AssertionError(f"no {what} within {timeout_s} s")


def test_a_lost_put_is_a_recorded_gap_and_the_run_is_incomplete(tmp_path):
    port = free_port()
    pub = ZenohBus(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"]))
    sub = TrackedBus(ZenohBus(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[])))
    try:
        scn = sc.load(PAPER, ["clock.duration_s=10"])
        writer = McapRunWriter(tmp_path / "r.mcap", scenario_toml=PAPER.read_text(),
                               scenario_resolved=sc.to_builtins(scn), metadata={})
        rec = compose(scn, sub, recorder=writer).recorder
        seen = []
        sub.subscribe(K.nav("auv1"), lambda k, p: seen.append(k))      # no on_gap: nothing asked
        key = K.nav("auv1")
        wait_for(lambda: (pub.publish(key, m.encode(nav("auv1", 0, 0.0))), len(seen) > 0)[1], 10,
                 "the first nav to arrive")
        sent_before = len(seen)
        n_first = pub._publishers[key][1]       # the next number (the probes before it: theirs)
        for i in range(1, 6):
            pub.publish(key, m.encode(nav("auv1", i * 100_000_000, 0.0)))
        pub._publishers[key][1] += 7                                  # seven numbers never put: lost
        pub.publish(key, m.encode(nav("auv1", 9 * 100_000_000, 0.0)))
        wait_for(lambda: len(seen) >= sent_before + 6, 10, "the puts after the loss")
        wait_for(lambda: len(rec.gaps) >= 1, 10, "the gap")
        rec.tick(0)
        assert (rec.gap_count, rec.messages_missing) == (1, 7)
        assert rec.counters()["gaps"] == 1 and rec.counters()["messages_missing"] == 7
        rec.close()
    finally:
        sub.close()
        pub.close()
    r = read_recording(tmp_path / "r.mcap")
    gaps = [g for _, g in r.of_type(m.Gap)]
    assert [(g.key, g.first_seq, g.last_seq, g.missing) for g in gaps] == [
        (key, n_first + 5, n_first + 11, 7)]
    assert gaps[0].publisher == f"{pub.life:016x}"
    rep = analyze(r).report
    assert not rep["completeness"]["complete"] and rep["completeness"]["messages_missing"] == 7
    assert "INCOMPLETE: 7 messages never reached the recorder (1 gaps: shoal/paper/auv1/nav 7)" in \
        format_report(rep)


def test_puts_from_threads_are_numbered_without_a_gap():
    """The number and the put are one step: four threads on one key leave no hole."""
    port = free_port()
    pub = ZenohBus(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"]))
    sub = ZenohBus(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    try:
        got, gaps = [], []
        sub.subscribe("shoal/paper/t/x", lambda k, p: got.append(p), on_gap=lambda *g: gaps.append(g))
        wait_for(lambda: (pub.publish("shoal/paper/t/x", b"probe"), len(got) > 0)[1], 10, "a probe")
        threads = [threading.Thread(target=lambda: [pub.publish("shoal/paper/t/x", b"x") for _ in range(500)])
                   for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        wait_for(lambda: sum(1 for p in got if p == b"x") == 2000, 20, "2000 puts")
        assert gaps == []
    finally:
        sub.close()
        pub.close()


def reset_while_publishing(tmp_path, recovery: int):
    """auv1's nav put every 5 ms on one session; a subscriber that asks for gaps on another,
    connected through a fault proxy that resets its link after 50 puts: the times it got, the
    times of the puts it was told were missing, and how many puts went out while its link was
    down (before it reconnected)."""
    from tests.integration.faultproxy import FaultProxy

    port = free_port()
    pub = ZenohBus(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"], recovery=recovery))
    proxy = FaultProxy(port)
    sub = ZenohBus(ZenohSettings(connect=[proxy.endpoint], listen=[], recovery=recovery))
    key = K.nav("auv1")
    got: list[int] = []
    gaps: list[tuple[int, int]] = []
    try:
        sub.subscribe(K.everything, lambda k, p: got.append(m.decode(p).t_ns // 1_000_000),
                      on_gap=lambda k, life, a, b: gaps.append((a, b)))
        wait_for(lambda: (pub.publish(key, m.encode(nav("auv1", 0, 0.0))), len(got) > 0)[1], 10,
                 "the first nav to arrive")
        during, first = 0, pub._publishers[key][1]      # the number of the put at t = 1 ms
        for i in range(1, 400):
            if i == 50:
                assert proxy.reset() >= 1
            if i > 50 and proxy.connections < 2:
                during += 1                      # its link is down: this put has no route yet
            pub.publish(key, m.encode(nav("auv1", i * 1_000_000, 0.0)))
            time.sleep(0.005)                    # the publisher's rate (200 Hz), not a synchronisation
        wait_for(lambda: proxy.connections >= 2 and got and got[-1] == 399, 30, "the last put to arrive")
        # the gaps by the puts' times (the probes before t = 1 ms, all at t = 0, left out)
        told = lambda: {n - first + 1 for a, b in gaps for n in range(a, b + 1) if n >= first}  # noqa: E731
        wait_for(lambda: len({t for t in got if t >= 1} | told()) >= 399, 30,
                 "every put to be had or said missing")
    finally:
        proxy.close()
        sub.close()
        pub.close()
    return got, told(), during


def test_with_recovery_a_reset_link_loses_nothing(tmp_path):
    """Zenoh's advanced publisher keeps each key's last puts; the subscriber that asks for gaps
    asks it for the numbers it missed: every put arrives, once, in order, and no gap is said."""
    got, gaps, during = reset_while_publishing(tmp_path, recovery=1000)
    assert during > 0                            # puts went out while the link was down
    want = list(range(1, 400))
    tail = [t for t in got if t >= 1]
    assert tail == want and not gaps


def test_without_recovery_a_reset_link_is_a_gap_said_to_the_number(tmp_path):
    got, gaps, during = reset_while_publishing(tmp_path, recovery=0)
    assert during > 0
    missing = set(range(1, 400)) - set(got)
    assert missing and gaps == missing           # every put that never came, said, and no other
