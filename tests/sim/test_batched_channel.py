"""The batched engine (``fleet.batched``) on the real channel's features: each run of a batch
gives the trace its scalar run gives (``fleet.trace.collect``), fate for fate, as
tests/sim/test_batched.py holds it for the paper's abstractions. Every test asserts that its
runs both delivered frames and lost them to the feature under test, so it can fail."""

from __future__ import annotations

from collections import Counter

import pytest

from fleet.batched import run_batch, unsupported
from fleet.trace import collect
from shoal import scenario as sc
from tests.conftest import ROOT
from tests.sim.test_batched import DEFAULT, assert_same

pytestmark = pytest.mark.slow          # runs of both engines: `make check` leaves it out

# the paper's fleet without its outages, a short run, a law that reads the stamps
BASE = ["clock.duration_s=120", "channel.outage.down_fraction=0", "channel.latency_s=0.5",
        "coordination.law=stamped"]


def _same_as_scalar(scns) -> list[Counter]:
    """Run ``scns`` as one batch; each trace equals its scalar run's. The reasons of each run."""
    assert all(unsupported(s) is None for s in scns), [unsupported(s) for s in scns]
    out = []
    for scn, batched in zip(scns, run_batch(scns, kernel=DEFAULT), strict=True):
        scalar = collect(scn)
        assert_same(scalar, batched, exact=DEFAULT == "numba")
        assert batched.tx_t_ns == scalar.tx_t_ns
        out.append(Counter(f[6] for f in scalar.fates))
    return out


def test_modems_with_time_on_air_run_batched_as_the_scalar_engine_runs_them(paper_raw):
    """Airtime: a frame arrives at latency + propagation + airtime, a modem still on air
    refuses the next frame (``modem_busy``), a frame longer than the modem's is ``too_long``."""
    scns = [
        # 3.8 s on air, broadcasts every 3-5 s: some refused
        sc.from_raw(paper_raw, [*BASE, 'channel.modem="micromodem-fsk"', "coordination.broadcast_period_s=3",
                                "coordination.broadcast_jitter_s=2.0", "channel.propagation=true",
                                "seed=3"]),
        # 1.04 s on air with Bernoulli losses
        sc.from_raw(paper_raw, [*BASE, 'channel.modem="micromodem-psk1"', "coordination.broadcast_period_s=1",
                                "coordination.broadcast_jitter_s=0.5", "channel.bernoulli.p=0.1", "seed=5"]),
        sc.from_raw(paper_raw, [*BASE, "channel.modem_params.max_frame_bytes=20"]),
    ]
    fsk, psk, short = _same_as_scalar(scns)
    assert fsk[None] and fsk["modem_busy"] and psk[None] and psk["modem_busy"] and psk["bernoulli"]
    assert set(short) == {"too_long"}
    # and the airtime is in the arrival: 0.5 s latency + 3.8 s on air + the travel
    [tr] = run_batch(scns[:1], kernel=DEFAULT)
    delays = [f[7] - f[4] for f in tr.fates if f[5] == "delivered"]
    assert min(delays) > 4.3e9 and max(delays) < 4.4e9


def test_the_snr_chain_and_measured_per_curves_run_batched_as_the_scalar_engine_runs_them(paper_raw):
    """The SNR -> BER -> PER chain (``netem.loss.LinkBudget``), by the formula (non-coherent
    FSK) and by a modem's measured PER curve, beside Bernoulli and Gilbert-Elliott losses
    and a range gate, at source levels low enough for the ranges of the paper's fleet
    (5-20 m) to lose some frames to bit errors and deliver others."""
    fsk = [*BASE, 'channel.modem="micromodem-fsk"', "coordination.broadcast_period_s=4.0",
           "coordination.broadcast_jitter_s=2.0", "channel.snr={}", "channel.propagation=true", "seed=3"]
    curve = [*BASE, 'channel.modem="micromodem-psk1"', "coordination.broadcast_period_s=1.0",
             "coordination.broadcast_jitter_s=0.5", 'channel.snr={per="curve"}', "channel.bernoulli.p=0.1",
             "seed=5"]
    scns = [
        sc.from_raw(paper_raw, [*fsk, "channel.modem_params.source_level_db=62"]),
        sc.from_raw(paper_raw, [*curve, "channel.modem_params.source_level_db=63"]),
        sc.from_raw(paper_raw, [*BASE, 'channel.modem="nanomodem-v3"', "channel.max_range_m=25",
                                "channel.snr={spreading_k=2.0, wind_mps=3.0}",
                                "channel.modem_params.source_level_db=103",
                                "channel.burst={p_gb_per_s=0.2, p_bg_per_s=0.5, loss_good=0.05}", "seed=2"]),
    ]
    reasons = _same_as_scalar(scns)
    for r in reasons[:2]:
        assert r[None] and r["bit_errors"], r
    assert reasons[1]["bernoulli"] and reasons[2]["burst"] and reasons[2][None]


