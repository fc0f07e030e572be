"""Bridge throughput (issue: the viewer).

Twenty vehicles publishing nav at 10 Hz of simulation time at rtf 10 make 2 000
messages/s. This feeds recorded-like nav messages (20 vehicles, a line topology, plus
their channel events) through the live viewer's own path (ring buffer -> decode ->
bridge -> Rerun, batches of 0.1 s worth) into a Rerun stream saving to a temporary
file, and reports the messages/s sustained against that 2 000 msg/s requirement; the
baseline measured in the same run is the bare msgpack decode of the same messages.
Then the same path drawing message by message (what the viewer did when messages
trickled in one at a time, as at low rtf), against batches, on the first 20 s.

Usage: python bench/bench_view.py [--seconds S]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import rerun as rr  # noqa: E402

from shoal import messages as m  # noqa: E402
from shoal import scenario as sc  # noqa: E402
from shoal.keys import Keys  # noqa: E402
from viz.live_view import ViewerNode  # noqa: E402

N = 20


class _NoBus:
    def subscribe(self, *a):
        return self

    def declare_token(self, *a):
        return self

    def undeclare(self):
        pass


def scenario() -> sc.Scenario:
    raw = sc.load_raw(ROOT / "scenarios" / "paper.toml")
    raw["vehicle"] = [{"id": f"v{i}", "path": "helix", "path_offset_m": [0.0, 0.0, -5.0 * i],
                       "start_position_m": [5.0, -10.0, -5.0 * i], "gamma0": 80.0 - i,
                       "hears": [f"v{j}" for j in (i - 1, i + 1) if 0 <= j < N]} for i in range(N)]
    return sc.from_raw(raw)


def messages(seconds: float) -> list[tuple[str, bytes]]:
    keys, out = Keys("paper"), []
    for k in range(int(seconds * 10)):
        t = k * 100_000_000
        for i in range(N):
            th = 2 * math.pi * (80 - i + 0.05 * k) / 400
            pos = (20 * math.cos(th), 20 * math.sin(th), -5.0 * i)
            nav = m.Nav(t_ns=t, vehicle_id=f"v{i}", position_m=pos, quaternion=(1.0, 0.0, 0.0, 0.0),
                        rpy_rad=(0.0, 0.0, 0.0), velocity_mps=(0.16, 0.0, 0.0),
                        omega_radps=(0.0, 0.0, 0.0), gamma=80 - i + 0.05 * k, gamma_dot=0.5,
                        e_m=(0.01, 0.0, 0.0), e_norm_m=0.01, path_point_m=(0.0, 0.0, 0.0),
                        tau=(0.4, 0.0, 0.0), neighbours_active=1)
            out.append((keys.nav(f"v{i}"), m.encode(nav)))
            if k % 5 == 0 and i:
                ev = m.ChannelEvent(t_ns=t, src=f"v{i}", dst=f"v{i - 1}", seq=k, t_tx_ns=t, fate="delivered",
                                    t_rx_ns=t)
                out.append((keys.events, m.encode(ev)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=200.0, help="simulated seconds of traffic")
    args = ap.parse_args()
    msgs = messages(args.seconds)
    t0 = time.perf_counter()
    for _, payload in msgs:
        m.decode(payload)
    decode_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        stream = rr.RecordingStream("shoal-bench", recording_id="bench")
        stream.save(str(Path(tmp) / "bench.rrd"))
        viewer = ViewerNode(_NoBus(), Keys("paper"), stream, scenario())
        # The live viewer drains every 0.1 s of wall time: 1 s of simulation at rtf 10.
        by_second: dict[int, list] = {}
        for key, payload in msgs:
            by_second.setdefault(m.decode(payload).t_ns // 1_000_000_000, []).append((key, payload))
        t0 = time.perf_counter()
        for second in sorted(by_second):
            for key, payload in by_second[second]:
                viewer._on_msg(key, payload)
            viewer.tick()
        stream.flush()
        view_s = time.perf_counter() - t0
        # message by message against batches, on the same first 20 s of traffic
        first = [(k, pl) for s in sorted(by_second)[:20] for k, pl in by_second[s]]
        timings = {}
        for mode in ("one", "batch"):
            stream2 = rr.RecordingStream("shoal-bench", recording_id=f"bench-{mode}")
            stream2.save(str(Path(tmp) / f"{mode}.rrd"))
            v2 = ViewerNode(_NoBus(), Keys("paper"), stream2, scenario())
            t1 = time.perf_counter()
            if mode == "one":
                for key, payload in first:
                    v2._on_msg(key, payload)
                    v2.tick()
            else:
                for second in sorted(by_second)[:20]:
                    for key, payload in by_second[second]:
                        v2._on_msg(key, payload)
                    v2.tick()
            stream2.flush()
            timings[mode] = time.perf_counter() - t1
    rate = len(msgs) / view_s
    print(f"== Rerun bridge, {N} vehicles, {args.seconds:g} s of traffic ({len(msgs)} messages) ==")
    print(f"  msgpack decode alone (baseline)   {len(msgs) / decode_s:10.0f} msg/s")
    print(f"  ring -> decode -> bridge -> Rerun {rate:10.0f} msg/s  = {rate / 2000:.1f}x the 2 000 msg/s "
          f"of 20 vehicles at rtf 10 (dropped {viewer.dropped}; one drain of 1 s of sim "
          f"takes {view_s / len(by_second) * 1e3:.0f} ms of the 100 ms it has)")
    one, batch = len(first) / timings["one"], len(first) / timings["batch"]
    print(f"  drawn message by message          {one:10.0f} msg/s  (baseline)")
    print(f"  drawn in batches of 1 s of sim    {batch:10.0f} msg/s  = {batch / one:.1f}x")


if __name__ == "__main__":
    main()
