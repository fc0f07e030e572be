"""The acoustic channel against reference numbers and classic results (ACOUSTICS.md)."""

from __future__ import annotations

import math
import random

import pytest

from netem import physics as P
from netem.channel import AcousticChannel
from netem.loss import LinkBudget
from shoal import scenario as sc
from shoal.frame import CoordFrame, encode_frame
from shoal.modems import PRESETS, tdma_slot_s

S = 1_000_000_000


def test_thorp_at_10_khz():
    assert P.thorp_db_per_km(10.0) == pytest.approx(1.19, abs=0.005)


def test_mackenzie_reference_value():
    assert P.mackenzie_mps(27.0, 35.0, 10.0) == pytest.approx(1539.1, abs=0.05)


def test_bpsk_ber_at_9_6_db():
    assert P.ber(9.6, "bpsk") == pytest.approx(1e-5, rel=0.05)


def test_ber_curves_are_ordered():
    for ebn0 in (0.0, 5.0, 10.0):
        assert P.ber(ebn0, "bpsk") < P.ber(ebn0, "bfsk")             # coherent beats non-coherent
        assert P.ber(ebn0, "bpsk") < P.ber(ebn0, "bpsk-rayleigh")     # fading costs
    assert P.per(1e-3, 32) == pytest.approx(1 - (1 - 1e-3) ** 256)


def test_fsk_frame_airtime():
    assert PRESETS["micromodem-fsk"].airtime_s(32) >= 3.2


def test_transmission_loss_and_noise_are_in_db_and_sum_powers():
    assert P.transmission_loss_db(1000.0, 10.0, 1.5) == pytest.approx(45.0 + 1.187, abs=0.01)
    n = P.noise_psd_db(10.0)
    parts = [17 - 30, 40 + 26 - 60 * math.log10(10.03), 50 + 20 - 40 * math.log10(10.4), -15 + 20]
    assert n == pytest.approx(10 * math.log10(sum(10 ** (x / 10) for x in parts)))
    assert n > max(parts)                                   # a power sum exceeds each part


def channel(raw_channel: dict, hears, seed=1) -> AcousticChannel:
    return AcousticChannel(sc.msgspec_convert_channel(raw_channel), hears, seed)


def frame(src, seq, t):
    return encode_frame(CoordFrame(src, seq, t, 1.0))


def test_delivered_delay_is_latency_plus_range_over_c_plus_airtime():
    cfg = {"latency_s": 0.3, "modem": "micromodem-fsk",
           "sound_speed": {"model": "mackenzie", "temperature_c": 27.0, "salinity_psu": 35.0}}
    ch = channel(cfg, {"b": ["a"], "c": ["a"]})
    rnd = random.Random(3)
    delivered = []
    for k in range(200):
        t = k * 10 * S
        pos = {"a": (0.0, 0.0, 10.0), "b": (rnd.uniform(10, 2000), 0.0, 10.0),
               "c": (0.0, rnd.uniform(10, 2000), 10.0)}
        ch.submit("a", k, t, frame("a", k, t), pos)
        delivered += ch.due(t + 9 * S)
    assert len(delivered) == 400
    c = P.mackenzie_mps(27.0, 35.0, 10.0)
    air = PRESETS["micromodem-fsk"].airtime_s(31)
    for rx, ev in delivered:
        expect = 0.3 + ev.range_m / c + air
        assert (ev.t_rx_ns - ev.t_tx_ns) * 1e-9 == pytest.approx(expect, abs=2e-9)
        assert rx.travel_s == pytest.approx(ev.range_m / c)


def test_too_long_and_out_of_range():
    ch = channel({"modem": "micromodem-fsk", "max_range_m": 1000.0}, {"b": ["a"]})
    assert [e.reason for e in ch.submit("a", 0, 0, b"x" * 33)] == ["too_long"]
    pos = {"a": (0.0, 0.0, 0.0), "b": (1500.0, 0.0, 0.0)}
    assert [e.reason for e in ch.submit("a", 1, 10 * S, frame("a", 1, 0), pos)] == ["out_of_range"]


