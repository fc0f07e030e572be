"""Issue 12, parts 3-6: measured PER curves, slotted ALOHA, stop-and-wait ARQ, fragmentation,
modem energy and one-way travel-time ranging, each against its formula within stated error
(explicit seeds; sigma is the binomial standard error of the estimate)."""

from __future__ import annotations

import math
import random

import pytest

from netem.channel import AcousticChannel
from netem.link import draw_counter
from netem.loss import Link, LinkBudget
from shoal import messages as m
from shoal import scenario as sc
from shoal.frame import CoordFrame, encode_frame
from shoal.modems import MICROMODEM_PER, PRESETS

S = 1_000_000_000
END = 10**18


def channel(raw: dict, hears, seed=1) -> AcousticChannel:
    return AcousticChannel(sc.msgspec_convert_channel(raw), hears, seed)


def frame(src, seq, t):
    return encode_frame(CoordFrame(src, seq, t, 1.0))


def sigma(p: float, n: int) -> float:
    return math.sqrt(p * (1 - p) / n)


# -- measured error curves ---------------------------------------------------------------

@pytest.mark.parametrize("rate,preset", [(1, "micromodem-psk1"), (3, "micromodem-psk3"),
                                         (5, "micromodem-psk5")])
def test_curve_passes_through_the_published_points_and_is_monotone_between(rate, preset):
    md = PRESETS[preset]
    assert md.per_curve == MICROMODEM_PER[rate]
    for snr, fer in MICROMODEM_PER[rate]:
        assert md.frame_error_rate(snr) == fer
    lo, hi = md.per_curve[0][0], md.per_curve[-1][0]
    grid = [lo - 1 + (hi - lo + 2) * i / 400 for i in range(401)]
    fers = [md.frame_error_rate(x) for x in grid]
    assert all(b <= a for a, b in zip(fers, fers[1:], strict=False))       # FER falls as SNR rises
    assert fers[0] == md.per_curve[0][1] and fers[-1] == md.per_curve[-1][1]   # clamped at the ends
    # linear between two points: the midpoint is the mean
    (x0, y0), (x1, y1) = md.per_curve[0], md.per_curve[1]
    assert md.frame_error_rate((x0 + x1) / 2) == pytest.approx((y0 + y1) / 2, abs=1e-12)


def test_the_issue_figures_are_the_tables_points():
    # rate 1: 0.94 at -7.6 dB, 0.17 at -6.85, 0 at -6.0; rate 3: 0.57 at -1.59, 0.025 at 0;
    # rate 5: 0.135 at 4.44, 0 at 6.0 (the issue rounds the tables' SNRs)
    for rate, snr, fer in ((1, -7.6, 0.94), (1, -6.85, 0.17), (1, -6.0, 0.0), (3, -1.59, 0.57),
                           (3, 0.0, 0.025), (5, 4.44, 0.135), (5, 6.0, 0.0)):
        pt = min(MICROMODEM_PER[rate], key=lambda p: abs(p[0] - snr))
        assert abs(pt[0] - snr) < 0.02 and abs(pt[1] - fer) < 0.005


def test_a_packet_of_several_sub_frames_needs_them_all():
    md = PRESETS["micromodem-psk1"]            # the curve is per 64-byte frame
    fer = md.frame_error_rate(-7.0)
    assert md.curve_per(-7.0, 64) == fer
    assert md.curve_per(-7.0, 65) == pytest.approx(1 - (1 - fer) ** 2)
    assert md.curve_per(-7.0, 192) == pytest.approx(1 - (1 - fer) ** 3)


def _range_at_snr(budget: LinkBudget, snr_db: float) -> float:
    lo, hi = 1.0, 1e7
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if budget.level_db(mid) - budget.noise_db > snr_db else (lo, mid)
    return lo


@pytest.mark.parametrize("preset,snr", [("micromodem-psk1", -7.0), ("micromodem-psk3", -1.2),
                                        ("micromodem-psk5", 4.0)])