def test_sound_speed_profiles_run_batched_as_the_scalar_engine_runs_them(paper_raw):
    """Propagation at the sound speed of the depth (Mackenzie, TEOS-10: at the mean of the two
    vehicles' depths, memoised to 0.1 m as ``AcousticChannel._speed`` does), with the SNR chain
    and a range gate beside it: every arrival time as the scalar engine makes it, and not the
    constant sound speed's."""
    pytest.importorskip("gsw")
    mackenzie = 'channel.sound_speed={model="mackenzie", temperature_c=10.0, salinity_psu=35.0}'
    teos10 = 'channel.sound_speed={model="teos10", temperature_c=4.0, salinity_psu=34.0, latitude_deg=40.0}'
    fsk = ['channel.modem="micromodem-fsk"', "channel.snr={}", "channel.modem_params.source_level_db=62",
           "coordination.broadcast_period_s=4.0"]
    scns = [sc.from_raw(paper_raw, [*BASE, "channel.propagation=true", mackenzie, "channel.max_range_m=6",
                                    "seed=2"]),
            sc.from_raw(paper_raw, [*BASE, "channel.propagation=true", teos10, *fsk])]
    r_mackenzie, r_teos10 = _same_as_scalar(scns)
    assert r_mackenzie[None] and r_mackenzie["out_of_range"] and r_teos10[None] and r_teos10["bit_errors"]
    # the profile is in the arrival times: they differ from those at the constant 1500 m/s
    constant = sc.from_raw(paper_raw, [*BASE, "channel.propagation=true", "channel.max_range_m=6", "seed=2"])
    [with_c, with_profile] = run_batch([constant, scns[0]], kernel=DEFAULT)
    rx_c, rx_profile = ({f[1:4]: f[7] for f in tr.fates if f[5] == "delivered"}
                        for tr in (with_c, with_profile))
    common = rx_c.keys() & rx_profile.keys()
    assert len(common) > 500 and all(rx_c[k] != rx_profile[k] for k in common)


SHALLOW = ROOT / "scenarios" / "shallow-bellhop.toml"
COARSE = ["ocean.table.depth_step_m=10", "ocean.table.range_step_m=50"]     # a table built in ~2 s


def test_bellhop_tables_run_batched_as_the_scalar_engine_runs_them(tmp_path, monkeypatch):
    """``channel.propagation = "bellhop"``: the delay, the in-window loss and the late arrivals'
    interference from the same table the scalar channel looks up (``netem.bellhop``), beside
    a straight-line run; a table shorter than auv2-auv3's 3 km puts that link out of range."""
    pytest.importorskip("pelagic")
    monkeypatch.setenv("SHOAL_CACHE_DIR", str(tmp_path / "cache"))
    scns = [sc.load(SHALLOW, ["clock.duration_s=200", *COARSE, "ocean.table.max_range_m=3500"]),
            sc.load(SHALLOW, ["clock.duration_s=200", *COARSE, "ocean.table.max_range_m=2000", "seed=4"]),
            sc.load(SHALLOW, ["clock.duration_s=200", "channel.propagation=true",
                              "channel.modem_params.source_level_db=150"])]
    full, short, straight = _same_as_scalar(scns)
    assert full[None] and full["bit_errors"] and "out_of_range" not in full
    assert short[None] and short["bit_errors"] and short["out_of_range"]
    assert straight[None] and straight["bit_errors"]


# -- the MAC and half-duplex: fates decided at arrival ----------------------------------------
ACOUSTIC = ROOT / "scenarios" / "acoustic.toml"
ACOUSTIC_ALOHA = ROOT / "scenarios" / "acoustic-aloha.toml"
PSK1 = 'channel.modem="micromodem-psk1"'           # 1.04 s on air


