"""Packed chunk indexes (issue 10): exact round trip, same file bytes as mcap's Writer."""

from __future__ import annotations

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, Writer

from viz.mcap_index import CompactIndexWriter, PackedChunkIndexes

U64 = 2**64 - 1


def random_index(rng: random.Random, prev: ChunkIndex | None) -> ChunkIndex:
    """Mostly what a writer produces, sometimes anything a u64 field can hold."""
    wild = rng.random() < 0.2
    start = rng.randrange(U64) if wild or prev is None else prev.message_end_time + rng.randrange(10**9)
    end = rng.randrange(U64) if wild else start + rng.randrange(10**10)
    chunk_start = (rng.randrange(U64) if wild or prev is None
                   else prev.chunk_start_offset + prev.chunk_length + prev.message_index_length
                   + rng.choice([0, 0, 0, 120]))
    length = rng.randrange(60, 70_000) if not wild else rng.randrange(U64)
    offsets, at = {}, chunk_start + length
    for cid in rng.sample(range(1, 65536) if wild else range(1, 15), rng.randrange(0, 12)):
        at = rng.randrange(U64) if wild else at + rng.randrange(15, 1000)
        offsets[cid] = at
    compression = rng.choice(["zstd", "zstd", "lz4", ""])
    return ChunkIndex(
        message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
        chunk_length=length, message_index_offsets=offsets,
        message_index_length=rng.randrange(U64) if wild else rng.randrange(0, 3000),
        compression=compression,
        compressed_size=rng.randrange(U64) if wild else length - 49 - len(compression),
        uncompressed_size=rng.randrange(U64) if wild else rng.randrange(70_000),
    )


def test_packed_indexes_round_trip_exactly():
    rng = random.Random(10)
    originals, prev = [], None
    for _ in range(3000):
        prev = random_index(rng, prev)
        originals.append(prev)
    packed = PackedChunkIndexes(block_bytes=2048)      # many blocks and a partial one
    for ci in originals:
        packed.append(ci)
    assert len(packed) == len(originals)
    back = list(packed)
    assert back == originals
    assert [list(b.message_index_offsets) for b in back] == [list(o.message_index_offsets) for o in originals]
    assert list(packed) == originals                    # iterating twice is fine
    assert list(PackedChunkIndexes()) == []


def write_stream(writer_cls, *, flush_every: int, n: int = 30_000) -> bytes:
    """Paper-like traffic: a few channels, growing times, a flush every ``flush_every``
    messages and a metadata record in the middle (a gap between two chunks)."""
    buf = io.BytesIO()
    w = writer_cls(buf, chunk_size=16 * 1024, compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    chans = [w.register_channel(f"shoal/t/auv{i}/nav", "json", sid) for i in range(6)]
    rng = random.Random(3)
    for k in range(n):
        cid = chans[k % 3] if rng.random() < 0.8 else rng.choice(chans)
        t = 1_000_000_000_000 + k * 21_739_130 - rng.choice([0] * 9 + [5_000_000_000])   # some out of order
        w.add_message(cid, t, b'{"t_ns": %d, "x": %f}' % (t, rng.random()), t, k)
        if k % flush_every == flush_every - 1:
            w.flush()
        if k == n // 2:
            w.add_metadata("mid", {"k": str(k)})
    w.finish()
    return buf.getvalue()


@pytest.mark.slow
def test_compact_writer_writes_the_same_bytes_as_mcap():
    for flush_every in (97, 460, 10_000):
        ours = write_stream(CompactIndexWriter, flush_every=flush_every)
        assert ours == write_stream(Writer, flush_every=flush_every)
        summary = make_reader(io.BytesIO(ours)).get_summary()
        assert summary.statistics.message_count == 30_000
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 1


@pytest.mark.slow
def test_the_writer_holds_a_few_bytes_a_chunk():
    """What the writer keeps per chunk written (flush every 100 messages, 10 channels),
    by tracemalloc: everything, not just the packed store's own count."""
    import tracemalloc

    class Sink:     # a file that keeps nothing
        pos = 0

        def write(self, data):
            self.pos += len(data)
            return len(data)

        def tell(self):
            return self.pos

        def flush(self):
            pass

    w = CompactIndexWriter(Sink(), chunk_size=64 * 1024)
    w.start()
    chans = [w.register_channel(f"c{i}", "json", 0) for i in range(10)]

    def write(ks):
        for k in ks:
            w.add_message(chans[k % 10], k * 100_000_000, b"x" * 300, k * 100_000_000)
            if k % 100 == 99:
                w.flush()

    write(range(10_000))
    tracemalloc.start()
    try:
        before, chunks = tracemalloc.get_traced_memory()[0], len(w.chunk_indexes)
        write(range(10_000, 160_000))
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    per_chunk = held / (len(w.chunk_indexes) - chunks)
    assert len(w.chunk_indexes) - chunks == 1500
    assert per_chunk < 20, per_chunk
    assert w.chunk_indexes.nbytes() / len(w.chunk_indexes) < 15
    w.finish()
