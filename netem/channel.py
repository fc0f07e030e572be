"""The acoustic channel, pure and seeded (ACOUSTICS.md; the seed paper's abstraction).

For every transmitted frame and every receiver that hears its sender (the scenario's
``hears`` lists), the channel decides one fate: delivered at ``t_tx + latency``,
or dropped with a reason. Loss processes, each with its own reason, applied in
this order (the first that drops the frame names it):

- ``outage``: periodic fleet-wide link failures: up for ``(1 - down_fraction)`` of
  every ``period_s`` (starting at ``phase_s``), then down; a frame sent while its
  link is down is lost (CONTROL.md section 4: down 75 % of every 10 s).
- ``bernoulli``: independent loss with probability ``p`` per (frame, receiver).

Random draws are counter-based (``netem.rng``), so fates do not depend on the order
in which frames are submitted. Nothing here reads a clock: time is passed in.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from dataclasses import dataclass, field

from netem.rng import name_key, uniform
from shoal import messages as m
from shoal.clock import s_to_ns
from shoal.scenario import ChannelCfg

Vec3 = tuple[float, float, float]


@dataclass(slots=True)
class ChannelStats:
    frames: int = 0
    delivered: int = 0
    dropped: Counter = field(default_factory=Counter)


class AcousticChannel:
    def __init__(self, cfg: ChannelCfg, hears: dict[str, list[str]], seed: int) -> None:
        self.cfg = cfg
        self.seed = seed
        self.latency_ns = s_to_ns(cfg.latency_s)
        self._receivers: dict[str, list[str]] = {}
        self.set_topology(hears)
        o = cfg.outage
        if o is not None and o.down_fraction > 0:
            self._period_ns = s_to_ns(o.period_s)
            self._up_ns = s_to_ns(o.period_s * (1.0 - o.down_fraction))
            self._phase_ns = s_to_ns(o.phase_s)
        else:
            self._period_ns = 0
        self._p_loss = cfg.bernoulli.p
        self._link_keys: dict[tuple[str, str], int] = {}
        self._queue: list[tuple[int, int, m.AcommsRx]] = []
        self._order = 0
        self.stats = ChannelStats()

    def set_topology(self, hears: dict[str, list[str]]) -> None:
        """``hears[dst]`` lists the senders ``dst`` receives from."""
        receivers: dict[str, list[str]] = {}
        for dst in sorted(hears):
            for src in hears[dst]:
                receivers.setdefault(src, []).append(dst)
        self._receivers = receivers

    def receivers_of(self, src: str) -> list[str]:
        return list(self._receivers.get(src, ()))

    def link_up(self, src: str, dst: str, t_ns: int) -> bool:
        if not self._period_ns:
            return True
        return (t_ns - self._phase_ns) % self._period_ns < self._up_ns

    def _draw(self, stream: str, src: str, dst: str, seq: int) -> float:
        key = self._link_keys.get((src, dst, stream))
        if key is None:
            key = self._link_keys[(src, dst, stream)] = name_key(stream, src, dst)
        return uniform(self.seed, key, seq)

    def submit(
        self, src: str, seq: int, t_tx_ns: int, frame: bytes,
        positions: dict[str, Vec3] | None = None,
    ) -> list[m.ChannelEvent]:
        """Decide the fate of ``frame`` at each receiver.

        Drops are returned now (their fate is final at transmit); deliveries are
        queued and come out of ``due`` at their arrival time.
        """
        events: list[m.ChannelEvent] = []
        self.stats.frames += 1
        src_pos = positions.get(src) if positions else None
        for dst in self._receivers.get(src, ()):
            dst_pos = positions.get(dst) if positions else None
            rng_m = math.dist(src_pos, dst_pos) if src_pos and dst_pos else None
            reason = None
            if not self.link_up(src, dst, t_tx_ns):
                reason = "outage"
            elif self._p_loss > 0.0 and self._draw("bernoulli", src, dst, seq) < self._p_loss:
                reason = "bernoulli"
            if reason is not None:
                self.stats.dropped[reason] += 1
                events.append(
                    m.ChannelEvent(
                        t_ns=t_tx_ns, src=src, dst=dst, seq=seq, t_tx_ns=t_tx_ns,
                        fate="dropped", reason=reason, range_m=rng_m,
                    )
                )
                continue
            t_rx = t_tx_ns + self.latency_ns
            rx = m.AcommsRx(
                t_ns=t_rx, vehicle_id=dst, src=src, seq=seq, t_tx_ns=t_tx_ns,
                travel_s=(t_rx - t_tx_ns) * 1e-9, range_m=rng_m,
                frame=frame,
            )
            heapq.heappush(self._queue, (t_rx, self._order, rx))
            self._order += 1
        return events

    def due(self, t_ns: int) -> list[tuple[m.AcommsRx, m.ChannelEvent]]:
        """Deliveries whose arrival time is at or before ``t_ns``, in arrival order."""
        out = []
        q = self._queue
        while q and q[0][0] <= t_ns:
            _, _, rx = heapq.heappop(q)
            self.stats.delivered += 1
            ev = m.ChannelEvent(
                t_ns=rx.t_ns, src=rx.src, dst=rx.vehicle_id, seq=rx.seq, t_tx_ns=rx.t_tx_ns,
                fate="delivered", t_rx_ns=rx.t_ns,
                range_m=rx.range_m,
            )
            out.append((rx, ev))
        return out

    def next_due_ns(self) -> int | None:
        return self._queue[0][0] if self._queue else None

    @property
    def pending(self) -> int:
        return len(self._queue)
