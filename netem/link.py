"""The link layer above the MAC: stop-and-wait ARQ (``[channel.arq]``) and fragmentation
(``channel.fragment``), driven by ``netem.channel.AcousticChannel`` (ACOUSTICS.md and the
README's "Link layer").

- Fragmentation: a payload longer than the modem's largest frame is cut into
  k = ceil(n / max_frame_bytes) fragments, each a frame of its own (its own airtime, MAC
  wait and fate). Without ARQ fragment i + 1 is handed to the modem when fragment i leaves
  it. A receiver gets the message (one ``AcommsRx`` with the whole payload, at the arrival
  of its last fragment) only if every fragment arrives: (1 - p)^k with independent loss p.
  Off (the default), such a payload is ``too_long``, as before.
- Stop-and-wait ARQ: every receiver that gets a frame (or fragment) answers with an ack,
  a short frame of ``ack_bytes`` (plus the modem header) that goes through the same channel
  on the reverse link: the modem is busy for its airtime (refused if already on air:
  ``modem_busy``), half-duplex, outages, range, Bernoulli, burst and bit errors apply, and
  it can collide with other arrivals at the sender. The reverse link is modelled whether or
  not the topology lets the sender hear the receiver's own frames (a modem always listens
  for the acks it asked for), with the data frame's geometry (range, travel time, SNR: the
  channel is reciprocal and vehicles move little in a round trip). An ack reaches only the
  sender it answers: it does not interfere at third vehicles. A broadcast is acknowledged
  by each receiver the topology gave the sender when the frame was handed over: receiver
  r (in id order) acks ``r x ack_gap_s`` after the frame's last bit, so that the acks of
  one broadcast do not collide with each other. The sender repeats the frame (a new
  broadcast, heard by everyone again) while some receiver has not acked within the
  timeout, up to ``retries`` times; a receiver that already has the frame drops the copy
  as ``duplicate`` and acks again. Each (frame, receiver) then gets one ``ArqOutcome``:
  ``acked`` after k transmissions, ``failed``, or ``abandoned`` (below). After a failed
  fragment the sender goes on with the next one (the other receivers may still complete
  the message; the one that missed it cannot). With Bernoulli
  loss p on every frame a receiver gets the frame with probability 1 - p^(N+1) after N
  retries (it misses it only if every transmission is lost), whatever happens to the acks.
- One message at a time per sender: a new frame handed to the modem while an older one is
  still being fragmented or repeated replaces it (its remaining receivers' outcome is
  ``abandoned``), as TDMA supersedes a frame waiting for its slot: coordination data only
  grow stale. A repetition or the next fragment waits for the sender's modem to be free.

Random draws: transmission a of fragment f of frame seq draws with counter
seq + a 2^32 + f 2^44 on the data link's streams, so the first transmission of an
unfragmented frame draws exactly as without the link layer; acks draw on streams of their
own (``ack_bernoulli``, ...; ``netem.loss.Link``) and have a Gilbert-Elliott chain of their
own. Repetitions move the data link's chain as any frame does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shoal.clock import s_to_ns
from shoal.modems import DEFAULT_TDMA_RANGE_M, SLOWEST_WATER_MPS
from shoal.scenario import ArqCfg, ChannelCfg

ATTEMPT_SHIFT = 32
FRAGMENT_SHIFT = 44
MAX_FRAGMENTS = 1 << 20


def draw_counter(seq: int, attempt: int, fragment: int) -> int:
    """The counter of one transmission's draws (seq < 2^32, attempt < 2^12)."""
    return seq | (attempt << ATTEMPT_SHIFT) | (fragment << FRAGMENT_SHIFT)


def fragments_of(frame: bytes, max_frame_bytes: int) -> list[bytes]:
    """``frame`` cut into pieces of at most ``max_frame_bytes`` (one piece when it fits)."""
    if len(frame) <= max_frame_bytes:
        return [frame]
    return [frame[i:i + max_frame_bytes] for i in range(0, len(frame), max_frame_bytes)]


def timeout_ns(cfg: ChannelCfg, arq: ArqCfg, payload_bytes: int, n_receivers: int) -> int:
    """How long the sender waits for every ack from the start of a transmission: ``timeout_s``,
    or the round trip to the farthest receiver the channel allows (``max_range_m``, else
    ``mac.max_range_m``, else 1500 m, at the slowest sound speed when it varies): airtime,
    latency and propagation both ways, the acks one after the other, and ``mac.guard_s``."""
    if arq.timeout_s is not None:
        return s_to_ns(arq.timeout_s)
    reach = cfg.max_range_m or cfg.mac.max_range_m or DEFAULT_TDMA_RANGE_M
    c = cfg.sound_speed.c_mps if cfg.sound_speed.model == "constant" else SLOWEST_WATER_MPS
    one_way = cfg.latency_s + (reach / c if cfg.propagation else 0.0)
    ack_air = cfg.modem.airtime_s(arq.ack_bytes)
    return s_to_ns(cfg.modem.airtime_s(payload_bytes) + 2 * one_way
                   + max(0, n_receivers - 1) * ack_gap_s(cfg, arq) + ack_air + cfg.mac.guard_s)


def ack_gap_s(cfg: ChannelCfg, arq: ArqCfg) -> float:
    """Between the acks of one broadcast's receivers: ``ack_gap_s``, or an ack's airtime + guard."""
    if arq.ack_gap_s is not None:
        return arq.ack_gap_s
    return cfg.modem.airtime_s(arq.ack_bytes) + cfg.mac.guard_s


@dataclass(slots=True, eq=False)
class Session:
    """One sender's message on the link layer: its fragments, the transmission under way
    and the receivers whose ack it still waits for."""

    src: str
    seq: int
    t_tx_ns: int
    frame: bytes
    pieces: list[bytes]
    positions: dict | None
    receivers: list[str]
    arq: ArqCfg | None                # as when the frame was handed over (a reconfigure leaves it)
    timeout_ns: list[int] = field(default_factory=list)    # per fragment (ARQ)
    gap_ns: int = 0
    fragment: int = 0
    attempt: int = 0
    pending: set[str] = field(default_factory=set)
    alive: bool = True

    @property
    def k(self) -> int:
        return len(self.pieces)

    def rank(self, dst: str) -> int:
        try:
            return self.receivers.index(dst)
        except ValueError:
            return len(self.receivers)


@dataclass(slots=True, eq=False)
class Tag:
    """What a link-layer frame is: its session, fragment and transmission; ``acker`` set for an ack."""

    session: Session
    fragment: int
    attempt: int
    acker: str | None = None
