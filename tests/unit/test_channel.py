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


# -- when a fate is final: the lockstep driver's questions ------------------------------
def acoustic(**kw) -> sc.ChannelCfg:
    raw = {"latency_s": 0.5, "modem": "micromodem-psk1", "max_range_m": 2500.0,
           "snr": {"spreading_k": 2.0, "wind_mps": 20.0, "shipping": 1.0},
           "bernoulli": {"p": 0.05}, "burst": {"p_gb_per_s": 0.05, "p_bg_per_s": 0.3, "loss_bad": 0.7}}
    return sc.msgspec_convert_channel(raw | kw)


def test_min_delay_is_latency_plus_the_shortest_airtime_and_bounds_every_arrival():
    cfg = acoustic(mac={"kind": "tdma", "slot_s": 0.8}, half_duplex=True)
    ch = AcousticChannel(cfg, {d: [s for s in "abcd" if s != d] for d in "abcd"}, seed=3)
    assert ch.min_delay_ns == s_to_ns(0.5) + s_to_ns(cfg.modem.airtime_s(0))
    rnd = random.Random(2)
    sent, out = {}, []
    for k in range(300):
        src, t = rnd.choice("abcd"), k * S // 3
        pos = {v: (rnd.uniform(0, 1000), rnd.uniform(0, 1000), 10.0) for v in "abcd"}
        ch.submit(src, k, t, rnd.randbytes(rnd.randrange(0, 60)), pos)
        sent[(src, k)] = t
        out += ch.due(t)
    out += ch.due(10**19)
    assert len(out) > 300 and {ev.reason for _, ev in out} >= {None, "superseded", "half_duplex"}
    assert min(ev.t_ns - sent[(ev.src, ev.seq)] for _, ev in out) >= ch.min_delay_ns


@pytest.mark.parametrize("kw, lag", [
    ({}, None),                                                      # ALOHA, no arrival checks
    ({"mac": {"kind": "tdma", "slot_s": 1.0}}, "min_delay"),
    ({"collisions": "drop"}, "latency"), ({"collisions": "sinr"}, "latency"),
    ({"half_duplex": True}, 0),
    ({"mac": {"kind": "tdma", "slot_s": 1.0}, "collisions": "sinr"}, "latency"),
    ({"mac": {"kind": "tdma", "slot_s": 1.0}, "collisions": "sinr", "half_duplex": True}, 0),
])
def test_final_horizon_is_the_smallest_lag_of_the_rules_that_apply(kw, lag):
    ch = AcousticChannel(acoustic(**kw), {"b": ["a"]}, seed=1)
    known = 123 * S
    lags = {"min_delay": ch.min_delay_ns, "latency": ch.latency_ns, 0: 0}
    assert ch.final_horizon_ns(known) == (None if lag is None else known + lags[lag])


def test_each_rule_is_needed():
    """Releasing one nanosecond beyond the horizon could hand out a fate that changes."""
    hears = {"hub": ["a", "b"], "a": ["hub"], "b": ["hub"]}
    pos = {"hub": (0.0, 0.0, 0.0), "a": (300.0, 0.0, 0.0), "b": (0.0, 300.0, 0.0)}
    # half-duplex: the hub may start transmitting at `known`, while a's frame is still arriving
    ch = AcousticChannel(acoustic(half_duplex=True, bernoulli={"p": 0.0}, burst=None), hears, seed=1)
    ch.submit("a", 0, 0, b"x" * 31, pos)
    t_arr = ch.next_due_ns()
    assert ch.release(t_arr - 1) == []
    ch.submit("hub", 0, t_arr - 1, b"y" * 31, pos)
    assert [ev.reason for _, ev in ch.release(t_arr)] == ["half_duplex"]
    # collisions: b's frame sent at `known` begins at the hub latency + travel later
    ch = AcousticChannel(acoustic(collisions="drop", bernoulli={"p": 0.0}, burst=None, propagation=False),
                         hears, seed=1)
    ch.submit("a", 0, 0, b"x" * 31, pos)
    t_arr = ch.next_due_ns()
    known = t_arr - ch.latency_ns
    assert ch.final_horizon_ns(known) == t_arr and ch.final_horizon_ns(known - 1) == t_arr - 1
    assert ch.release(known - 1) == []
    ch.submit("b", 0, known - 1, b"z" * 31, pos)          # its first bit at the hub: t_arr - 1
    assert {(ev.src, ev.reason) for _, ev in ch.release(10**19) if ev.dst == "hub"} == {
        ("a", "collision"), ("b", "collision")}
    # TDMA: a frame waiting for its slot is superseded by a newer one sent before the slot
    ch = AcousticChannel(acoustic(mac={"kind": "tdma", "slot_s": 2.0}, bernoulli={"p": 0.0}, burst=None),
                         {"hub": ["a"]}, seed=1)
    ch.submit("a", 0, 1, b"x", pos)                        # a's slot: the cycle's first, at 4 s
    t_arr = ch.next_due_ns()
    assert ch.next_final_ns() == t_arr - ch.min_delay_ns > 1
    assert ch.release(t_arr - ch.min_delay_ns - 1) == []
    ch.submit("a", 1, 2 * S, b"xx", pos)                   # still before the slot: takes it
    assert [(ev.seq, ev.reason) for _, ev in ch.release(10**19)] == [(0, "superseded"), (1, None)]