def every(period_s: float, jitter_s: float) -> list[str]:
    return [f"coordination.broadcast_period_s={period_s}", f"coordination.broadcast_jitter_s={jitter_s}"]


def test_half_duplex_modems_run_batched_as_the_scalar_engine_runs_them(paper_raw):
    """A reception that overlaps its receiver's own transmission is lost at its arrival
    (``half_duplex``), released once every frame that could overlap it is in: with ALOHA (the
    acoustic fleet without collisions: Mackenzie, the SNR chain, bursts) and on the paper's
    fleet with propagation."""
    scns = [sc.load(ACOUSTIC_ALOHA, ['channel.collisions="none"', "clock.duration_s=300"]),
            sc.from_raw(paper_raw, [*BASE, "channel.half_duplex=true", PSK1, *every(1.1, 1.0),
                                    "channel.propagation=true", "seed=8"])]
    for r in _same_as_scalar(scns):
        assert r[None] and r["half_duplex"], r


def test_tdma_runs_batched_as_the_scalar_engine_runs_it(paper_raw):
    """TDMA (``netem.mac``): a frame waits for its sender's slot once the modem is free (outages
    and bursts at the slot's start), one still waiting when a newer one comes is
    ``superseded`` (reported at its would-be arrival). The acoustic scenario without
    collisions (half-duplex beside it), without half-duplex at a faster broadcast, and the
    paper's fleet at 1-2 s broadcasts."""
    scns = [sc.load(ACOUSTIC, ['channel.collisions="none"', "clock.duration_s=300"]),
            sc.load(ACOUSTIC, ['channel.collisions="none"', "clock.duration_s=300",
                               "channel.half_duplex=false", *every(5.0, 3.0)]),
            sc.from_raw(paper_raw, [*BASE, 'channel.mac={kind="tdma", guard_s=0.1, max_range_m=50.0}', PSK1,
                                    *every(1.0, 1.0), "channel.bernoulli.p=0.2"])]
    acoustic, faster, paper = _same_as_scalar(scns)
    assert acoustic[None] and acoustic["burst"]
    for r in (faster, paper):
        assert r[None] and r["superseded"], r


def test_slotted_aloha_runs_batched_as_the_scalar_engine_runs_it(paper_raw):
    """Slotted ALOHA: a frame goes on air at the next slot boundary (the slot a frame's airtime
    + guard, or ``mac.slot_s``), one still waiting is superseded, a modem on air refuses."""
    scns = [sc.from_raw(paper_raw, [*BASE, 'channel.mac={kind="slotted-aloha", guard_s=0.2}', PSK1,
                                    *every(1.3, 1.0), "channel.half_duplex=true", "seed=5"]),
            sc.from_raw(paper_raw, [*BASE, 'channel.mac={kind="slotted-aloha", slot_s=0.7}',
                                    *every(0.5, 0.4), "seed=6"])]
    modem, ideal = _same_as_scalar(scns)
    assert modem[None] and modem["superseded"] and modem["modem_busy"] and modem["half_duplex"]
    assert ideal[None] and ideal["superseded"]


# -- collisions: fates that depend on the other frames on the air ------------------------------
DROP, SINR = 'channel.collisions="drop"', 'channel.collisions="sinr"'
SLOTTED = 'channel.mac={kind="slotted-aloha"}'
def test_collisions_run_batched_as_the_scalar_engine_runs_them(paper_raw):
    """``channel.collisions = "drop"``: a reception overlapped at its receiver by another
    sender's signal is lost (``collision``), also a signal lost at transmit (it still
    radiates), not a superseded one (it never radiated), not one from beyond
    ``interference_range_m``; with ALOHA, slotted ALOHA and half-duplex beside it."""
    scns = [sc.load(ACOUSTIC_ALOHA, ["clock.duration_s=300", "channel.half_duplex=false",
                                     DROP, "seed=3"]),
            sc.from_raw(paper_raw, [*BASE, DROP, PSK1, *every(1.5, 1.5),
                                    "channel.propagation=true", "channel.bernoulli.p=0.2"]),
            sc.from_raw(paper_raw, [*BASE, DROP, "channel.interference_range_m=6", PSK1,
                                    *every(1.5, 1.5), SLOTTED])]
    acoustic, paper, slotted = _same_as_scalar(scns)
    for r in (acoustic, paper, slotted):
        assert r[None] and r["collision"], r
    assert paper["bernoulli"] and slotted["superseded"]
    # the range gate let some overlaps through: fewer collisions than without it
    [ungated] = _same_as_scalar([sc.from_raw(paper_raw, [*BASE, DROP, PSK1,
                                                         *every(1.5, 1.5), SLOTTED])])
    assert ungated["collision"] > slotted["collision"]
    # a frame superseded in its slot by a newer one from a little farther, beyond the
    # interference range: only the superseded one (which never radiates) would have collided
    [edge] = _same_as_scalar([sc.from_raw(paper_raw, [*BASE, DROP, PSK1, *every(0.3, 1.0),
                                                      "clock.duration_s=150",
                                                      'channel.mac={kind="slotted-aloha", slot_s=2.0}',
                                                      "channel.interference_range_m=4.89", "seed=1"])])
    assert edge[None] and edge["collision"] and edge["superseded"]


