"""The acoustic channel, pure and seeded (ACOUSTICS.md).

For every transmitted frame and every receiver that hears its sender (the
topology), the channel decides one fate: delivered at time T with metadata, or
dropped with a reason. Nothing here reads a clock: time is passed in.

Timing of one frame::

    t_start   = t_tx (ALOHA) or the sender's next TDMA slot
    airtime   = preamble + 8 (header + payload) / bit rate
    t_arrival = t_start + latency + range / c + airtime
    receiver busy from t_arrival - airtime to t_arrival

Fates decided at transmit, in this order (the first that applies names the drop):
``too_long`` (longer than the modem's frame), ``modem_busy`` (the sender's modem is
still on air or already has a frame waiting for its slot: refused, not queued),
``out_of_range``, ``outage`` (periodic and explicit windows, fleet-wide or per link),
``bernoulli``, ``burst`` (Gilbert-Elliott per directed link, rates in time),
``bit_errors`` (SNR -> BER -> PER). With TDMA a frame still waiting for its slot when
a newer one comes is ``superseded`` (reported at its would-be arrival). Fates decided
at arrival, once every frame that could overlap it has been submitted: ``half_duplex``
(the receiver was transmitting),
``collision`` (another arrival overlapped at the receiver, within interference range:
both lost in ``drop`` mode; in ``sinr`` mode the interferers' received power is added
to the noise and the PER decides).

Random draws are counter-based (``netem.rng``): a fate never depends on the order in
which frames reach the channel, only on (seed, process, link, sequence number).
Gilbert-Elliott states evolve per directed link in that link's own frame order.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from dataclasses import dataclass, field

from netem import physics
from shoal import messages as m
from shoal.clock import s_to_ns
from shoal.modems import tdma_slot_s
from shoal.rng import name_key, stream_base, uniform2_at, uniform_at
from shoal.scenario import ChannelCfg

Vec3 = tuple[float, float, float]
Event = m.ChannelEvent
assert Event.__struct_fields__ == ("t_ns", "src", "dst", "seq", "t_tx_ns", "fate", "reason", "t_rx_ns",
                                   "range_m", "snr_db", "t_start_ns", "airtime_s")
PRUNE_SLACK_NS = 250_000_000     # sim time: a live netem sees frames a few ms (x rtf) late


@dataclass(slots=True)
class ChannelStats:
    frames: int = 0
    delivered: int = 0
    dropped: Counter = field(default_factory=Counter)


class _Link:
    """Per directed link: the bases of its random streams and its Gilbert-Elliott state."""

    __slots__ = ("bernoulli", "burst", "bit_errors", "bad", "at_ns")

    def __init__(self, seed: int, src: str, dst: str) -> None:
        for stream in ("bernoulli", "burst", "bit_errors"):
            setattr(self, stream, stream_base(seed, name_key(stream, src, dst)))
        self.bad: bool | None = None
        self.at_ns = 0


@dataclass(slots=True)
class _Reception:
    src: str
    dst: str
    seq: int
    t_tx_ns: int
    t_start_ns: int
    t_begin_ns: int              # first bit at the receiver
    t_arrival_ns: int            # last bit at the receiver
    range_m: float | None
    travel_s: float
    power_db: float | None       # received level, dB re uPa (SNR chain on)
    power_lin: float             # the same in linear units (0 when unknown)
    snr_db: float | None
    frame: bytes
    airtime_s: float
    fate: str | None = None      # a drop already decided at transmit (the frame still radiates)


def sound_speed_mps(cfg, depth_m: float) -> float:
    ss = cfg.sound_speed
    if ss.model == "constant":
        return ss.c_mps
    depth = max(0.0, depth_m)
    if ss.model == "mackenzie":
        return physics.mackenzie_mps(ss.temperature_c, ss.salinity_psu, depth)
    return physics.teos10_mps(ss.temperature_c, ss.salinity_psu, depth, ss.latitude_deg)


class AcousticChannel:
    def __init__(self, cfg: ChannelCfg, hears: dict[str, list[str]], seed: int) -> None:
        self.seed = seed
        self._receivers: dict[str, list[str]] = {}
        self._queue: list[tuple[int, int, _Reception]] = []
        self._order = 0
        self._keys: dict[tuple[str, str, str], int] = {}
        self._links: dict[tuple[str, str], _Link] = {}
        self._tx_busy_until: dict[str, int] = {}
        self._waiting: dict[str, tuple[int, list[_Reception]]] = {}   # TDMA: frame awaiting its slot
        self._tx_intervals: dict[str, list[tuple[int, int]]] = {}     # for half-duplex
        self._energy: dict[str, list[_Reception]] = {}                # arrivals per receiver
        self.stats = ChannelStats()
        self.configure(cfg)
        self.set_topology(hears)

    # -- configuration ----------------------------------------------------------------
    def configure(self, cfg: ChannelCfg) -> None:
        """(Re)configure the channel; frames already in flight keep their fates."""
        self.cfg = cfg
        self.modem = cfg.modem
        self._airtime: dict[int, tuple[float, int]] = {}
        self.latency_ns = s_to_ns(cfg.latency_s)
        self.max_range_m = cfg.max_range_m
        o = cfg.outage
        if o is not None and o.down_fraction > 0:
            self._period_ns = s_to_ns(o.period_s)
            self._up_ns = s_to_ns(o.period_s * (1.0 - o.down_fraction))
            self._phase_ns = s_to_ns(o.phase_s)
            self._outage_links = None if o.links is None else {tuple(link) for link in o.links}
        else:
            self._period_ns = 0
        self._windows = [(s_to_ns(w.start_s), s_to_ns(w.end_s),
                          None if w.links is None else {tuple(link) for link in w.links})
                         for w in cfg.outage_windows]
        self._p_loss = cfg.bernoulli.p
        self._burst = cfg.burst
        self._snr = cfg.snr
        md = self.modem
        if self._snr is not None:
            self._noise_db = physics.noise_level_db(md.center_khz, md.bandwidth_khz * 1e3,
                                                    self._snr.shipping, self._snr.wind_mps)
            self._alpha = physics.thorp_db_per_km(md.center_khz) / 1000.0
            self._noise_lin = 10 ** (self._noise_db / 10)
            self._ebn0_offset = 0.0 if md.bitrate_bps is None else \
                10 * math.log10(md.bandwidth_khz * 1e3 / md.bitrate_bps)
        self._tdma = cfg.mac.kind == "tdma"
        if self._tdma:
            self.slot_ns = s_to_ns(tdma_slot_s(cfg))
        self._needs_arrival_check = cfg.collisions != "none" or cfg.half_duplex
        self._ir_m = cfg.interference_range_m
        self._c_const = cfg.sound_speed.c_mps if cfg.sound_speed.model == "constant" else None
        self._c_cache: dict[int, float] = {}

    def set_topology(self, hears: dict[str, list[str]]) -> None:
        """``hears[dst]`` lists the senders ``dst`` receives from."""
        receivers: dict[str, list[str]] = {}
        for dst in sorted(hears):
            for src in hears[dst]:
                receivers.setdefault(src, []).append(dst)
        self._receivers = receivers
        self._slot_order = sorted(set(hears) | set(receivers))

    def receivers_of(self, src: str) -> list[str]:
        return list(self._receivers.get(src, ()))

    @property
    def cycle_ns(self) -> int:
        return self.slot_ns * max(1, len(self._slot_order)) if self._tdma else 0

    # -- loss processes -------------------------------------------------------------
    def link_up(self, src: str, dst: str, t_ns: int) -> bool:
        if (self._period_ns and (self._outage_links is None or (src, dst) in self._outage_links)
                and (t_ns - self._phase_ns) % self._period_ns >= self._up_ns):
            return False
        for start, end, links in self._windows:
            if start <= t_ns < end and (links is None or (src, dst) in links):
                return False
        return True

    def _link(self, src: str, dst: str) -> _Link:
        link = self._links.get((src, dst))
        if link is None:
            link = self._links[(src, dst)] = _Link(self.seed, src, dst)
        return link

    def _speed(self, depth_m: float) -> float:
        """Sound speed at a depth, memoised to 0.1 m (Mackenzie varies 0.0016 m/s per 0.1 m)."""
        key = int(depth_m * 10.0 + 0.5)
        c = self._c_cache.get(key)
        if c is None:
            c = self._c_cache[key] = sound_speed_mps(self.cfg, key / 10.0)
        return c

    def _burst_loss(self, link: _Link, seq: int, t_ns: int) -> bool:
        b = self._burst
        u, u_loss = uniform2_at(link.burst, seq)       # state transition, then loss
        if link.bad is None:      # first frame on the link: the steady state
            bad = u < b.p_gb_per_s / (b.p_gb_per_s + b.p_bg_per_s)
        else:
            bad = link.bad
            dt = max(0, t_ns - link.at_ns) * 1e-9
            stay = (physics.ge_stay_bad if bad else physics.ge_stay_good)(b.p_gb_per_s, b.p_bg_per_s, dt)
            if u >= stay:
                bad = not bad
        link.bad, link.at_ns = bad, t_ns
        return u_loss < (b.loss_bad if bad else b.loss_good)

    def _per(self, snr_db: float, n_bytes: int) -> float:
        ebn0 = snr_db + self._ebn0_offset
        return physics.per(physics.ber(ebn0, self.modem.modulation), n_bytes)

    # -- MAC ----------------------------------------------------------------------------
    def _start_time(self, src: str, t_tx: int) -> int | None:
        """When the modem starts transmitting, or None when it refuses the frame.

        ALOHA: at once, unless the modem is still on air (refused: ``modem_busy``).
        TDMA: at the sender's next slot once the modem is free; a frame still waiting
        for its slot is superseded by the newer one (fresher gamma), which takes it.
        """
        waiting = self._waiting.get(src)
        if waiting is not None and waiting[0] > t_tx:
            t_start, recs = waiting
            for rec in recs:
                rec.fate = "superseded"
            self._waiting.pop(src)
            return t_start
        busy = self._tx_busy_until.get(src, -1)
        if not self._tdma:
            return None if busy > t_tx else t_tx
        try:
            index = self._slot_order.index(src)
        except ValueError:
            self._slot_order.append(src)
            index = len(self._slot_order) - 1
        cycle, offset = self.cycle_ns, index * self.slot_ns
        earliest = max(t_tx, busy)
        k = -(-(earliest - offset) // cycle)
        return k * cycle + offset

    # -- submit / due -------------------------------------------------------------------
    def _drop(self, src, dst, seq, t_tx, reason, rng=None, snr=None, t_start=None) -> m.ChannelEvent:
        self.stats.dropped[reason] += 1
        return m.ChannelEvent(t_ns=t_tx, src=src, dst=dst, seq=seq, t_tx_ns=t_tx, fate="dropped",
                              reason=reason, range_m=rng, snr_db=snr, t_start_ns=t_start)

    def submit(
        self, src: str, seq: int, t_tx_ns: int, frame: bytes,
        positions: dict[str, Vec3] | None = None,
    ) -> list[m.ChannelEvent]:
        """Decide what can be decided at transmit; queue the rest for ``due``.

        Returns the drops decided now (their fate is final at transmit).
        """
        self.stats.frames += 1
        receivers = self._receivers.get(src, ())
        md = self.modem
        if len(frame) > md.max_frame_bytes:
            return [self._drop(src, dst, seq, t_tx_ns, "too_long") for dst in receivers]
        t_start = self._start_time(src, t_tx_ns)
        if t_start is None:
            return [self._drop(src, dst, seq, t_tx_ns, "modem_busy") for dst in receivers]
        air = self._airtime.get(len(frame))
        if air is None:
            air_s = md.airtime_s(len(frame))
            air = self._airtime[len(frame)] = (air_s, s_to_ns(air_s))
        air_s, air_ns = air
        self._tx_busy_until[src] = t_start + air_ns
        if self.cfg.half_duplex:
            self._tx_intervals.setdefault(src, []).append((t_start, t_start + air_ns))
        src_pos = positions.get(src) if positions else None
        events: list[m.ChannelEvent] = []
        waiting: list[_Reception] = []
        if self._tdma and t_start > t_tx_ns:
            self._waiting[src] = (t_start, waiting)
        nbytes = md.header_bytes + len(frame)
        cols = self._physics_scalar(src, receivers, src_pos, positions, seq, t_start, nbytes)
        needs_check, energy, queue, dropped = self._needs_arrival_check, self._energy, self._queue, \
            self.stats.dropped
        latency_ns, order = self.latency_ns, self._order
        for dst, rng, early, power, snr, reason, travel_s in zip(receivers, *cols, strict=True):
            if early is not None:      # no signal reaches the receiver at all
                events.append(self._drop(src, dst, seq, t_tx_ns, early, rng, t_start=t_start))
                continue
            t_arr = t_start + latency_ns + int(round((travel_s + air_s) * 1e9))
            rec = _Reception(src, dst, seq, t_tx_ns, t_start, t_arr - air_ns, t_arr, rng, travel_s, power,
                             10 ** (power / 10) if needs_check and power is not None else 0.0, snr, frame,
                             air_s, reason)
            if needs_check:
                e = energy.get(dst)
                if e is None:
                    energy[dst] = [rec]
                else:
                    e.append(rec)
            if reason is not None:
                dropped[reason] += 1
                events.append(Event(t_tx_ns, src, dst, seq, t_tx_ns, "dropped", reason, None, rng, snr,
                                    t_start, air_s))
                continue
            waiting.append(rec)
            heapq.heappush(queue, (t_arr, order, rec))
            order += 1
        self._order = order
        return events

    def _physics_scalar(self, src, receivers, src_pos, positions, seq, t_start, nbytes):
        """Per receiver: range, a drop that leaves no signal (out of range, outage), level,
        SNR, a loss drawn at transmit, travel time. Plain floats."""
        links, link_of = self._links, self._link
        max_range, outages = self.max_range_m, bool(self._period_ns or self._windows)
        p_loss, burst, snr_cfg = self._p_loss, self._burst, self._snr
        plain_bit_errors = snr_cfg is not None and self.cfg.collisions != "sinr"
        propagation, c_const = self.cfg.propagation, self._c_const
        if snr_cfg is not None:
            md = self.modem
            sl, k10, alpha, noise_db = md.source_level_db, snr_cfg.spreading_k * 10.0, self._alpha, \
                self._noise_db
        sqrt, log10 = math.sqrt, math.log10
        out = tuple([] for _ in range(6))
        rngs, earlies, powers, snrs, reasons, travels = out
        for dst in receivers:
            dst_pos = positions.get(dst) if positions else None
            rng = power = snr = reason = None
            travel_s = 0.0
            if src_pos and dst_pos:
                dx, dy, dz = dst_pos[0] - src_pos[0], dst_pos[1] - src_pos[1], dst_pos[2] - src_pos[2]
                rng = sqrt(dx * dx + dy * dy + dz * dz)
            early = None
            if rng is not None and max_range is not None and rng > max_range:
                early = "out_of_range"
            elif outages and not self.link_up(src, dst, t_start):
                early = "outage"
            else:
                if snr_cfg is not None and rng is not None:
                    r = rng if rng > 1.0 else 1.0
                    power = sl - (k10 * log10(r) + alpha * r)
                    snr = power - noise_db
                link = links.get((src, dst)) or link_of(src, dst)
                if p_loss > 0.0 and uniform_at(link.bernoulli, seq) < p_loss:
                    reason = "bernoulli"
                elif burst is not None and self._burst_loss(link, seq, t_start):
                    reason = "burst"
                elif plain_bit_errors and snr is not None and \
                        uniform_at(link.bit_errors, seq) < self._per(snr, nbytes):
                    reason = "bit_errors"
                if rng is not None and propagation:
                    travel_s = rng / (c_const or self._speed(0.5 * (src_pos[2] + dst_pos[2])))
            rngs.append(rng)
            earlies.append(early)
            powers.append(power)
            snrs.append(snr)
            reasons.append(reason)
            travels.append(travel_s)
        return out

    def safe_release_ns(self, now_ns: int, wanted_ns: int) -> int:
        """How far ahead deliveries may be released. With collisions or half-duplex a
        fate depends on frames not sent yet; frames sent after ``now`` arrive no earlier
        than ``now + latency``, so deliveries up to there are final."""
        return min(wanted_ns, now_ns + self.latency_ns) if self._needs_arrival_check else wanted_ns

    def _arrival_fate(self, rec: _Reception) -> str | None:
        begin, end = rec.t_begin_ns, rec.t_arrival_ns
        if self.cfg.half_duplex:
            for a, b in self._tx_intervals.get(rec.dst, ()):
                if a < end and b > begin:
                    return "half_duplex"
        mode = self.cfg.collisions
        if mode == "none":
            return None
        src, ir = rec.src, self._ir_m
        interferers = [o for o in self._energy.get(rec.dst, ())
                       if o.t_begin_ns < end and o.t_arrival_ns > begin and o.src != src
                       and o.fate != "superseded" and (ir is None or o.range_m is None or o.range_m <= ir)]
        if mode == "drop" or rec.power_db is None:
            return "collision" if interferers else None
        # sinr: the interferers' received power added to the noise
        i_lin = 0.0
        for o in interferers:
            i_lin += o.power_lin
        sinr = rec.power_db - 10 * math.log10(self._noise_lin + i_lin)
        if uniform_at(self._link(rec.src, rec.dst).bit_errors, rec.seq) < self._per(
                sinr, self.modem.header_bytes + len(rec.frame)):
            return "collision" if interferers else "bit_errors"
        return None

    def due(self, t_ns: int) -> list[tuple[m.AcommsRx, m.ChannelEvent]]:
        """Deliveries whose arrival time is at or before ``t_ns``, in arrival order
        (arrival-time drops come out as events with ``rx`` None)."""
        out = []
        q, pop, arrival_fate = self._queue, heapq.heappop, self._arrival_fate
        check = self._needs_arrival_check
        while q and q[0][0] <= t_ns:
            rec = pop(q)[2]
            reason = rec.fate if rec.fate == "superseded" else (arrival_fate(rec) if check else None)
            # positional construction (field order of ChannelEvent): ~2x faster than keywords
            if reason is not None:
                self.stats.dropped[reason] += 1
                out.append((None, Event(rec.t_arrival_ns, rec.src, rec.dst, rec.seq, rec.t_tx_ns,
                                        "dropped", reason, None, rec.range_m, rec.snr_db, rec.t_start_ns,
                                        rec.airtime_s)))
                continue
            self.stats.delivered += 1
            rx = m.AcommsRx(rec.t_arrival_ns, rec.dst, rec.src, rec.seq, rec.t_tx_ns, rec.travel_s,
                            rec.range_m, rec.frame, rec.snr_db)
            out.append((rx, Event(rec.t_arrival_ns, rec.src, rec.dst, rec.seq, rec.t_tx_ns, "delivered",
                                  None, rec.t_arrival_ns, rec.range_m, rec.snr_db, rec.t_start_ns,
                                  rec.airtime_s)))
        if self._needs_arrival_check and out:
            self._prune(t_ns)
        return out

    def _prune(self, t_ns: int) -> None:
        """Forget arrivals and transmissions that can no longer overlap anything: pending
        receptions begin at or after the earliest pending begin, and frames not yet sent
        begin after now (less some slack for a live netem's transport)."""
        earliest = self._queue[0][2].t_begin_ns if self._queue else t_ns
        horizon = min(earliest, t_ns) - PRUNE_SLACK_NS
        for dst, recs in self._energy.items():
            if recs and recs[0].t_arrival_ns < horizon:
                self._energy[dst] = [r for r in recs if r.t_arrival_ns >= horizon]
        for src, iv in self._tx_intervals.items():
            if iv and iv[0][1] < horizon:
                self._tx_intervals[src] = [x for x in iv if x[1] >= horizon]

    def next_due_ns(self) -> int | None:
        return self._queue[0][0] if self._queue else None

    @property
    def pending(self) -> int:
        return len(self._queue)
