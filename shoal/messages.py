"""Typed, frozen messages and their codecs.

Every message is a ``msgspec.Struct`` with a versioned type tag in the field
``type`` (``"nav/1"``, ...). On the bus messages travel as msgpack; in MCAP as JSON
with a JSON Schema per channel, so recordings open in Foxglove as well as in
``shoal analyze``. Decoding is strict: wrong types, missing fields, unknown tags and
non-finite floats are rejected with ``DecodeError`` (callers count rejections).

Frames on the acoustic channel are *not* these structs: a modem carries the compact
binary frame of ``shoal.frame``; ``AcommsTx``/``AcommsRx`` wrap it with metadata.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

# Every float on the bus is finite: the bounds reject NaN (comparisons fail) and
# +-inf inside msgspec's C decoder, at no measurable cost, and the JSON Schema
# states them. (A Python pass over the fields cost 3 us per message, measured.)
Finite = Annotated[float, msgspec.Meta(ge=-1e300, le=1e300)]
Vec3 = tuple[Finite, Finite, Finite]
Quat = tuple[Finite, Finite, Finite, Finite]
NonNegInt = Annotated[int, msgspec.Meta(ge=0)]
VehicleId = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_-]{1,8}$")]


class Message(msgspec.Struct, frozen=True, tag_field="type", forbid_unknown_fields=True):
    """Base of every message on the bus."""


class Nav(Message, tag="nav/1"):
    """Ground-truth navigation state of one vehicle at ``t_ns`` (NED, SI units)."""

    t_ns: NonNegInt
    vehicle_id: VehicleId
    position_m: Vec3                 # NED x (north), y (east), z (down), of the CG
    quaternion: Quat                 # unit (w, x, y, z), body -> NED
    rpy_rad: Vec3                    # roll, pitch, yaw: for humans only, derived from quaternion
    velocity_mps: Vec3               # body-frame linear velocity (u, v, w)
    omega_radps: Vec3                # body-frame angular velocity (p, q, r)
    gamma: Finite                     # coordination state (path parameter)
    gamma_dot: Finite                 # commanded rate v_r
    e_m: Vec3                        # path-following error e (body frame)
    e_norm_m: Finite                  # |e|
    path_point_m: Vec3               # p_d(gamma), the point being chased
    tau: Vec3                        # applied (tau_u [N], tau_q [N m], tau_r [N m])
    neighbours_active: NonNegInt     # |N_i(t)|


class AcommsTx(Message, tag="acomms_tx/1"):
    """A frame handed to the sender's modem at ``t_ns``."""

    t_ns: NonNegInt
    vehicle_id: VehicleId
    frame: bytes


class AcommsRx(Message, tag="acomms_rx/1"):
    """A frame received by ``vehicle_id`` at ``t_ns`` (its arrival time)."""

    t_ns: NonNegInt
    vehicle_id: VehicleId
    src: VehicleId
    seq: NonNegInt
    t_tx_ns: NonNegInt
    travel_s: Finite
    range_m: Finite | None           # slant range at transmit, when geometry is known
    frame: bytes


Fate = Literal["delivered", "dropped"]


class ChannelEvent(Message, tag="channel_event/1"):
    """The fate of one (frame, receiver) pair.

    ``t_ns`` is when the fate became final: the transmit time for drops decided at
    the sender, the arrival time for deliveries.
    """

    t_ns: NonNegInt
    src: VehicleId
    dst: VehicleId
    seq: NonNegInt
    t_tx_ns: NonNegInt
    fate: Fate
    reason: str | None = None        # set for drops: "outage", "bernoulli", ...
    t_rx_ns: int | None = None       # set for deliveries
    range_m: Finite | None = None


MESSAGE_TYPES: tuple[type[Message], ...] = (Nav, AcommsTx, AcommsRx, ChannelEvent)
AnyMessage = Nav | AcommsTx | AcommsRx | ChannelEvent


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type."""


_mp_enc = msgspec.msgpack.Encoder()
_json_enc = msgspec.json.Encoder()
_mp_dec = {t: msgspec.msgpack.Decoder(t) for t in MESSAGE_TYPES}
_mp_dec_any = msgspec.msgpack.Decoder(AnyMessage)
_json_dec = {t: msgspec.json.Decoder(t) for t in MESSAGE_TYPES}
_json_dec_any = msgspec.json.Decoder(AnyMessage)


def encode(msg: Message) -> bytes:
    """msgpack, for the bus."""
    return _mp_enc.encode(msg)


def encode_json(msg: Message) -> bytes:
    """JSON, for MCAP."""
    return _json_enc.encode(msg)


def decode(data: bytes, kind: type[Message] | None = None) -> AnyMessage:
    """Strict msgpack decode; ``kind`` restricts the accepted type."""
    try:
        msg = (_mp_dec[kind] if kind else _mp_dec_any).decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(str(exc)) from None
    return msg


def decode_json(data: bytes, kind: type[Message] | None = None) -> AnyMessage:
    try:
        msg = (_json_dec[kind] if kind else _json_dec_any).decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(str(exc)) from None
    return msg


def json_schema(kind: type[Message]) -> dict:
    """JSON Schema (draft 2020-12) of one message type, self-contained."""
    return msgspec.json.schema(kind)


def schema_name(kind: type[Message]) -> str:
    return f"shoal.{kind.__name__}"