def test_modem_refuses_while_on_air():
    ch = channel({"modem": "micromodem-fsk"}, {"b": ["a"]})
    assert ch.submit("a", 0, 0, frame("a", 0, 0)) == []
    assert [e.reason for e in ch.submit("a", 1, 1 * S, frame("a", 1, S))] == ["modem_busy"]
    assert ch.submit("a", 2, 4 * S, frame("a", 2, 4 * S)) == []


def test_per_link_outage_windows():
    cfg = {"outage_windows": [{"start_s": 10.0, "end_s": 20.0, "links": [["a", "b"]]}]}
    ch = channel(cfg, {"b": ["a"], "c": ["a"]})
    assert ch.link_up("a", "b", 5 * S) and not ch.link_up("a", "b", 15 * S)
    assert ch.link_up("a", "c", 15 * S) and ch.link_up("a", "b", 20 * S)


def test_periodic_outage_of_listed_links_spares_the_others():
    cfg = {"outage": {"period_s": 10.0, "down_fraction": 0.5, "links": [["a", "b"]]}}
    ch = channel(cfg, {"b": ["a"], "c": ["a"], "a": ["b"]})
    assert ch.link_up("a", "b", 4 * S) and not ch.link_up("a", "b", 6 * S)
    assert ch.link_up("a", "c", 6 * S) and ch.link_up("b", "a", 6 * S)
    pos = {v: (0.0, 0.0, 0.0) for v in "abc"}
    assert [(e.dst, e.reason) for e in ch.submit("a", 0, 6 * S, frame("a", 0, 0), pos)] == [("b", "outage")]


def test_received_level_is_source_level_less_transmission_loss():
    cfg = sc.msgspec_convert_channel({"modem": "nanomodem-v3", "snr": {"spreading_k": 1.7}})
    budget = LinkBudget(cfg.modem, cfg.snr)
    for r in (0.5, 10.0, 850.0, 3000.0):
        tl = P.transmission_loss_db(r, cfg.modem.center_khz, 1.7)
        assert budget.level_db(r) == pytest.approx(cfg.modem.source_level_db - tl, abs=1e-9)
    snr = budget.level_db(850.0) - budget.noise_db
    ebn0 = P.ebn0_db(snr, cfg.modem.bandwidth_khz * 1e3, cfg.modem.bitrate_bps)
    assert budget.per(snr, 33) == P.per(P.ber(ebn0, "bfsk"), 33)


def test_gilbert_elliott_statistics_within_binomial_error():
    p_gb, p_bg = 0.05, 0.2                    # mean bad spell 5 s, bad fraction 0.2
    cfg = {"burst": {"p_gb_per_s": p_gb, "p_bg_per_s": p_bg, "loss_good": 0.0, "loss_bad": 1.0}}
    ch = channel(cfg, {"b": ["a"]}, seed=11)
    n, dt = 40000, 1.0                        # one frame a second for 40 000 s
    lost = [bool(ch.submit("a", k, k * S, b"z")) for k in range(n)]
    frac = sum(lost) / n
    bad = p_gb / (p_gb + p_bg)
    # consecutive samples are correlated: the effective sample count is n / (1 + 2 rho/(1-rho))
    rho = math.exp(-(p_gb + p_bg) * dt)
    n_eff = n * (1 - rho) / (1 + rho)
    assert abs(frac - bad) < 4 * math.sqrt(bad * (1 - bad) / n_eff)
    spells, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            spells.append(run)
            run = 0
    mean_spell = sum(spells) / len(spells)     # in samples of 1 s; a geometric spell of mean
    expect = 1 / (1 - P.ge_stay_bad(p_gb, p_bg, dt))   # 1 / P(leave bad in one sample)
    assert mean_spell == pytest.approx(expect, rel=4 / math.sqrt(len(spells)))
    assert expect == pytest.approx(1 / p_bg, rel=0.25)   # ~ 1/r for short sampling steps


def hub(n: int) -> dict[str, list[str]]:
    return {"hub": [f"s{i}" for i in range(n)]}


