"""The recorder's CPU per message (issue 24, item 2), without Zenoh.

A 200-vehicle lockstep run spends most of its wall time in the recorder (py-spy on the
recorder of the benchmarks' 200-vehicle fleet: mcap's ``add_message`` 27 % of its samples,
the Foxglove channels 27 %, decoding 9 %). This replays the simulator's own messages of
``--vehicles`` vehicles (``bench/fleets.py``, ``--duration-s`` of simulation) through
``RecorderNode`` on a ``MemoryBus``, as ``shoal record`` takes them, and times, in the
same process:

- the MCAP writer alone: mcap's own ``Writer.add_message`` against ``CompactIndexWriter``'s
  (same bytes, checked here), on the run's JSON payloads;
- the whole recorder (decode, trust checks, JSON, MCAP, and the Foxglove channels, or not).

Figures are us per message and ratios against the baseline of the same run.

Usage: python bench/bench_recorder.py [--vehicles 60] [--duration-s 60]
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mcap.writer import CompressionType, Writer  # noqa: E402

from bench.fleets import write_fleet_toml  # noqa: E402
from fleet.clocks.discrete import DiscreteDriver  # noqa: E402
from fleet.compose import compose  # noqa: E402
from shoal import messages as m  # noqa: E402
from shoal import scenario as sc  # noqa: E402
from shoal.bus import MemoryBus  # noqa: E402
from shoal.clock import s_to_ns  # noqa: E402
from viz.foxglove_bridge import FoxgloveBridge  # noqa: E402
from viz.mcap_index import CompactIndexWriter  # noqa: E402
from viz.mcap_io import McapRunWriter  # noqa: E402
from viz.recorder import KIND_TYPES, RecorderNode  # noqa: E402


def time_writer(cls, records) -> tuple[float, bytes]:
    buf = io.BytesIO()
    w = cls(buf, chunk_size=64 * 1024, compression=CompressionType.ZSTD)
    w.start(profile="", library="bench")
    sid = w.register_schema("s", "jsonschema", b"{}")
    chans: dict[str, int] = {}
    t0 = time.process_time()
    for k, (key, t, data) in enumerate(records):
        cid = chans.get(key)
        if cid is None:
            cid = chans[key] = w.register_channel(key, "json", sid)
        w.add_message(cid, t, data, t, k)
    w.finish()
    return time.process_time() - t0, buf.getvalue()


def time_recorder(scn, seen, foxglove: bool) -> float:
    bus = MemoryBus()
    writer = McapRunWriter(io.BytesIO(), scenario_toml="", scenario_resolved={}, metadata={})
    node = RecorderNode(writer, bus, compose(scn, MemoryBus()).keys,
                        foxglove=FoxgloveBridge(scn) if foxglove else None)
    t0 = time.process_time()
    for i, (key, payload) in enumerate(seen):
        bus.publish(key, payload)
        if i % 2000 == 1999:
            node.tick()
    node.close()
    return time.process_time() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=60)
    ap.add_argument("--duration-s", type=float, default=60.0)
    a = ap.parse_args()
    tmp = Path(os.environ.get("TMPDIR", "/tmp"))
    path = write_fleet_toml(a.vehicles, tmp / f"bench-rec-{a.vehicles}.toml")
    scn = sc.load(path, [f"clock.duration_s={a.duration_s}"])
    bus = MemoryBus()
    seen: list[tuple[str, bytes]] = []
    bus.subscribe(f"shoal/{scn.fleet.name}/**", lambda k, p: seen.append((k, p)))
    comp = compose(scn, bus, medium=True, vehicles=scn.ids())
    DiscreteDriver(comp.roles, s_to_ns(scn.clock.dt_s), s_to_ns(scn.clock.duration_s)).run()
    comp.close()
    n = len(seen)
    print(f"{a.vehicles} vehicles, {a.duration_s:g} s: {n} messages; load {os.getloadavg()[0]:.1f}")

    records = []
    for key, payload in seen:
        kind, _ = comp.keys.classify(key)
        msg = m.decode(payload, KIND_TYPES[kind])
        records.append((key, msg.t_ns, m.encode_json(msg)))
    base, theirs = time_writer(Writer, records)
    fast, ours = time_writer(CompactIndexWriter, records)
    assert ours == theirs, "CompactIndexWriter must write mcap's bytes"
    print(f"MCAP writer  mcap Writer {base / n * 1e6:6.1f} us/message   CompactIndexWriter "
          f"{fast / n * 1e6:6.1f} us/message   ratio {base / fast:.2f}x (same bytes)")
    plain = time_recorder(scn, seen, foxglove=False)
    fox = time_recorder(scn, seen, foxglove=True)
    print(f"recorder     without Foxglove {plain / n * 1e6:6.1f} us/message   with Foxglove "
          f"{fox / n * 1e6:6.1f} us/message   ratio {fox / plain:.2f}x")
    print(f"load after {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
