"""An mcap ``Writer`` whose memory does not grow with the number of chunks (issue 10).

mcap's ``Writer`` keeps one ``ChunkIndex`` per finished chunk (a dataclass with a
dict of message-index offsets, one entry per channel in the chunk) until
``finish()`` writes them into the summary: about 1 KB of Python objects per chunk.
The live recorder closes a chunk at least every second (64 KiB chunks, ~3 a second
at rtf 10), so that list was the recorder's whole linear growth (bench/bench_recorder_memory.py).

``CompactIndexWriter`` swaps that list for a ``PackedChunkIndexes``: each finished
index is stored as a few varints, each predicted from the previous index (times and
offsets as differences, message-index offsets from the end of the chunk, the
compressed size from the chunk's length), and every ``BLOCK_BYTES`` of those are
zstd-compressed: ~10 bytes a chunk. ``finish()`` iterates it and gets back equal
``ChunkIndex`` objects, one at a time, so the file is byte for byte what mcap's own
``Writer`` writes. The predictions only make the numbers small; any value (a gap
for a metadata record between chunks, times out of order) round-trips exactly.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from itertools import chain

import zstandard
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import Writer

BLOCK_BYTES = 16 * 1024
# A Message record's head: opcode, record length, channel id, sequence, log and publish time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_INDEX_HEAD = struct.Struct("<BQHI")     # opcode, record length, channel id, records' byte length


class _PackedMessageIndex(MessageIndex):
    """mcap's ``MessageIndex``, written with one ``struct`` call for all its entries (mcap's
    writes each time and offset apart: two calls an entry, at every chunk's end)."""

    def write(self, stream) -> None:
        n = len(self.records)
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + 16 * n, self.channel_id, 16 * n))
        if n:
            stream.write(struct.pack(f"<{2 * n}Q", *(v for rec in self.records for v in rec)))
# A Chunk record is opcode (1), length (8), start, end, uncompressed size (8 each),
# CRC (4), the compression string (4 + len) and the records' length (8) before the data.
_CHUNK_OVERHEAD = 1 + 8 + 8 + 8 + 8 + 4 + 4 + 8


def _zigzag(v: int) -> int:
    return v << 1 if v >= 0 else ((-v) << 1) - 1


def _unzigzag(u: int) -> int:
    return u >> 1 if not u & 1 else -((u + 1) >> 1)


def _put(out: bytearray, u: int) -> None:
    while u >= 0x80:
        out.append((u & 0x7F) | 0x80)
        u >>= 7
    out.append(u)


def _varints(data: bytes) -> Iterator[int]:
    u = shift = 0
    for b in data:
        u |= (b & 0x7F) << shift
        if b & 0x80:
            shift += 7
        else:
            yield u
            u = shift = 0