def test_aloha_collides_and_tdma_does_not():
    positions = {f"s{i}": (100.0 * i, 0.0, 0.0) for i in range(5)} | {"hub": (0.0, 50.0, 0.0)}
    hears = hub(5) | {f"s{i}": [] for i in range(5)}
    reasons = {}
    for mac in ("aloha", "tdma"):
        ch = channel({"modem": "micromodem-fsk", "collisions": "drop", "mac": {"kind": mac},
                      "max_range_m": 1000.0}, hears)
        drops = []
        for k in range(40):
            t = k * 30 * S                    # everyone broadcasts at once, every 30 s
            for i in range(5):
                drops += ch.submit(f"s{i}", k, t, frame(f"s{i}", k, t), positions)
            drops += [ev for rx, ev in ch.due(t + 29 * S) if rx is None]
        drops += [ev for rx, ev in ch.due(10**19) if rx is None]
        reasons[mac] = {e.reason for e in drops}
        if mac == "tdma":
            assert drops == [] and ch.stats.delivered == 200
            assert ch.slot_ns * 1e-9 == pytest.approx(tdma_slot_s(ch.cfg))
    assert reasons["aloha"] == {"collision"}


def test_both_frames_of_a_collision_are_lost_whatever_else_is_in_flight():
    """A long frame and a short one overlap at the hub; a short frame to another
    receiver, sent later, arrives before the long one ends. Checking the short frame
    must not make the channel forget the energy the long one collided with."""
    ch = channel({"modem": "micromodem-psk1", "collisions": "drop", "propagation": False},
                 {"hub": ["a", "c"], "x": ["b"]})
    ch.submit("c", 0, 0, b"s")                            # on air 0.58 s
    ch.submit("a", 0, S // 10 * 3, b"L" * 192)            # on air 3.5 s from 0.3 s
    ch.submit("b", 0, 2 * S, b"s")                        # to x, arrives at 2.58 s
    out = ch.due(2 * S) + ch.due(3 * S) + ch.due(10 * S)
    assert [(ev.src, ev.dst, ev.reason) for _, ev in out] == [
        ("c", "hub", "collision"), ("b", "x", None), ("a", "hub", "collision")]


def test_a_superseded_frame_does_not_keep_its_sender_deaf():
    """TDMA: a long frame waiting for its slot is superseded by a short one, which takes
    the slot; the sender's modem is on air only for the short one (half-duplex)."""
    ch = channel({"modem": "micromodem-psk1", "half_duplex": True, "propagation": False,
                  "mac": {"kind": "tdma", "slot_s": 2.0}}, {"a": ["b"], "b": ["a"]})
    ch.submit("a", 0, 1, b"L" * 192)                      # waits for a's slot at 4 s; 3.5 s on air
    ch.submit("a", 1, 2 * S, b"s")                        # supersedes it: on air 4 s to 4.58 s
    ch.submit("b", 0, 3 * S, b"s")                        # b's slot at 6 s: a hears it 6 s to 6.58 s
    assert [(ev.src, ev.seq, ev.reason) for _, ev in ch.due(10**19)] == [
        ("a", 1, None), ("b", 0, None), ("a", 0, "superseded")]


def test_aloha_throughput_follows_g_exp_minus_2g():
    """Pure ALOHA with Poisson traffic from many senders: S = G e^{-2G}."""
    n_senders, air = 200, PRESETS["micromodem-fsk"].airtime_s(31)
    for G in (0.25, 0.5, 1.0):
        ch = channel({"modem": "micromodem-fsk", "collisions": "drop", "propagation": False}, hub(n_senders))
        rnd = random.Random(int(G * 100))
        t, seq, horizon = 0.0, 0, 4000 * air
        rate = G / air                        # offered frames per second, all senders
        while t < horizon:
            t += rnd.expovariate(rate)
            src = f"s{rnd.randrange(n_senders)}"
            ch.submit(src, seq, s_ns := int(t * 1e9), frame(src, seq, s_ns))
            seq += 1
        out = ch.due(10**19)
        ok = sum(1 for rx, _ in out if rx is not None)
        offered = seq - ch.stats.dropped["modem_busy"]
        G_meas = offered * air / horizon
        S_meas = ok * air / horizon
        expect = G_meas * math.exp(-2 * G_meas)
        sigma = math.sqrt(ok) * air / horizon
        assert abs(S_meas - expect) < 4 * sigma + 0.01, (G, S_meas, expect)


# Cases of the listening test below: each names the reasons its run must produce, so a
# draw that never reaches a branch (SINR, a modem, TDMA supersession) fails the test
# instead of passing it vacuously.
COMMON = {"latency_s": 0.2, "max_range_m": 2500.0, "bernoulli": {"p": 0.1},
          "burst": {"p_gb_per_s": 0.05, "p_bg_per_s": 0.3, "loss_bad": 0.7},
          "snr": {"spreading_k": 2.0, "shipping": 1.0, "wind_mps": 20.0}, "half_duplex": True,
          "outage": {"period_s": 7.0, "down_fraction": 0.2}}
MACKENZIE = {"model": "mackenzie", "temperature_c": 27.0, "salinity_psu": 35.0}
AT_TRANSMIT = {"out_of_range", "outage", "bernoulli", "burst", "modem_busy"}
LISTENING_CASES = {
    "sinr, nanomodem-v3, mackenzie": (
        11, {"modem": "nanomodem-v3", "sound_speed": MACKENZIE, "collisions": "sinr"},
        AT_TRANSMIT | {"half_duplex", "collision", "bit_errors"}),
    "bit errors at transmit, nanomodem-v3, mackenzie": (
        12, {"modem": "nanomodem-v3", "sound_speed": MACKENZIE, "collisions": "none"},
        AT_TRANSMIT | {"half_duplex", "bit_errors"}),
    "collisions drop, micromodem-psk5, constant c": (
        13, {"modem": "micromodem-psk5", "collisions": "drop"}, AT_TRANSMIT | {"half_duplex", "collision"}),
    "tdma, sinr, nanomodem-v3": (
        14, {"modem": "nanomodem-v3", "sound_speed": MACKENZIE, "collisions": "sinr",
             "mac": {"kind": "tdma", "slot_s": 0.6}},
        AT_TRANSMIT - {"modem_busy"} | {"superseded", "half_duplex", "collision", "bit_errors"}),
}


@pytest.mark.parametrize("case", LISTENING_CASES)
def test_a_fate_does_not_depend_on_who_else_listens(case):
    """The fates (and arrival times) of frames heard by many receivers at once equal those
    of the same frames when each receiver is its channel's only one: the per-receiver
    decisions share no state across receivers, whatever the loss processes in play."""
    seed, extra, expected = LISTENING_CASES[case]
    cfg = COMMON | extra
    rnd = random.Random(seed)
    ids = [f"v{i:02d}" for i in range(12)]
    everyone = {d: [s for s in ids if s != d] for d in ids}
    sends = sorted((k * 4 * S + rnd.randrange(4 * S), v, k) for k in range(40) for v in ids)
    # every vehicle drifts a little between its frames: the geometry changes frame to frame
    start = {v: (rnd.uniform(0, 3000), rnd.uniform(0, 3000), rnd.uniform(2, 150)) for v in ids}
    pos = [{v: (x + 3.0 * k, y - 2.0 * k, z) for v, (x, y, z) in start.items()} for k in range(40)]

    def decide(hears):
        ch = channel(cfg, hears, seed=seed)
        out, travel = [], {}
        for t, v, k in sends:
            out += ch.submit(v, k, t, frame(v, k, t), pos[k])
            out += [ev for _, ev in ch.due(t)]
        for rx, ev in ch.due(10**19):
            out.append(ev)
            if rx is not None:
                travel[(ev.src, ev.dst, ev.seq)] = rx.travel_s
        return {(e.src, e.dst, e.seq): (e.fate, e.reason, e.t_ns, e.t_rx_ns, e.t_start_ns, e.range_m,
                                        e.snr_db) for e in out}, travel

    many, travel = decide(everyone)
    alone: dict = {}
    for d in ids:                  # a channel per receiver: d hears everyone, nobody hears d
        fates, _ = decide({d: everyone[d]})
        assert not fates.keys() & alone.keys()
        alone |= fates
    assert len(many) == len(sends) * 11
    assert many == alone
    reasons = {fate[1] for fate in many.values()}
    assert reasons >= expected | {None}, f"{case}: not exercised: {sorted(expected - reasons)}"
    if extra.get("sound_speed") == MACKENZIE:    # the delays are Mackenzie's, not 1500 m/s
        c = [many[key][5] / t for key, t in travel.items()]
        assert min(c) > 1530.0 and max(c) < 1545.0
