"""Channel decisions per second (issue: the acoustic channel).

Fifty vehicles spread over a 2 km square, each hearing every other one, broadcast a
31-byte frame every 10 s (ALOHA, seeded jitter) for 1000 s of simulated time: 245 000
(frame, receiver) fates. Measured in the same process with the seed paper's
abstraction (fixed latency and periodic outages only) as the baseline, and with the
full physics (Micromodem PSK, Mackenzie sound speed, SNR -> BER -> PER, Gilbert-Elliott
bursts, Bernoulli loss, half-duplex, SINR collisions); each the best of ``--repeat``
runs, since a shared machine's noise only ever slows a run down. Every fate goes
through the channel's one per-receiver decision path. Requirement (issue: the
acoustic channel): >= 50 000 full-physics fates/s on one core.

The same full physics with ``channel.propagation = "bellhop"`` (netem.bellhop: delay and
loss interpolated in a BELLHOP table of 100 m of water with a summer thermocline, 5 km),
in the same run; with the table's build time and its cache-hit time.

Usage: python bench/bench_channel.py [--vehicles N] [--duration-s S] [--repeat K]
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402

from netem import bellhop  # noqa: E402
from netem.channel import AcousticChannel  # noqa: E402
from shoal import scenario as sc  # noqa: E402
from shoal.frame import CoordFrame, encode_frame  # noqa: E402
from shoal.ocean import OceanCfg  # noqa: E402

FULL = {
    "latency_s": 0.2, "modem": "micromodem-psk5", "propagation": True,
    "sound_speed": {"model": "mackenzie", "temperature_c": 12.0, "salinity_psu": 35.0},
    "max_range_m": 3000.0, "bernoulli": {"p": 0.02},
    "burst": {"p_gb_per_s": 0.02, "p_bg_per_s": 0.2, "loss_good": 0.0, "loss_bad": 0.8},
    "snr": {"spreading_k": 1.5, "shipping": 0.5, "wind_mps": 5.0},
    "collisions": "sinr", "half_duplex": True, "mac": {"kind": "aloha"},
}
# the same fleet with BELLHOP's delay and loss (netem.bellhop): 100 m of water, a summer
# thermocline, the table 5 km x 100 m (built once, or read from the cache)
BELLHOP = {**FULL, "propagation": "bellhop", "sound_speed": {"model": "constant"}}
OCEAN = {"depth_m": 100.0, "table": {"max_range_m": 5000.0, "range_step_m": 25.0, "depth_step_m": 5.0},
         "profile": {"depth_m": [0.0, 15.0, 30.0, 100.0], "temperature_c": [22.0, 21.0, 12.0, 10.0]}}
PAPER = {"latency_s": 5.0, "propagation": False, "outage": {"period_s": 10.0, "down_fraction": 0.75}}
REQUIRED_FATES_PER_S = 50_000


def run(cfg: dict, n: int, duration_s: float, period_s: float = 10.0) -> tuple[float, int, Counter]:
    ids = [f"v{i}" for i in range(n)]
    hears = {d: [s for s in ids if s != d] for d in ids}
    ocean = msgspec.convert(OCEAN, OceanCfg) if cfg.get("propagation") == "bellhop" else None
    ch = AcousticChannel(sc.msgspec_convert_channel(cfg), hears, seed=3, ocean=ocean)
    rnd = random.Random(5)
    pos = {v: (rnd.uniform(0, 2000), rnd.uniform(0, 2000), rnd.uniform(5, 50)) for v in ids}
    sends = sorted((k * period_s + rnd.uniform(0, period_s), v, k)
                   for k in range(int(duration_s / period_s)) for v in ids)
    frames = {(v, k): encode_frame(CoordFrame(v, k, int(t * 1e9), 1.0)) for t, v, k in sends}
    fates = 0
    reasons: Counter = Counter()
    t0 = time.perf_counter()
    for t, v, k in sends:
        t_ns = int(t * 1e9)
        for ev in ch.submit(v, k, t_ns, frames[(v, k)], pos):
            reasons[ev.reason] += 1
            fates += 1
        for _rx, ev in ch.due(t_ns):
            reasons[ev.reason or "delivered"] += 1
            fates += 1
    for _rx, ev in ch.due(10**19):
        reasons[ev.reason or "delivered"] += 1
        fates += 1
    return time.perf_counter() - t0, fates, reasons


def best(cfg: dict, args) -> tuple[float, int, Counter]:
    return min((run(cfg, args.vehicles, args.duration_s) for _ in range(args.repeat)), key=lambda r: r[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--duration-s", type=float, default=1000.0)
    ap.add_argument("--repeat", type=int, default=3, help="runs per configuration; the best counts")
    args = ap.parse_args()
    base_t, base_n, _ = best(PAPER, args)
    full_t, full_n, reasons = best(FULL, args)
    base_rate, full_rate = base_n / base_t, full_n / full_t
    print(f"== channel decisions, {args.vehicles} vehicles, {args.duration_s:g} s, one core, "
          f"best of {args.repeat} ==")
    print(f"  paper abstraction (latency, outages)  {base_n:7d} fates in {base_t:6.2f} s  "
          f"{base_rate:9.0f} fates/s  (baseline)")
    print(f"  full physics                          {full_n:7d} fates in {full_t:6.2f} s  "
          f"{full_rate:9.0f} fates/s  ({base_rate / full_rate:.2f}x the baseline's cost per fate, "
          f"{full_rate / REQUIRED_FATES_PER_S:.1f}x the {REQUIRED_FATES_PER_S} fates/s required)")
    print("  full-physics fates: " + ", ".join(f"{k} {v}" for k, v in reasons.most_common()))
    # the BELLHOP table: built (no cache), then read back from the disk cache
    ocean, modem = msgspec.convert(OCEAN, OceanCfg), sc.msgspec_convert_channel(BELLHOP).modem
    built = bellhop.table_for(ocean, modem, use_cache=False)
    bellhop._MEMO.clear()
    bellhop.table_for(ocean, modem)                       # make sure the cache holds it
    bellhop._MEMO.clear()
    hit = bellhop.table_for(ocean, modem)
    g = built.grid
    print(f"  BELLHOP table {len(g.source_depths)} x {len(g.receiver_depths)} depths x "
          f"{len(g.ranges)} ranges "
          f"(5 km x 100 m, {modem.center_khz:g} kHz): built in {built.build_s:.2f} s, "
          f"cache hit {hit.build_s * 1e3:.1f} ms")
    bh_t, bh_n, bh_reasons = best(BELLHOP, args)
    bh_rate = bh_n / bh_t
    print(f"  full physics, BELLHOP tables          {bh_n:7d} fates in {bh_t:6.2f} s  "
          f"{bh_rate:9.0f} fates/s  "
          f"({full_rate / bh_rate:.2f}x the straight line's cost per fate, "
          f"{bh_rate / REQUIRED_FATES_PER_S:.1f}x the {REQUIRED_FATES_PER_S} fates/s required)")
    print("  BELLHOP fates: " + ", ".join(f"{k} {v}" for k, v in bh_reasons.most_common()))


if __name__ == "__main__":
    main()