def test_monte_carlo_fates_follow_the_curve(preset, snr):
    """Frames at the range of a given SNR, through the whole channel: the drop fraction is
    the curve's FER there, within 4 sigma."""
    raw = {"modem": preset, "snr": {"per": "curve"}, "propagation": False}
    cfg = sc.msgspec_convert_channel(raw)
    budget = LinkBudget(cfg.modem, cfg.snr)
    r = _range_at_snr(budget, snr)
    ch = AcousticChannel(cfg, {"b": ["a"]}, seed=3)
    pos = {"a": (0.0, 0.0, 0.0), "b": (r, 0.0, 0.0)}
    n, lost = 4000, 0
    for k in range(n):
        evs = ch.submit("a", k, k * 100 * S, frame("a", k, k * 100 * S), pos)
        lost += sum(1 for e in evs if e.reason == "bit_errors")
    snr_seen = budget.level_db(r) - budget.noise_db
    p = cfg.modem.curve_per(snr_seen, cfg.modem.header_bytes + 31)
    assert 0.05 < p < 0.95
    assert abs(lost / n - p) < 4 * sigma(p, n), (lost / n, p)


def test_curve_is_chosen_explicitly_and_the_formula_stays_the_default():
    cfg = sc.msgspec_convert_channel({"modem": "micromodem-psk1", "snr": {}})
    formula = LinkBudget(cfg.modem, cfg.snr)
    curve = LinkBudget(cfg.modem, sc.SnrCfg(per="curve"))
    assert formula.per(-7.0, 35) != curve.per(-7.0, 35) == cfg.modem.frame_error_rate(-7.0)


# -- slotted ALOHA -----------------------------------------------------------------------

def _offered(mac: str, G: float, n_slots: int, seed: int) -> tuple[float, float, int]:
    """Poisson frames from 300 senders to one hub; returns (G, S) measured per slot time."""
    n_senders = 300
    raw = {"modem": "micromodem-fsk", "collisions": "drop", "propagation": False,
           "mac": {"kind": mac, "guard_s": 0.1}}
    ch = channel(raw, {"hub": [f"s{i}" for i in range(n_senders)]}, seed=seed)
    slot = PRESETS["micromodem-fsk"].airtime_s(31) + 0.1
    rnd = random.Random(seed)
    t, seq, horizon, ok = 0.0, 0, n_slots * slot, 0
    while True:
        t += rnd.expovariate(G / slot)
        if t >= horizon:
            break
        src = f"s{rnd.randrange(n_senders)}"
        ch.submit(src, seq, s := int(t * 1e9), frame(src, seq, s))
        seq += 1
        if seq % 50 == 0:              # take what is final (and let the channel forget the past)
            ok += sum(1 for rx, _ in ch.release(s) if rx is not None)
    ok += sum(1 for rx, _ in ch.due(END) if rx is not None)
    on_air = seq - ch.stats.dropped["modem_busy"] - ch.stats.dropped["superseded"]
    return on_air / n_slots, ok / n_slots, n_slots


def test_slotted_aloha_throughput_is_g_exp_minus_g():
    """S = G e^{-G}: peak 1/e = 0.368 at G = 1 (pure ALOHA, the contrast: G e^{-2G}, 0.135)."""
    got = {}
    for G in (0.25, 0.5, 1.0, 2.0):
        g, s_meas, n = _offered("slotted-aloha", G, 8000, seed=int(G * 100))
        expect = g * math.exp(-g)
        assert abs(s_meas - expect) < 4 * sigma(expect, n), (G, g, s_meas, expect)
        got[G] = s_meas
    assert got[1.0] > got[0.5] and got[1.0] > got[2.0]
    assert abs(got[1.0] - 1 / math.e) < 0.03
    g, s_pure, n = _offered("aloha", 1.0, 8000, seed=7)
    # pure ALOHA's vulnerable period is two airtimes; the slot here is airtime + guard
    air = PRESETS["micromodem-fsk"].airtime_s(31)
    g_air = g * air / (air + 0.1)
    assert abs(s_pure * air / (air + 0.1) - g_air * math.exp(-2 * g_air)) < 4 * sigma(0.14, n)
    assert s_pure < got[1.0] - 0.15


