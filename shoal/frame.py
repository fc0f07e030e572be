"""The compact binary coordination frame carried by an acoustic modem.

A WHOI Micromodem FSK frame holds 32 bytes, so the coordination frame must fit
in that. Layout (big-endian, 31 bytes):

    offset size field
    0      1    version (0xA1 = layout 1)
    1      8    sender id, ASCII [A-Za-z0-9_-], NUL-padded on the right
    9      4    sequence number, uint32
    13     8    stamp t_ns (sender's sim time at measurement), int64 >= 0
    21     8    gamma, float64, finite
    29     2    CRC-16/CCITT (init 0xFFFF) over bytes 0..28

``decode_frame`` is strict: wrong length, version, id, negative stamp, non-finite
gamma or a bad CRC raise ``FrameError`` with a short reason (``kind``) that callers
use as a counter name.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass

FRAME_VERSION = 0xA1
_BODY = struct.Struct(">B8sIqd")
_CRC = struct.Struct(">H")
FRAME_BYTES = _BODY.size + _CRC.size  # 31
MAX_MODEM_FRAME_BYTES = 32
_ID_CHARS = frozenset(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")
assert FRAME_BYTES <= MAX_MODEM_FRAME_BYTES


class FrameError(ValueError):
    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


@dataclass(frozen=True, slots=True)
class CoordFrame:
    src: str
    seq: int
    t_ns: int
    gamma: float


def encode_frame(frame: CoordFrame) -> bytes:
    src = frame.src.encode("ascii")
    if not 1 <= len(src) <= 8 or not set(src) <= _ID_CHARS:
        raise FrameError("bad_id", f"sender id {frame.src!r} does not fit the frame")
    if not 0 <= frame.seq < 2**32:
        raise FrameError("bad_seq", f"sequence {frame.seq} outside uint32")
    if not 0 <= frame.t_ns < 2**63:
        raise FrameError("bad_stamp", f"stamp {frame.t_ns} outside int64 >= 0")
    if not math.isfinite(frame.gamma):
        raise FrameError("bad_gamma", f"gamma {frame.gamma} is not finite")
    body = _BODY.pack(FRAME_VERSION, src, frame.seq, frame.t_ns, frame.gamma)
    return body + _CRC.pack(binascii.crc_hqx(body, 0xFFFF))


def decode_frame(data: bytes) -> CoordFrame:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise FrameError("bad_type", f"frame must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < FRAME_BYTES:
        raise FrameError("truncated", f"{len(data)} bytes, expected {FRAME_BYTES}")
    if len(data) > FRAME_BYTES:
        raise FrameError("oversized", f"{len(data)} bytes, expected {FRAME_BYTES}")
    body, (crc,) = data[: _BODY.size], _CRC.unpack(data[_BODY.size :])
    if binascii.crc_hqx(body, 0xFFFF) != crc:
        raise FrameError("bad_crc", "checksum mismatch")
    version, raw_id, seq, t_ns, gamma = _BODY.unpack(body)
    if version != FRAME_VERSION:
        raise FrameError("bad_version", f"version byte 0x{version:02X}")
    src = raw_id.rstrip(b"\x00")
    if not src or b"\x00" in src or not set(src) <= _ID_CHARS:
        raise FrameError("bad_id", f"sender id bytes {raw_id!r}")
    if t_ns < 0:
        raise FrameError("bad_stamp", f"negative stamp {t_ns}")
    if not math.isfinite(gamma):
        raise FrameError("bad_gamma", f"gamma {gamma} is not finite")
    return CoordFrame(src.decode("ascii"), seq, t_ns, gamma)