def test_sinr_collisions_run_batched_as_the_scalar_engine_runs_them(paper_raw):
    """``channel.collisions = "sinr"``: the interferers' received power (summed in the order
    they arrived, as ``Interference.fate`` sums it) joins the noise of the bit-error draw,
    decided at arrival: ``collision`` with interferers, ``bit_errors`` without."""
    scns = [sc.from_raw(paper_raw, [*BASE, SINR, "channel.snr={}", 'channel.modem="micromodem-fsk"',
                                    "channel.modem_params.source_level_db=64", *every(4, 3),
                                    "channel.bernoulli.p=0.1", "seed=11"]),
            sc.load(SHALLOW, [SINR, "channel.half_duplex=true", *every(2.0, 3.0),
                              "clock.duration_s=300", *COARSE, "ocean.table.max_range_m=3500"])]
    fsk, bellhop = _same_as_scalar(scns)
    assert fsk[None] and fsk["collision"] and fsk["bit_errors"] and fsk["bernoulli"]
    assert bellhop[None] and bellhop["collision"] and bellhop["half_duplex"]


def test_a_batch_mixing_every_channel_feature_gives_each_run_its_scalar_trace(paper_raw, tmp_path,
                                                                               monkeypatch):
    """One batch of runs with different channels (the paper's abstraction, airtime and the
    SNR chain, BELLHOP, TDMA, slotted ALOHA, half-duplex, SINR collisions) and different
    clocks and lengths: each run's trace is its scalar run's. ``scenarios/acoustic.toml``
    and ``scenarios/shallow-bellhop.toml`` are among them, shortened, and run batched."""
    monkeypatch.setenv("SHOAL_CACHE_DIR", str(tmp_path / "cache"))
    assert unsupported(sc.load(ACOUSTIC)) is None and unsupported(sc.load(SHALLOW)) is None
    scns = [sc.from_raw(paper_raw, ["clock.duration_s=60"]),
            sc.load(ACOUSTIC, ["clock.duration_s=200"]),
            sc.load(ACOUSTIC_ALOHA, ["clock.duration_s=150", "seed=2"]),
            sc.load(SHALLOW, ["clock.duration_s=100", *COARSE]),
            sc.from_raw(paper_raw, [*BASE, 'channel.modem="micromodem-fsk"', "channel.snr={}",
                                    "channel.modem_params.source_level_db=62", *every(4.0, 2.0),
                                    "channel.propagation=true", "clock.dt_s=0.1", "clock.nav_rate_hz=5"]),
            sc.from_raw(paper_raw, [*BASE, 'channel.mac={kind="slotted-aloha", guard_s=0.2}', PSK1,
                                    *every(1.3, 1.0), DROP, "clock.duration_s=90", "seed=5"]),
            sc.from_raw(paper_raw, [*BASE, 'channel.mac={kind="tdma", guard_s=0.1, max_range_m=50.0}', PSK1,
                                    *every(1.0, 1.0), "channel.half_duplex=true", "channel.bernoulli.p=0.2"])]
    reasons = Counter()
    for r in _same_as_scalar(scns):
        reasons |= r
    assert set(reasons) >= {None, "outage", "burst", "bit_errors", "modem_busy", "half_duplex", "superseded",
                            "collision", "bernoulli"}, reasons