def test_slotted_aloha_starts_on_slot_boundaries():
    ch = channel({"modem": "micromodem-fsk", "mac": {"kind": "slotted-aloha", "slot_s": 5.0}}, {"b": ["a"]})
    ch.submit("a", 0, int(1.3 * S), frame("a", 0, 0))
    ch.submit("a", 1, int(11.0 * S), frame("a", 1, 0))
    starts = [ev.t_start_ns for rx, ev in ch.due(END)]
    assert starts == [5 * S, 15 * S]


# -- stop-and-wait ARQ -------------------------------------------------------------------

def _arq_run(p: float, retries: int, n: int, seed: int, receivers=("b",), **extra):
    raw = {"bernoulli": {"p": p}, "latency_s": 0.1, "propagation": False,
           "arq": {"retries": retries}, **extra}
    hears = {r: ["a"] for r in receivers}
    ch = channel(raw, hears, seed=seed)
    out = []
    for k in range(n):
        t = k * 60 * S
        out += [(None, e) for e in ch.submit("a", k, t, frame("a", k, t))]
        out += ch.due(t)
    out += ch.due(END)
    return ch, out


def test_arq_delivers_with_one_minus_p_to_the_n_plus_one():
    """Bernoulli loss p on every frame, acks included: a receiver misses a frame only if
    all N + 1 transmissions are lost; the sender hears an ack within its N + 1 tries with
    1 - q^(N+1), q = 1 - (1 - p)^2 the loss of a round trip; it makes sum q^i tries on average."""
    p, N, n = 0.4, 2, 5000
    ch, out = _arq_run(p, N, n, seed=11)
    got = {rx.seq for rx, _ in out if rx is not None}
    expect = 1 - p ** (N + 1)
    assert abs(len(got) / n - expect) < 4 * sigma(expect, n)
    outcomes = [o for _, o in out if isinstance(o, m.ArqOutcome)]
    assert len(outcomes) == n and {o.outcome for o in outcomes} == {"acked", "failed"}
    q = 1 - (1 - p) ** 2
    acked = sum(o.outcome == "acked" for o in outcomes) / n
    assert abs(acked - (1 - q ** (N + 1))) < 4 * sigma(1 - q ** (N + 1), n)
    assert all(o.attempts == N + 1 for o in outcomes if o.outcome == "failed")
    # every transmission has its fate, and there are as many as the outcomes say
    data = [e for _, e in out if isinstance(e, m.ChannelEvent) and not e.ack]
    assert len(data) == sum(o.attempts for o in outcomes) == ch.stats.transmissions
    assert len({(e.seq, e.attempt) for e in data}) == len(data)
    mean_attempts = sum(o.attempts for o in outcomes) / n
    expect_attempts = sum(q ** i for i in range(N + 1))
    sd = math.sqrt(sum((i + 1) ** 2 * q ** i * (1 - q) for i in range(N)) + (N + 1) ** 2 * q ** N
                   - expect_attempts ** 2)
    assert abs(mean_attempts - expect_attempts) < 4 * sd / math.sqrt(n)
    # every ack has its fate too: one per copy the receiver got intact (duplicates included)
    acks = [e for _, e in out if isinstance(e, m.ChannelEvent) and e.ack]
    intact = [e for e in data if e.fate == "delivered" or e.reason == "duplicate"]
    assert len(acks) == len(intact) and all((a.src, a.dst) == ("b", "a") for a in acks)
    # an acked frame's first transmissions draw as without ARQ: the same first fates
    plain = channel({"bernoulli": {"p": p}, "latency_s": 0.1, "propagation": False}, {"b": ["a"]}, seed=11)
    first = [e.fate for e in data if e.attempt == 0]
    plain_fates = []
    for k in range(n):
        plain_fates += [e.fate for e in plain.submit("a", k, k * 60 * S, frame("a", k, 0))]
    plain_fates += [e.fate for _, e in plain.due(END)]
    assert sorted(first) == sorted(plain_fates)


