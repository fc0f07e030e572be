"""Key expressions and the in-process bus."""

from __future__ import annotations

import msgspec
import pytest

from shoal.bus import MemoryBus
from shoal.keys import Keys, check_vehicle_id, keyexpr_matches


@pytest.mark.parametrize(
    "pattern, key, ok",
    [
        ("shoal/f/**", "shoal/f/auv1/nav", True),
        ("shoal/f/**", "shoal/f", True),
        ("shoal/f/*/nav", "shoal/f/auv1/nav", True),
        ("shoal/f/*/nav", "shoal/f/auv1/acomms/tx", False),
        ("shoal/f/*/acomms/tx", "shoal/f/auv1/acomms/tx", True),
        ("shoal/f/**", "shoal/g/auv1/nav", False),
        ("shoal/**/tx", "shoal/f/auv1/acomms/tx", True),
    ],
)
def test_keyexpr_matching(pattern, key, ok):
    assert keyexpr_matches(pattern, key) is ok


def test_keys_layout_and_classification():
    k = Keys("paper")
    assert k.nav("auv1") == "shoal/paper/auv1/nav"
    assert k.tx("auv1") == "shoal/paper/auv1/acomms/tx"
    assert k.rx("auv2") == "shoal/paper/auv2/acomms/rx"
    assert k.events == "shoal/paper/netem/events"
    assert k.classify(k.nav("auv1")) == ("nav", "auv1")
    assert k.classify(k.rx("auv3")) == ("rx", "auv3")
    assert k.classify(k.events) == ("events", None)
    assert k.classify("shoal/other/auv1/nav") == ("other", None)


@pytest.mark.parametrize("bad", ["", "toolongid", "a/b", "a*", "netem", "x y"])
def test_vehicle_id_rules(bad):
    with pytest.raises(ValueError):
        check_vehicle_id(bad)


def test_memory_bus_routes_in_subscription_order_and_undeclares():
    bus = MemoryBus()
    got = []
    s1 = bus.subscribe("shoal/f/**", lambda k, p: got.append(("all", k, p)))
    bus.subscribe("shoal/f/*/nav", lambda k, p: got.append(("nav", k, p)))
    bus.publish("shoal/f/a/nav", b"1")
    bus.publish("shoal/f/netem/events", b"2")
    s1.undeclare()
    bus.publish("shoal/f/a/nav", b"3")
    assert got == [("all", "shoal/f/a/nav", b"1"), ("nav", "shoal/f/a/nav", b"1"),
                   ("all", "shoal/f/netem/events", b"2"), ("nav", "shoal/f/a/nav", b"3")]


def test_memory_bus_keeps_subscription_order_across_exact_and_wildcard_subscriptions():
    bus, got = MemoryBus(), []
    subs = [bus.subscribe(expr, lambda k, p, n=n: got.append(n)) for n, expr in enumerate(
        ["f/a/nav", "f/*/nav", "f/a/nav", "f/**", "f/b/nav", "f/a/nav"])]
    bus.publish("f/a/nav", b"")
    assert got == [0, 1, 2, 3, 5]
    got.clear()
    subs[2].undeclare()
    subs[1].undeclare()
    bus.publish("f/a/nav", b"")
    bus.publish("f/b/nav", b"")
    assert got == [0, 3, 5, 3, 4]
    later = bus.subscribe("f/b/nav", lambda k, p: got.append("later"))
    got.clear()
    bus.publish("f/b/nav", b"")
    assert got == [3, 4, "later"]
    later.undeclare()


def test_memory_bus_liveliness():
    bus = MemoryBus()
    seen = []
    t1 = bus.declare_token("shoal/f/alive/agent/a")
    bus.subscribe_liveliness("shoal/f/alive/**", lambda k, alive: seen.append((k, alive)))
    t2 = bus.declare_token("shoal/f/alive/agent/b")
    t1.undeclare()
    t2.undeclare()
    assert seen == [("shoal/f/alive/agent/a", True), ("shoal/f/alive/agent/b", True),
                    ("shoal/f/alive/agent/a", False), ("shoal/f/alive/agent/b", False)]


def test_clock_answers_that_make_no_sense_are_skipped_and_counted():
    import time
    from collections import Counter

    from shoal import messages as m
    from shoal.pacing import fetch_clock

    bus, key = MemoryBus(), "shoal/f/clock"
    week = 7 * 86_400 * 10**9
    bus.serve(key, lambda: b"\x93 not a clock")
    bus.serve(key, lambda: m.encode(m.ClockInfo(kind="paced", epoch_wall_ns=time.time_ns() + week, rtf=5.0)))
    bus.serve(key, lambda: m.encode(m.ClockInfo(kind="lockstep", t_ns=10)))            # no window
    rejected: Counter = Counter()
    assert fetch_clock(bus, key, rejected=rejected) is None
    assert rejected == {"clock_decode": 1, "clock_refused": 2}
    good = m.ClockInfo(kind="paced", epoch_wall_ns=time.time_ns(), rtf=5.0)
    bus.serve(key, lambda: m.encode(good))
    assert fetch_clock(bus, key, rejected=rejected) == good
    # an rtf beyond the paced range does not even decode as a clock
    bad_rtf = msgspec.msgpack.encode({"type": "clock/2", "kind": "paced", "epoch_wall_ns": 0, "rtf": 1e9})
    with pytest.raises(m.DecodeError):
        m.decode(bad_rtf, m.ClockInfo)