@pytest.mark.parametrize("kw", [
    {}, {"mac": {"kind": "tdma", "slot_s": 0.7}}, {"collisions": "drop"}, {"half_duplex": True},
    {"mac": {"kind": "tdma", "slot_s": 0.7}, "collisions": "sinr", "half_duplex": True},
    {"collisions": "sinr", "half_duplex": True},
])
def test_released_fates_are_the_fates_decided_with_every_frame_known(kw):
    """Release as early as finality allows, between submissions (every frame before the
    next submission's t_tx is known): the same fates and times as deciding at the end,
    and some deliveries leave before their arrival time."""
    ids = [f"v{i}" for i in range(8)]
    hears = {d: [s for s in ids if s != d] for d in ids}
    rnd = random.Random(7)
    sends = sorted((k * 3 * S + rnd.randrange(3 * S), v, k) for k in range(60) for v in ids)
    pos = {v: (rnd.uniform(0, 1500), rnd.uniform(0, 1500), rnd.uniform(5, 50)) for v in ids}

    def fates(release: bool):
        ch = AcousticChannel(acoustic(**kw), hears, seed=4)
        out, early = [], 0
        for t, v, k in sends:
            if release:
                got = ch.release(t)
                early += sum(1 for _, ev in got if ev.t_ns > t)
                assert all(ev.t_ns <= (ch.final_horizon_ns(t) or 10**19) for _, ev in got)
                out += got
            out += [(None, ev) for ev in ch.submit(v, k, t, frame(v, k, t), pos)]
        out += ch.due(10**19)
        return sorted((e.src, e.dst, e.seq, e.fate, e.reason, e.t_ns, e.snr_db) for _, e in out), early

    at_end, _ = fates(False)
    released, early = fates(True)
    assert released == at_end
    assert len(at_end) == len(sends) * 7
    assert early > 100 or kw.get("half_duplex")    # half-duplex: final only at arrival
    reasons = {r for *_, r, _, _ in at_end}
    assert reasons >= {None, "bernoulli", "burst"}
    if kw.get("collisions", "none") != "none":
        assert "collision" in reasons
    if kw.get("half_duplex"):
        assert "half_duplex" in reasons
    if kw.get("mac"):
        assert "superseded" in reasons


def test_next_final_is_when_release_hands_out_the_next_delivery():
    for kw in ({}, {"half_duplex": True}, {"collisions": "drop"}, {"mac": {"kind": "tdma", "slot_s": 1.0}}):
        ch = AcousticChannel(acoustic(bernoulli={"p": 0.0}, burst=None, **kw), {"b": ["a"]}, seed=1)
        assert ch.next_final_ns() is None
        ch.submit("a", 0, 5 * S, b"x" * 31, {"a": (0.0, 0.0, 0.0), "b": (100.0, 0.0, 0.0)})
        t = ch.next_final_ns()
        if ch.final_horizon_ns(0) is None:
            assert t == 5 * S                               # final at transmit
        else:
            assert ch.release(t - 1) == []
        assert [ev.fate for _, ev in ch.release(t)] == ["delivered"]
        assert ch.next_final_ns() is None