class PackedChunkIndexes:
    """A list of ``ChunkIndex`` for ``Writer``'s purposes (``append``, ``len``, iterate
    in order), kept as delta-coded varints in zstd blocks."""

    def __init__(self, block_bytes: int = BLOCK_BYTES) -> None:
        self._block_bytes = block_bytes
        self._blocks: list[bytes] = []      # zstd frames of whole records
        self._pending = bytearray()
        self._count = 0
        self._compressions: list[str] = []  # table for the compression string
        self._prev_end_time = 0
        self._prev_end_offset = 0           # where the previous chunk's message indexes end

    def __len__(self) -> int:
        return self._count

    def append(self, ci: ChunkIndex) -> None:
        out = self._pending
        try:
            comp = self._compressions.index(ci.compression)
        except ValueError:
            comp = len(self._compressions)
            self._compressions.append(ci.compression)
        chunk_end = ci.chunk_start_offset + ci.chunk_length
        _put(out, _zigzag(ci.message_start_time - self._prev_end_time))
        _put(out, _zigzag(ci.message_end_time - ci.message_start_time))
        _put(out, _zigzag(ci.chunk_start_offset - self._prev_end_offset))
        _put(out, ci.chunk_length)
        _put(out, comp)
        overhead = _CHUNK_OVERHEAD + len(ci.compression.encode())
        _put(out, _zigzag(ci.compressed_size - (ci.chunk_length - overhead)))
        _put(out, ci.uncompressed_size)
        _put(out, len(ci.message_index_offsets))
        expected = chunk_end
        for cid, off in ci.message_index_offsets.items():
            _put(out, cid)
            _put(out, _zigzag(off - expected))
            expected = off
        # Unknown from the offsets alone: the length of the last message index record.
        _put(out, _zigzag(ci.message_index_length - (expected - chunk_end)))
        self._prev_end_time = ci.message_end_time
        self._prev_end_offset = chunk_end + ci.message_index_length
        self._count += 1
        if len(out) >= self._block_bytes:
            self._seal()

    def _seal(self) -> None:
        if self._pending:
            frame = zstandard.ZstdCompressor(level=3).compress(bytes(self._pending))
            # python-zstandard returns a bytes of the frame's length in an allocation of
            # the worst-case size (~ the input's): copy it, or a block keeps ~16 KiB.
            self._blocks.append(bytes(memoryview(frame)))
            self._pending = bytearray()

    def nbytes(self) -> int:
        """Bytes of packed data held (blocks and the block in progress)."""
        return sum(map(len, self._blocks)) + len(self._pending)

    def __iter__(self) -> Iterator[ChunkIndex]:
        prev_end_time = prev_end_offset = 0
        dctx = zstandard.ZstdDecompressor()
        for data in chain((dctx.decompress(b) for b in self._blocks), [bytes(self._pending)]):
            nums = _varints(data)
            for first in nums:
                start_time = prev_end_time + _unzigzag(first)
                end_time = start_time + _unzigzag(next(nums))
                chunk_start = prev_end_offset + _unzigzag(next(nums))
                chunk_length = next(nums)
                compression = self._compressions[next(nums)]
                overhead = _CHUNK_OVERHEAD + len(compression.encode())
                compressed_size = chunk_length - overhead + _unzigzag(next(nums))
                uncompressed_size = next(nums)
                chunk_end = chunk_start + chunk_length
                offsets: dict[int, int] = {}
                expected = chunk_end
                for _ in range(next(nums)):
                    cid = next(nums)
                    expected = offsets[cid] = expected + _unzigzag(next(nums))
                index_length = expected - chunk_end + _unzigzag(next(nums))
                yield ChunkIndex(
                    message_start_time=start_time, message_end_time=end_time,
                    chunk_start_offset=chunk_start, chunk_length=chunk_length,
                    message_index_offsets=offsets, message_index_length=index_length,
                    compression=compression, compressed_size=compressed_size,
                    uncompressed_size=uncompressed_size,
                )
                prev_end_time = end_time
                prev_end_offset = chunk_end + index_length


class CompactIndexWriter(Writer):
    """mcap's ``Writer``, same arguments and same bytes, with its chunk indexes packed."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # The one name this depends on: Writer appends each finished ChunkIndex to this
        # list and iterates it in finish(). Fail loudly if a new mcap changes that.
        held = getattr(self, "_Writer__chunk_indices", None)
        if not isinstance(held, list) or held:
            raise RuntimeError("mcap's Writer no longer keeps its chunk indexes in "
                               "_Writer__chunk_indices; viz/mcap_index.py needs updating")
        self._Writer__chunk_indices = self.chunk_indexes = PackedChunkIndexes()
        for name in ("_Writer__statistics", "_Writer__chunk_builder", "_Writer__chunk_size"):
            if not hasattr(self, name):
                raise RuntimeError(f"mcap's Writer has no {name} any more; viz/mcap_index.py needs updating")
        builder = self._Writer__chunk_builder
        if builder is not None and not hasattr(getattr(builder, "record_writer", None), "_buffer"):
            raise RuntimeError("mcap's ChunkBuilder changed; viz/mcap_index.py needs updating")

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """``Writer.add_message``, the same bytes and the same bookkeeping, in one pass: the
        record packed with one ``struct`` call into the chunk in progress (mcap's builds a
        ``Message`` and writes it field by field: ~48 us a message, the recorder's largest
        cost at 200 vehicles; this ~6 us, measured in bench/bench_recorder.py)."""
        builder = self._Writer__chunk_builder
        if builder is None:                     # unchunked: mcap's own path
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._Writer__statistics
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if builder.num_messages == 0 or log_time < builder.message_start_time:
            builder.message_start_time = log_time
        if log_time > builder.message_end_time:
            builder.message_end_time = log_time
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = _PackedMessageIndex(channel_id=channel_id, records=[])
            builder.message_indices[channel_id] = index
        buf = builder.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        builder.num_messages += 1
        buf.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence,
                                     log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._Writer__chunk_size:
            self._Writer__maybe_finalize_chunk()
