"""The acoustic channel, pure and seeded (ACOUSTICS.md): ``submit`` frames, collect fates.

For every transmitted frame and every receiver that hears its sender (the
topology), the channel decides one fate: delivered at time T with metadata, or
dropped with a reason. Nothing here reads a clock: time is passed in. The medium is
opaque: a frame is bytes with a sequence number given alongside; only its length
matters.

Timing of one frame::

    t_start   = t_tx (ALOHA) or the sender's next TDMA slot        (netem.mac)
    airtime   = preamble + 8 (header + payload) / bit rate          (shoal.modems)
    t_arrival = t_start + latency + range / c + airtime
    receiver busy from t_arrival - airtime to t_arrival

Fates decided at transmit, in this order (the first that applies names the drop):
``too_long`` (longer than the modem's frame), ``modem_busy`` (the sender's modem is
still on air: refused, not queued; ``netem.mac``), ``out_of_range``, ``outage``,
``bernoulli``, ``burst``, ``bit_errors`` (``netem.loss``). With TDMA a frame still
waiting for its slot when a newer one comes is ``superseded`` (``netem.mac``; reported
at its would-be arrival; it never radiates, so even its receptions lost at transmit
interfere with nothing). Fates decided at arrival, once every frame that could
overlap it has been submitted: ``half_duplex``, ``collision``, ``bit_errors`` with the
SINR (``netem.interference``).

Each fate is decided once, by one piece of code: a plain-Python loop over the
receivers. (A numpy batch path for frames with many receivers made the same
decisions a second time. Without it, bench/bench_channel.py's 50 vehicles hearing 49
each run as fast, ~120 000 full-physics fates/s either way, and the paper abstraction
faster, 700 000 -> 1 000 000, since the outage schedule is asked once per frame.)
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from dataclasses import dataclass, field

from netem import physics
from netem.interference import Interference, Reception
from netem.loss import EVERYONE, NOBODY, Link, LinkBudget, Losses, Outages
from netem.mac import SUPERSEDED, Mac
from shoal import messages as m
from shoal.clock import s_to_ns
from shoal.scenario import ChannelCfg

Vec3 = tuple[float, float, float]
END_NS = 2**63 - 1                       # after every arrival
Event = m.ChannelEvent
# events are built positionally below (twice as fast as keywords): pin the field order
assert Event.__struct_fields__ == ("t_ns", "src", "dst", "seq", "t_tx_ns", "fate", "reason", "t_rx_ns",
                                   "range_m", "snr_db", "t_start_ns", "airtime_s")


@dataclass(slots=True)
class ChannelStats:
    frames: int = 0
    delivered: int = 0
    dropped: Counter = field(default_factory=Counter)


def sound_speed_mps(cfg: ChannelCfg, depth_m: float) -> float:
    ss = cfg.sound_speed
    if ss.model == "constant":
        return ss.c_mps
    depth = max(0.0, depth_m)
    if ss.model == "mackenzie":
        return physics.mackenzie_mps(ss.temperature_c, ss.salinity_psu, depth)
    return physics.teos10_mps(ss.temperature_c, ss.salinity_psu, depth, ss.latitude_deg)


class AcousticChannel:
    def __init__(self, cfg: ChannelCfg, hears: dict[str, list[str]], seed: int, ocean=None) -> None:
        self.seed = seed
        self.ocean = ocean                  # shoal.ocean.OceanCfg: propagation = "bellhop"
        self._receivers: dict[str, list[str]] = {}
        self._fanout: dict[str, list[tuple[str, Link]]] = {}
        self._links: dict[tuple[str, str], Link] = {}
        self._queue: list[tuple[int, int, Reception]] = []
        self._order = 0                     # ties in arrival time leave in submission order
        self._max_air_ns = 0                # the longest frame on air so far (outlives configure)
        self.stats = ChannelStats()
        # the two parts with state: who is on air, what is arriving where
        self.mac = Mac(cfg, list(hears))
        self.interference = Interference(cfg, None)
        self.configure(cfg)
        self.set_topology(hears)

    # -- configuration ----------------------------------------------------------------
    def configure(self, cfg: ChannelCfg) -> None:
        """(Re)configure the channel; frames already in flight keep their times."""
        self.cfg = cfg
        self.modem = cfg.modem
        self._airtime: dict[int, tuple[float, int]] = {}
        self.latency_ns = s_to_ns(cfg.latency_s)
        self.budget = LinkBudget(cfg.modem, cfg.snr) if cfg.snr is not None else None
        self.outages = Outages(cfg.outage, cfg.outage_windows)
        self.losses = Losses(cfg, self.budget)
        self.mac.configure(cfg)                  # both keep what is on air and arriving
        self.interference.configure(cfg, self.budget)
        self._c_const = cfg.sound_speed.c_mps if cfg.sound_speed.model == "constant" else None
        self._c_cache: dict[int, float] = {}
        self.table = None                   # the BELLHOP table (netem.bellhop), when asked for
        if cfg.propagation == "bellhop":
            from netem import bellhop
            self.table = bellhop.channel_table(cfg, self.ocean)
        self._sl_lin = 10 ** (cfg.modem.source_level_db / 10)

    def set_topology(self, hears: dict[str, list[str]]) -> None:
        """``hears[dst]`` lists the senders ``dst`` receives from."""
        receivers: dict[str, list[str]] = {}
        for dst in sorted(hears):
            for src in hears[dst]:
                receivers.setdefault(src, []).append(dst)
        self._receivers = receivers
        self._fanout = {}
        self.mac.set_stations(list(set(hears) | set(receivers)))

    def receivers_of(self, src: str) -> list[str]:
        return list(self._receivers.get(src, ()))

    @property
    def slot_ns(self) -> int:
        return self.mac.slot_ns

    @property
    def cycle_ns(self) -> int:
        return self.mac.cycle_ns

    def link_up(self, src: str, dst: str, t_ns: int) -> bool:
        return self.outages.link_up(src, dst, t_ns)

    def _fan_out(self, src: str) -> list[tuple[str, Link]]:
        """``src``'s receivers with their links (a link's state outlives topology changes)."""
        out = []
        for dst in self._receivers.get(src, ()):
            link = self._links.get((src, dst))
            if link is None:
                link = self._links[(src, dst)] = Link(self.seed, src, dst)
            out.append((dst, link))
        self._fanout[src] = out
        return out

    def _speed(self, depth_m: float) -> float:
        """Sound speed at a depth, memoised to 0.1 m (Mackenzie varies 0.0016 m/s per 0.1 m)."""
        key = int(depth_m * 10.0 + 0.5)
        c = self._c_cache.get(key)
        if c is None:
            c = self._c_cache[key] = sound_speed_mps(self.cfg, key / 10.0)
        return c

    # -- submit / due -------------------------------------------------------------------
    def _drop_all(self, src: str, seq: int, t_tx_ns: int, reason: str) -> list[m.ChannelEvent]:
        receivers = self._receivers.get(src, ())
        if receivers:            # (a Counter keeps a key incremented by 0)
            self.stats.dropped[reason] += len(receivers)
        return [Event(t_tx_ns, src, dst, seq, t_tx_ns, "dropped", reason) for dst in receivers]

    def submit(
        self, src: str, seq: int, t_tx_ns: int, frame: bytes,
        positions: dict[str, Vec3] | None = None,
    ) -> list[m.ChannelEvent]:
        """Decide what can be decided at transmit; queue the rest for ``due``.

        Returns the drops decided now (their fate is final at transmit).
        """
        self.stats.frames += 1
        md = self.modem
        n = len(frame)
        if n > md.max_frame_bytes:
            return self._drop_all(src, seq, t_tx_ns, "too_long")
        mac = self.mac
        t_start = mac.start_ns(src, t_tx_ns)
        if t_start is None:
            return self._drop_all(src, seq, t_tx_ns, "modem_busy")
        air = self._airtime.get(n)
        if air is None:
            air_s = md.airtime_s(n)
            air = self._airtime[n] = (air_s, s_to_ns(air_s))
            self._max_air_ns = max(self._max_air_ns, air[1])
        air_s, air_ns = air
        waiting = mac.on_air(src, t_tx_ns, t_start, air_ns)
        interference = self.interference
        if interference.half_duplex:
            interference.transmitting(src, t_start, t_start + air_ns)

        fanout = self._fanout.get(src)
        if fanout is None:
            fanout = self._fan_out(src)
        src_pos = positions.get(src) if positions else None
        max_range = self.cfg.max_range_m
        down = self.outages.down(src, t_start) if self.outages.active else NOBODY
        budget, losses = self.budget, self.losses
        lossy = losses.active
        propagation, c_const, speed = self.cfg.propagation, self._c_const, self._speed
        check, sinr = interference.active, interference.sinr
        nbytes = md.header_bytes + n
        sqrt, log10, table, sl_lin = math.sqrt, math.log10, self.table, self._sl_lin
        stats_dropped, queue, push, order = self.stats.dropped, self._queue, heapq.heappush, self._order
        t_air_start = t_start + self.latency_ns
        events: list[m.ChannelEvent] = []
        for dst, link in fanout:
            # geometry: the slant range from the sender at transmit to the receiver
            rng = None
            if src_pos is not None:
                dst_pos = positions.get(dst)
                if dst_pos is not None:
                    dx, dy, dz = dst_pos[0] - src_pos[0], dst_pos[1] - src_pos[1], dst_pos[2] - src_pos[2]
                    rng = sqrt(dx * dx + dy * dy + dz * dz)
            bh = None                      # BELLHOP: (in-window loss, late power, first arrival)
            if table is not None and rng is not None:
                bh = table.lookup(src_pos[2], dst_pos[2], sqrt(dx * dx + dy * dy))
            # drops that leave no signal at the receiver
            if rng is not None and ((max_range is not None and rng > max_range)
                                    or (table is not None and bh is None)):
                early = "out_of_range"
            elif down is EVERYONE or dst in down:
                early = "outage"
            else:
                early = None
            if early is not None:
                stats_dropped[early] += 1
                events.append(Event(t_tx_ns, src, dst, seq, t_tx_ns, "dropped", early, None, rng, None,
                                    t_start))
                continue
            power = snr = None
            if bh is not None:
                power = budget.source_level_db - bh[0]
                snr = power - (budget.noise_db if bh[1] <= 0.0 else
                               10 * log10(budget.noise_lin + sl_lin * bh[1]))
            elif budget is not None and rng is not None:
                power = budget.level_db(rng)
                snr = power - budget.noise_db
            reason = losses.reason(link, seq, t_start, snr, nbytes) if lossy else None
            travel_s = 0.0
            if bh is not None:
                travel_s = bh[2]
            elif rng is not None and propagation:
                travel_s = rng / (c_const or speed(0.5 * (src_pos[2] + dst_pos[2])))
            if reason is not None:
                stats_dropped[reason] += 1
                events.append(Event(t_tx_ns, src, dst, seq, t_tx_ns, "dropped", reason, None, rng, snr,
                                    t_start, air_s))
                if not check:
                    continue
            t_arr = t_air_start + int(round((travel_s + air_s) * 1e9))
            rec = Reception(src, dst, seq, t_tx_ns, t_start, t_arr - air_ns, t_arr, rng, travel_s, power,
                            10 ** (power / 10) if sinr and power is not None else 0.0, snr, frame, nbytes,
                            air_s, link, reason)
            if waiting is not None:   # until its slot a newer frame may supersede it: then it
                waiting.append(rec)   # never radiates, whatever its fate (netem.mac)
            if check:             # a frame lost at the receiver still radiates: it interferes
                interference.arriving(rec)
                if reason is not None:
                    continue
            push(queue, (t_arr, order, rec))
            order += 1
        self._order = order
        return events

    # -- when a fate is final ------------------------------------------------------------
    @property
    def min_delay_ns(self) -> int:
        """No frame submitted at ``t`` arrives before ``t + min_delay_ns``: latency plus the
        modem's shortest airtime (an empty payload). The MAC only delays a start and a
        range only adds travel time."""
        return self.latency_ns + s_to_ns(self.modem.min_airtime_s)

    def _finality_lag_ns(self) -> int | None:
        """How far beyond ``known_ns`` every queued fate is final (None: no limit).

        Given that every frame with ``t_tx < known`` has been submitted, a frame still to
        come has ``t_tx >= known``, so its modem starts at ``t_start >= known``. What it
        can change in a queued reception R, and therefore which R are safe:

        - TDMA supersedes a frame of the same sender still waiting for its slot, i.e.
          one with ``t_start > t_tx >= known``. R arrives no earlier than its
          ``t_start + min_delay``: every R arriving by ``known + min_delay`` started at
          or before ``known`` and can no longer be superseded.
        - A collision (drop or SINR) needs the newcomer's first bit at R's receiver
          before R's last bit; that first bit comes no earlier than
          ``t_start + latency >= known + latency``: R arriving by then is final.
        - Half-duplex needs R's receiver on air before R's last bit; it may start
          transmitting at any ``t_start >= known``: R arriving by ``known`` is final.

        ALOHA without arrival checks decides every fate at transmit: no limit. With
        several rules the smallest lag holds.
        """
        lags = []
        if self.mac.tdma:
            lags.append(self.min_delay_ns)
        if self.cfg.collisions != "none":
            lags.append(self.latency_ns)
        if self.cfg.half_duplex:
            lags.append(0)
        return min(lags) if lags else None

    def final_horizon_ns(self, known_ns: int) -> int | None:
        """Given that every frame with ``t_tx < known_ns`` has been submitted, the latest
        arrival time up to which every queued delivery's fate is final; None when
        everything queued is final (``_finality_lag_ns`` derives the rules)."""
        lag = self._finality_lag_ns()
        return None if lag is None else known_ns + lag

    def release(self, known_ns: int) -> list[tuple[m.AcommsRx | None, m.ChannelEvent]]:
        """``due`` up to ``final_horizon_ns(known_ns)`` (everything queued when unbounded):
        each delivery leaves as soon as its fate is final, possibly long before its
        arrival time, which it carries; the receiver holds it until then."""
        horizon = self.final_horizon_ns(known_ns)
        return self.due(END_NS if horizon is None else horizon)

    def next_final_ns(self) -> int | None:
        """The smallest ``known_ns`` from which ``release(known_ns)`` includes the next
        queued delivery (a live loop sleeps until then); None when nothing is queued.
        With no limit on finality the delivery is final already: its ``t_tx_ns``."""
        if not self._queue:
            return None
        t_arrival, _, rec = self._queue[0]
        lag = self._finality_lag_ns()
        return rec.t_tx_ns if lag is None else t_arrival - lag

    def due(self, t_ns: int) -> list[tuple[m.AcommsRx | None, m.ChannelEvent]]:
        """Deliveries whose arrival time is at or before ``t_ns``, in arrival order
        (arrival-time drops come out as events with ``rx`` None)."""
        out = []
        q, pop = self._queue, heapq.heappop
        interference = self.interference
        check, arrival_fate = interference.active, interference.fate
        dropped = self.stats.dropped
        while q and q[0][0] <= t_ns:
            rec = pop(q)[2]
            reason = SUPERSEDED if rec.fate == SUPERSEDED else (arrival_fate(rec) if check else None)
            if reason is not None:
                dropped[reason] += 1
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
        if check and out:
            # A pending reception begins no earlier than the first arrival in the queue
            # less the longest airtime (the queue is in arrival order, not begin order);
            # frames not yet sent begin after t_ns.
            earliest = q[0][0] - self._max_air_ns if q else t_ns
            interference.prune(min(earliest, t_ns))
        return out

    def next_due_ns(self) -> int | None:
        return self._queue[0][0] if self._queue else None

    @property
    def pending(self) -> int:
        return len(self._queue)
