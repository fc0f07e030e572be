"""The recorder's memory over a long recording (issue 10), without Zenoh and without sleeping.

Paper-scenario traffic (120 s of the simulator's own messages, replayed over and over
with shifted times: ~46 messages a simulated second, JSON in the file) is written the
way ``shoal record`` writes it at ``--rtf``: a ``flush()`` (which closes the chunk in
progress) every 46 x rtf messages, i.e. every second of wall time. Each variant runs
in a fresh interpreter:

- today: ``McapRunWriter`` on mcap's own ``Writer`` (the code before issue 10),
- fixed: ``McapRunWriter`` as it is (``CompactIndexWriter``, packed chunk indexes),
- each with 64 KiB chunks (the default) and with 1 MiB chunks (one chunk a flush),
- fixed, fed through ``RecorderNode`` on a ``MemoryBus`` (msgpack payloads, decode,
  ``Keys.classify``): whatever else in shoal's path might grow per message.

Two passes per variant: tracemalloc (bytes still held per chunk written, top
allocation sites by file:line) over ``--trace-minutes``, and resident memory
(/proc/self/status VmRSS, no tracemalloc) over ``--minutes``, both after a 5-minute
warm-up and in minutes of wall time at ``--rtf``. MB per hour is the least-squares
slope of RSS; "min 5 -> 30" is the issue's target, against the 50.6 MB the recorder
had in the soak (the bench process itself is smaller: no Zenoh).

Usage: python bench/bench_recorder_memory.py [--quick] [--rtf 10] [--minutes 60]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402

from shoal import messages as m  # noqa: E402
from shoal import scenario as sc  # noqa: E402

PAPER = ROOT / "scenarios" / "paper.toml"
LOOP_S = 120                 # seconds of simulated traffic, replayed
WARMUP_MIN = 5
SOAK_RSS_MB = 50.6           # the recorder's resident memory at minute 0 of the soak (issue 10)
VARIANTS = {                 # name: (writer, chunk bytes, through RecorderNode)
    "today 64 KiB": ("today", 64 * 1024, False),
    "today 1 MiB": ("today", 1024 * 1024, False),
    "fixed 64 KiB": ("fixed", 64 * 1024, False),
    "fixed 1 MiB": ("fixed", 1024 * 1024, False),
    "fixed 64 KiB, RecorderNode": ("fixed", 64 * 1024, True),
}


def rss_kb() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def capture(path: Path) -> None:
    """120 s of the paper scenario, recorded by the simulator."""
    from fleet.runner import run

    run(sc.from_raw(sc.load_raw(PAPER), [f"clock.duration_s={LOOP_S}"]), path)


class Feed:
    """The captured traffic, forever, each pass LOOP_S later than the one before."""

    def __init__(self, cap: Path) -> None:
        from shoal.keys import Keys
        from viz.mcap_io import read_recording
        from viz.recorder import KIND_TYPES

        keys = Keys("paper")
        self.msgs = read_recording(cap).messages
        self.types = {t: KIND_TYPES[keys.classify(t)[0]] for t, _ in self.msgs}
        self.i, self.shift = 0, 0

    def take(self, n: int):
        for _ in range(n):
            topic, msg = self.msgs[self.i]
            yield topic, msgspec.structs.replace(msg, t_ns=msg.t_ns + self.shift)
            self.i += 1
            if self.i == len(self.msgs):
                self.i, self.shift = 0, self.shift + LOOP_S * 1_000_000_000


def child(args) -> None:
    import viz.mcap_io as mcap_io
    from shoal.bus import MemoryBus
    from shoal.keys import _CLASSIFIED, Keys
    from viz.recorder import RecorderNode

    writer_kind, chunk, via_node = VARIANTS[args.child]
    if writer_kind == "today":      # the module as it was: mcap's own Writer
        from mcap.writer import Writer
        mcap_io.CompactIndexWriter = Writer
    feed = Feed(Path(args.cap))
    per_s = 46 * args.rtf           # messages in one second of wall time
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r.mcap"
        w = mcap_io.McapRunWriter(out, scenario_toml="", scenario_resolved={}, metadata={},
                                  chunk_size=chunk)
        if via_node:
            bus = MemoryBus()
            node = RecorderNode(w, bus, Keys("paper"))

            def second() -> None:
                for _ in range(args.rtf):         # a tick every simulated second
                    for topic, msg in feed.take(46):
                        bus.publish(topic, m.encode(msg))
                    node.tick(0)
                w.flush()
        else:
            def second() -> None:
                for topic, msg in feed.take(per_s):
                    w.write(topic, msg, feed.types[topic])
                w.flush()

        def chunks() -> int:
            return w._w._Writer__statistics.chunk_count

        def run_minutes(minutes: float) -> None:
            for _ in range(round(minutes * 60)):
                second()

        res: dict = {}
        run_minutes(WARMUP_MIN)
        if args.trace:
            tracemalloc.start(1)
            before, c0 = tracemalloc.take_snapshot(), chunks()
            run_minutes(args.trace_minutes)
            after, c1 = tracemalloc.take_snapshot(), chunks()
            tracemalloc.stop()
            diff = after.compare_to(before, "lineno")
            grown = sum(s.size_diff for s in diff)
            res["trace"] = {
                "bytes_per_chunk": grown / (c1 - c0), "chunks": c1 - c0,
                "chunks_per_s": (c1 - c0) / (args.trace_minutes * 60),
                "top": [(str(s.traceback[0]).replace(str(ROOT) + "/", "").split("site-packages/")[-1],
                         s.size_diff / (c1 - c0)) for s in diff[:4] if s.size_diff > 0],
            }
        else:
            samples = [(WARMUP_MIN, rss_kb())]
            t0, m0, c0 = time.perf_counter(), w.messages, chunks()
            step = 5 if args.minutes >= 20 else 1
            for minute in range(WARMUP_MIN + step, WARMUP_MIN + args.minutes + 1, step):
                run_minutes(step)
                samples.append((minute, rss_kb()))
            res["rss"] = {
                "samples": samples, "us_per_msg": (time.perf_counter() - t0) / (w.messages - m0) * 1e6,
                "chunks_per_s": (chunks() - c0) / (args.minutes * 60),
                "file_mb_per_h": out.stat().st_size / 1e6 / ((WARMUP_MIN + args.minutes) / 60),
            }
            if via_node:
                res["rss"]["classify_memo"] = len(_CLASSIFIED)
            packed = getattr(w._w, "chunk_indexes", None)
            if packed is not None:      # the packed store's own size, blocks and the one in progress
                res["rss"]["packed_per_chunk"] = packed.nbytes() / len(packed)
        t0 = time.perf_counter()
        w.close()                       # finish(): the summary, with every chunk index
        res["close_s"] = time.perf_counter() - t0
        with open(out, "rb") as fh:
            res["sha256"] = hashlib.file_digest(fh, "sha256").hexdigest()
    print(json.dumps(res))


def slope_mb_per_h(samples) -> float:
    n = len(samples)
    mx = sum(t for t, _ in samples) / n
    my = sum(r for _, r in samples) / n
    sxx = sum((t - mx) ** 2 for t, _ in samples)
    sxy = sum((t - mx) * (r - my) for t, r in samples)
    return sxy / sxx * 60 / 1024


def growth_5_30(samples) -> float | None:
    at = dict(samples)
    return (at[30] - at[5]) / 1024 if 5 in at and 30 in at else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="10 + 3 minutes instead of 60 + 10")
    ap.add_argument("--rtf", type=int, default=10)
    ap.add_argument("--minutes", type=int, default=60, help="RSS pass, after the warm-up")
    ap.add_argument("--trace-minutes", type=float, default=10)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--cap", help=argparse.SUPPRESS)
    ap.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    if args.quick:
        args.minutes, args.trace_minutes = 10, 3
    with tempfile.TemporaryDirectory() as tmp:
        cap = Path(tmp) / "cap.mcap"
        capture(cap)
        results = {}
        for name in VARIANTS:
            results[name] = {}
            for trace in (True, False):
                cmd = [sys.executable, __file__, "--child", name, "--cap", str(cap), "--rtf", str(args.rtf),
                       "--minutes", str(args.minutes), "--trace-minutes", str(args.trace_minutes)]
                out = subprocess.run(cmd + ["--trace"] * trace, check=True, capture_output=True, text=True)
                results[name].update(json.loads(out.stdout))
            print(f"  ran {name}", file=sys.stderr, flush=True)

    print(f"Recorder memory, paper traffic at rtf {args.rtf} ({46 * args.rtf} messages and one flush "
          f"per wall second), {WARMUP_MIN} min warm-up; tracemalloc over {args.trace_minutes:g} min, "
          f"RSS over {args.minutes} min (wall-equivalent)\n")
    hdr = (f"{'variant':28} {'chunks/s':>8} {'B held/chunk':>12} {'RSS MB/h':>9} {'min5->30 MB':>11} "
           f"{'% of 50.6':>9} {'us/msg':>7} {'file MB/h':>9} {'close s':>7}")
    print(hdr)
    print("-" * len(hdr))
    for name, r in results.items():
        g = growth_5_30(r["rss"]["samples"])
        gs = f"{g:11.2f} {g / SOAK_RSS_MB * 100:8.1f}%" if g is not None else f"{'-':>11} {'-':>9}"
        print(f"{name:28} {r['trace']['chunks_per_s']:8.2f} {r['trace']['bytes_per_chunk']:12.0f} "
              f"{slope_mb_per_h(r['rss']['samples']):9.2f} {gs} {r['rss']['us_per_msg']:7.1f} "
              f"{r['rss']['file_mb_per_h']:9.1f} {r['close_s']:7.2f}")
    print("(us/msg includes making the traffic; close s: finish(), which writes every chunk index)\n")
    for a, b in (("today 64 KiB", "fixed 64 KiB"), ("today 1 MiB", "fixed 1 MiB")):
        same = results[a]["sha256"] == results[b]["sha256"]
        print(f"{a} and {b}: the files are {'byte for byte the same' if same else 'DIFFERENT'}")
        ta, tb = results[a]["trace"]["bytes_per_chunk"], results[b]["trace"]["bytes_per_chunk"]
        sa, sb = slope_mb_per_h(results[a]["rss"]["samples"]), slope_mb_per_h(results[b]["rss"]["samples"])
        size = a.split(" ", 1)[1]
        print(f"{size} chunks: bytes retained per chunk {ta:,.0f} today, {tb:,.0f} fixed "
              f"({ta / max(tb, 1e-9):.0f}x); RSS {sa:.2f} MB/h today, {sb:.2f} MB/h fixed")
    def held_per_s(name: str) -> float:
        return results[name]["trace"]["bytes_per_chunk"] * results[name]["trace"]["chunks_per_s"]

    la, lb = held_per_s("today 64 KiB"), held_per_s("today 1 MiB")
    print(f"1 MiB chunks alone (today's writer): {la * 3600 / 1e6:.2f} -> {lb * 3600 / 1e6:.2f} MB/h held "
          f"({la / lb:.1f}x less), still linear")
    for name, r in results.items():
        if "packed_per_chunk" in r["rss"]:
            print(f"{name}: the packed chunk indexes hold {r['rss']['packed_per_chunk']:.1f} B a chunk "
                  f"after {WARMUP_MIN + args.minutes} min")
    memo = results["fixed 64 KiB, RecorderNode"]["rss"].get("classify_memo")
    print(f"Keys.classify memo after the RecorderNode run: {memo} entries (one per key)")
    print("\nWhere the bytes held went (per chunk, top tracemalloc lines):")
    for name in ("today 64 KiB", "fixed 64 KiB"):
        print(f"  {name}:")
        for where, b in results[name]["trace"]["top"]:
            print(f"    {b:8.1f} B  {where}")
    print("\nRSS samples (minute: MB):")
    for name, r in results.items():
        print(f"  {name:28} " + " ".join(f"{t}:{kb / 1024:.1f}" for t, kb in r["rss"]["samples"]))


if __name__ == "__main__":
    main()
