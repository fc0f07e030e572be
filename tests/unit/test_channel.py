"""The pure channel: topology, outage schedule, latency, Bernoulli, fates of frames."""

from __future__ import annotations

import math
import random

import pytest

from netem.channel import AcousticChannel
from shoal import scenario as sc
from shoal.clock import s_to_ns
from shoal.frame import CoordFrame, encode_frame
from shoal.rng import name_key, uniform

HEARS = {"auv1": ["auv2"], "auv2": ["auv1", "auv3"], "auv3": ["auv2"]}
S = 1_000_000_000


def frame(src, seq, t_ns):
    return encode_frame(CoordFrame(src, seq, t_ns, 1.0))


def paper_cfg(**kw) -> sc.ChannelCfg:
    return sc.ChannelCfg(latency_s=kw.get("latency_s", 5.0),
                         outage=kw.get("outage", sc.OutageCfg(period_s=10.0, down_fraction=0.75)),
                         bernoulli=sc.BernoulliCfg(p=kw.get("p", 0.0)))


def run_all(ch: AcousticChannel, n_frames: int, period_ns: int = S // 2):
    drops, deliveries = [], []
    for k in range(n_frames):
        t = k * period_ns
        deliveries += ch.due(t)
        for src in ("auv1", "auv2", "auv3"):
            drops += ch.submit(src, k, t, frame(src, k, t))
    deliveries += ch.due(10**18)
    return drops, deliveries


def test_topology_follows_hears():
    ch = AcousticChannel(paper_cfg(outage=None), HEARS, seed=1)
    assert ch.receivers_of("auv2") == ["auv1", "auv3"]
    assert ch.receivers_of("auv1") == ["auv2"] and ch.receivers_of("auv3") == ["auv2"]


def test_every_frame_receiver_pair_gets_exactly_one_fate():
    ch = AcousticChannel(paper_cfg(p=0.3), HEARS, seed=5)
    drops, deliveries = run_all(ch, 400)
    fates = [(e.src, e.dst, e.seq) for e in drops] + [(e.src, e.dst, e.seq) for _, e in deliveries]
    assert len(fates) == len(set(fates)) == 400 * 4       # 4 directed links
    assert {e.reason for e in drops} == {"outage", "bernoulli"}
    assert all(e.fate == "dropped" and e.t_rx_ns is None for e in drops)
    assert all(e.fate == "delivered" and e.reason is None for _, e in deliveries)


def test_outage_is_up_for_the_first_quarter_of_every_period():
    ch = AcousticChannel(paper_cfg(), HEARS, seed=1)
    assert ch.link_up("auv1", "auv2", 0)
    assert ch.link_up("auv1", "auv2", int(2.45 * S))
    assert not ch.link_up("auv1", "auv2", int(2.5 * S))
    assert not ch.link_up("auv1", "auv2", int(9.99 * S))
    assert ch.link_up("auv1", "auv2", 10 * S)
    drops, deliveries = run_all(ch, 2000)                 # 1000 s of 0.5 s broadcasts
    assert len(deliveries) == 2000 * 4 // 4               # exactly 25 % of the time up
    assert all(e.reason == "outage" for e in drops)
    for rx, _ in deliveries:
        assert (rx.t_tx_ns % (10 * S)) < int(2.5 * S)


def test_delivery_is_exactly_latency_later_and_carries_the_frame():
    ch = AcousticChannel(paper_cfg(outage=None), HEARS, seed=1)
    data = frame("auv2", 7, 3 * S)
    assert ch.submit("auv2", 7, 3 * S, data) == []
    assert ch.due(8 * S - 1) == []
    out = ch.due(8 * S)
    assert [(rx.vehicle_id, rx.t_ns, rx.frame) for rx, _ in out] == [
        ("auv1", 8 * S, data), ("auv3", 8 * S, data)]
    assert all(ev.t_rx_ns - ev.t_tx_ns == 5 * S for _, ev in out)
    assert all(rx.travel_s == 0.0 for rx, _ in out)          # no geometry: no propagation


def test_range_is_reported_when_geometry_is_known():
    ch = AcousticChannel(paper_cfg(outage=None, latency_s=0.0), HEARS, seed=1)
    ch.submit("auv1", 0, 0, frame("auv1", 0, 0), {"auv1": (0.0, 0.0, 0.0), "auv2": (3.0, 4.0, 12.0)})
    (rx, ev), = ch.due(S)
    assert rx.range_m == pytest.approx(13.0) and ev.range_m == pytest.approx(13.0)
    assert rx.travel_s == pytest.approx(13.0 / 1500.0)
    assert rx.t_ns == s_to_ns(13.0 / 1500.0)


def test_bernoulli_rate_within_binomial_error():
    p, n = 0.3, 20000
    ch = AcousticChannel(paper_cfg(outage=None, p=p), {"b": ["a"]}, seed=42)
    dropped = sum(len(ch.submit("a", k, k * S, b"x" * 31)) for k in range(n))
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(dropped - n * p) < 4 * sigma


def test_fates_do_not_depend_on_submission_order():
    """Counter-based draws: a live netem that sees frames reordered decides the same."""
    def fates(order):
        ch = AcousticChannel(paper_cfg(outage=None, p=0.5), HEARS, seed=9)
        out = {}
        for src, k in order:
            for ev in ch.submit(src, k, k * S, frame(src, k, k * S)):
                out[(ev.src, ev.dst, ev.seq)] = ev.reason
        return out

    order = [(src, k) for k in range(300) for src in ("auv1", "auv2", "auv3")]
    # the network may interleave senders any way it likes, but keeps each sender's order
    rnd = random.Random(1)
    queues = {src: [x for x in order if x[0] == src] for src in ("auv1", "auv2", "auv3")}
    shuffled = []
    while any(queues.values()):
        src = rnd.choice([s for s, q in queues.items() if q])
        shuffled.append(queues[src].pop(0))
    assert shuffled != order
    assert fates(order) == fates(shuffled)
    assert len(fates(order)) > 100


def test_seed_changes_the_draws():
    key = name_key("bernoulli", "a", "b")
    a = [uniform(1, key, k) for k in range(1000)]
    b = [uniform(2, key, k) for k in range(1000)]
    assert a != b
    assert all(0.0 <= x < 1.0 for x in a)
    assert abs(sum(a) / len(a) - 0.5) < 0.05