def test_arq_broadcast_waits_for_every_receiver_and_their_acks_do_not_collide():
    ch, out = _arq_run(0.0, 3, 50, seed=2, receivers=("b", "c", "d"), collisions="drop",
                       modem="micromodem-fsk")
    outcomes = [o for _, o in out if isinstance(o, m.ArqOutcome)]
    assert len(outcomes) == 150 and all(o.outcome == "acked" and o.attempts == 1 for o in outcomes)
    acks = [e for _, e in out if isinstance(e, m.ChannelEvent) and e.ack]
    assert len(acks) == 150 and all(e.fate == "delivered" for e in acks)


def test_a_newer_frame_abandons_the_older_message():
    raw = {"bernoulli": {"p": 1.0}, "latency_s": 0.1, "propagation": False, "arq": {"retries": 5}}
    ch = channel(raw, {"b": ["a"]})
    ch.submit("a", 0, 0, frame("a", 0, 0))
    ch.due(int(0.5 * S))                         # a repetition or two
    evs = ch.submit("a", 1, int(0.5 * S), frame("a", 1, 0))
    assert [(o.seq, o.outcome) for o in evs if isinstance(o, m.ArqOutcome)] == [(0, "abandoned")]


def test_ack_draws_have_streams_of_their_own():
    a, b = Link(5, "b", "a", prefix="ack_"), Link(5, "b", "a")
    assert (a.bernoulli, a.burst, a.bit_errors) != (b.bernoulli, b.burst, b.bit_errors)
    assert draw_counter(7, 0, 0) == 7 and draw_counter(7, 1, 0) != draw_counter(7, 0, 1)


# -- fragmentation -----------------------------------------------------------------------

def test_fragmented_message_arrives_with_one_minus_p_to_the_k():
    p, n = 0.2, 3000
    md = PRESETS["micromodem-fsk"]
    payload = bytes(range(80))                   # 32 + 32 + 16 bytes: k = 3
    k = -(-len(payload) // md.max_frame_bytes)
    ch = channel({"modem": "micromodem-fsk", "bernoulli": {"p": p}, "propagation": False, "fragment": True},
                 {"b": ["a"]}, seed=4)
    out = []
    for i in range(n):
        out += [(None, e) for e in ch.submit("a", i, i * 60 * S, payload)]
        out += ch.due(i * 60 * S)
    out += ch.due(END)
    rxs = [rx for rx, _ in out if rx is not None]
    assert all(rx.frame == payload for rx in rxs)
    expect = (1 - p) ** k
    assert abs(len(rxs) / n - expect) < 4 * sigma(expect, n)
    fates = [e for _, e in out if isinstance(e, m.ChannelEvent)]
    assert len(fates) == n * k and {e.fragment for e in fates} == {0, 1, 2}
    assert all(e.fragments == 3 for e in fates)
    # back to back: fragment i + 1 starts when fragment i leaves the modem
    first = sorted((e.fragment, e.t_start_ns, e.airtime_s) for e in fates if e.seq == 0)
    assert first[1][1] == first[0][1] + round(first[0][2] * 1e9)
    # off (the default), the payload is too long
    plain = channel({"modem": "micromodem-fsk"}, {"b": ["a"]})
    assert [e.reason for e in plain.submit("a", 0, 0, payload)] == ["too_long"]


def test_fragments_with_arq_each_get_their_retries():
    p, N, n = 0.4, 1, 2000
    md = PRESETS["micromodem-fsk"]
    payload = bytes(2 * md.max_frame_bytes)      # k = 2
    ch = channel({"modem": "micromodem-fsk", "bernoulli": {"p": p}, "propagation": False, "fragment": True,
                  "arq": {"retries": N}}, {"b": ["a"]}, seed=6)
    out = []
    for i in range(n):
        out += [(None, e) for e in ch.submit("a", i, i * 300 * S, payload)]
        out += ch.due(i * 300 * S)
    out += ch.due(END)
    got = sum(1 for rx, _ in out if rx is not None)
    expect = (1 - p ** (N + 1)) ** 2
    assert abs(got / n - expect) < 4 * sigma(expect, n)
    outcomes = [o for _, o in out if isinstance(o, m.ArqOutcome)]
    assert len(outcomes) == 2 * n and {o.fragment for o in outcomes} == {0, 1}


# -- energy ------------------------------------------------------------------------------

def test_energy_by_hand():
    """Micromodem FSK: 50 W on air, 0.158 W receiving or listening. a sends at 0 s and 20 s,
    b at 10 s; each frame is on air 0.5 + 8 x 33 / 80 = 3.8 s; over 60 s."""
    ch = channel({"modem": "micromodem-fsk", "propagation": False}, {"a": ["b"], "b": ["a"]})
    for src, seq, t in (("a", 0, 0), ("b", 0, 10 * S), ("a", 1, 20 * S)):
        ch.submit(src, seq, t, frame(src, seq, t))
    ch.due(END)
    e = ch.energy_j(60 * S)
    assert e["a"] == pytest.approx(50 * 7.6 + 0.158 * 3.8 + 0.158 * (60 - 11.4), rel=1e-9)   # 388.279
    assert e["b"] == pytest.approx(50 * 3.8 + 0.158 * 7.6 + 0.158 * (60 - 11.4), rel=1e-9)   # 199.679
    assert PRESETS["micromodem-psk1"].sleep_w == 0.0058


def test_superseded_frames_cost_nothing():
    ch = channel({"modem": "micromodem-fsk", "propagation": False, "mac": {"kind": "slotted-aloha",
                  "slot_s": 10.0}}, {"b": ["a"]})
    ch.submit("a", 0, 1 * S, frame("a", 0, 0))
    ch.submit("a", 1, 2 * S, frame("a", 1, 0))       # takes the older one's slot
    ch.due(END)
    e = ch.energy_j(20 * S)
    assert e["a"] == pytest.approx(50 * 3.8 + 0.158 * (20 - 3.8), rel=1e-9)


# -- ranging -----------------------------------------------------------------------------

def test_owtt_range_error_is_range_times_the_speed_ratio_less_one():
    c_true, c_assumed = 1520.0, 1500.0
    ch = channel({"sound_speed": {"model": "constant", "c_mps": c_true},
                  "ranging": {"assumed_c_mps": c_assumed}}, {"b": ["a"]})
    for k, r in enumerate((10.0, 500.0, 3000.0)):
        ch.submit("a", k, k * 10 * S, frame("a", k, 0), {"a": (0.0, 0.0, 0.0), "b": (0.0, r, 0.0)})
    out = ch.due(END)
    assert len(out) == 3
    for rx, ev in out:
        assert rx.owtt_range_m == ev.owtt_range_m
        assert rx.owtt_range_m - rx.range_m == pytest.approx(rx.range_m * (c_assumed / c_true - 1), rel=1e-9)
    plain = channel({}, {"b": ["a"]})
    plain.submit("a", 0, 0, frame("a", 0, 0), {"a": (0.0, 0.0, 0.0), "b": (0.0, 9.0, 0.0)})
    assert all(rx.owtt_range_m is None for rx, _ in plain.due(END))


# -- bad input ---------------------------------------------------------------------------

@pytest.mark.parametrize("raw,key", [
    ({"arq": {"retries": -1}}, "channel.arq.retries"),
    ({"arq": {"timeout_s": 0}}, "channel.arq.timeout_s"),
    ({"mac": {"kind": "slotted"}}, "channel.mac.kind"),
    ({"mac": {"kind": "slotted-aloha", "guard_s": 0.0}}, "channel.mac.slot_s"),
    ({"snr": {"per": "curve"}, "modem": "micromodem-fsk"}, "channel.snr.per"),
    ({"modem_params": {"per_curve": [[0.0, 0.5], [-1.0, 0.1]]}}, "channel.modem_params.per_curve"),
    ({"modem_params": {"per_curve": [[0.0, 1.5]]}}, "channel.modem_params.per_curve"),
    ({"modem_params": {"tx_w": -1.0}}, "channel.modem_params.tx_w"),
    ({"ranging": {"assumed_c_mps": 100.0}}, "channel.ranging.assumed_c_mps"),
    ({"fragment": "yes"}, "channel.fragment"),
])
def test_bad_values_name_their_key(raw, key):
    with pytest.raises(sc.ScenarioError) as exc:
        sc.msgspec_convert_channel(raw)
    assert str(exc.value).startswith(key), str(exc.value)


# -- the same fates whenever the channel is asked -------------------------------------------

LINK_CFG = {"modem": "micromodem-fsk", "latency_s": 0.3, "bernoulli": {"p": 0.25}, "collisions": "drop",
            "half_duplex": True, "fragment": True, "arq": {"retries": 2},
            "burst": {"p_gb_per_s": 0.05, "p_bg_per_s": 0.3, "loss_bad": 0.8}}
LINK_HEARS = {"a": ["b", "c"], "b": ["a", "c"], "c": ["a", "b"]}


def _traffic(seed: int):
    rnd = random.Random(seed)
    t, out = 0, []
    for seq in range(150):
        t += int(rnd.uniform(0.0, 30.0) * S)
        src = rnd.choice("abc")
        out.append((t, src, seq, bytes(rnd.randrange(1, 80))))
    return out


def _positions():
    return {"a": (0.0, 0.0, 5.0), "b": (800.0, 0.0, 10.0), "c": (0.0, 1200.0, 20.0)}


def _record(items, acc):
    for rx, ev in items:
        if isinstance(ev, m.ChannelEvent):
            acc.append(("ev", ev.src, ev.dst, ev.seq, ev.fate, ev.reason, ev.t_ns, ev.ack, ev.attempt,
                        ev.fragment))
        elif isinstance(ev, m.ArqOutcome):
            acc.append(("arq", ev.src, ev.dst, ev.seq, ev.outcome, ev.attempts, ev.t_ns, ev.fragment))
        if rx is not None:
            acc.append(("rx", rx.vehicle_id, rx.src, rx.seq, rx.t_ns, rx.frame))


@pytest.mark.parametrize("mac", ["aloha", "slotted-aloha", "tdma"])
def test_link_layer_fates_do_not_depend_on_when_the_channel_is_asked(mac):
    """All at the end, after every frame, or as a live netem does (ticking at ``next_final_ns``):
    the same fates, outcomes and deliveries, and every delivery handed out before its arrival."""
    cfg = {**LINK_CFG, "mac": {"kind": mac, "guard_s": 2.0}}
    traffic, pos = _traffic(5), _positions()
    runs = []
    for how in ("end", "each", "live"):
        ch, acc = channel(cfg, LINK_HEARS, seed=9), []
        for t, src, seq, payload in traffic:
            if how == "live":                    # tick wherever the channel says until this frame
                while (nxt := ch.next_final_ns()) is not None and nxt <= t:
                    got = ch.release(nxt)
                    assert all(rx.t_ns >= nxt for rx, _ in got if rx is not None)
                    _record(got, acc)
            _record([(None, e) for e in ch.submit(src, seq, t, payload, pos)], acc)
            if how == "each":
                _record(ch.release(t), acc)
        _record(ch.due(END), acc)
        runs.append(sorted(acc, key=repr))
    assert runs[0] == runs[1] == runs[2]
    kinds = {(x[0], x[4]) for x in runs[0] if x[0] != "rx"}
    assert {("ev", "delivered"), ("ev", "dropped"), ("arq", "acked")} <= kinds
    assert any(x[0] == "ev" and x[7] for x in runs[0]) and any(x[0] == "ev" and x[9] for x in runs[0])
