"""Medium access: when a sender's modem starts transmitting a frame (ACOUSTICS.md, "Timing
of one frame"; the MAC is ``[channel.mac]``).

- ALOHA (Abramson 1970, "The ALOHA system"): a frame goes on air as soon as it is
  handed to the modem, unless the modem is still on air with the previous one: then it
  is refused (``modem_busy``) rather than queued, because a queued coordination frame
  only grows stale while a fresher one is on its way.
- slotted ALOHA (Roberts 1975): as ALOHA, but a frame goes on air at the next slot
  boundary (slots of ``shoal.modems.aloha_slot_s``: a coordination frame's airtime +
  guard, from t = 0). Colliding frames then overlap whole, and the throughput of Poisson
  traffic rises from G e^{-2G} to G e^{-G}. A frame still waiting for its slot when a
  newer one comes is ``superseded``, as with TDMA.
- TDMA: each station owns one slot of a cycle, in id order; the slot length comes from
  ``shoal.modems.tdma_slot_s`` (airtime + latency + longest propagation + guard, so a
  reception ends before the next sender's slot begins). A frame waits for its
  sender's next slot once the modem is free. A frame still waiting when a newer one
  comes is ``superseded``: the newer one (fresher gamma) takes its slot. The superseded
  frame never radiates; its fate is reported at its would-be arrival (a reception of it
  already lost at transmit keeps that fate, but does not interfere either).
"""

from __future__ import annotations

from shoal.clock import s_to_ns
from shoal.modems import aloha_slot_s, tdma_slot_s
from shoal.scenario import ChannelCfg

SUPERSEDED = "superseded"


class Mac:
    """The MAC state of every sender: until when its modem is on air, and the frame
    waiting for its slot (TDMA)."""

    def __init__(self, cfg: ChannelCfg, stations: list[str]) -> None:
        self._busy_until: dict[str, int] = {}
        self._on_air: dict[str, tuple[int, int]] = {}       # src -> its latest transmission (start, end)
        self._waiting: dict[str, tuple[int, list, int]] = {}  # src -> (slot start, receptions, airtime)
        self._slot_order: list[str] = []
        self.superseded_air_ns: dict[str, int] = {}          # per sender: time on air it never used
        self.superseded_rx_ns: dict[str, int] = {}           # per receiver: receptions that never came
        self.configure(cfg)
        self.set_stations(stations)

    def configure(self, cfg: ChannelCfg) -> None:
        """New figures; modems on air and frames waiting keep their times."""
        self.tdma = cfg.mac.kind == "tdma"
        self.slotted = cfg.mac.kind == "slotted-aloha"
        self.waits = self.tdma or self.slotted         # a frame may wait for its slot
        self.slot_ns = s_to_ns(tdma_slot_s(cfg)) if self.tdma else \
            s_to_ns(aloha_slot_s(cfg)) if self.slotted else 0

    def set_stations(self, stations: list[str]) -> None:
        self._slot_order = sorted(stations)

    @property
    def cycle_ns(self) -> int:
        return self.slot_ns * max(1, len(self._slot_order)) if self.tdma else 0

    def start_ns(self, src: str, t_tx_ns: int) -> int | None:
        """When ``src``'s modem starts sending a frame handed to it at ``t_tx_ns``, or None
        when it refuses the frame (``modem_busy``). A frame of ``src`` still waiting for
        its slot is superseded: its receptions' fate becomes ``superseded``."""
        waiting = self._waiting.get(src)
        if waiting is not None and waiting[0] > t_tx_ns:
            t_start, receptions, air_ns = self._waiting.pop(src)
            for rec in receptions:
                rec.fate = SUPERSEDED
                self.superseded_rx_ns[rec.dst] = self.superseded_rx_ns.get(rec.dst, 0) + air_ns
            self.superseded_air_ns[src] = self.superseded_air_ns.get(src, 0) + air_ns
            return t_start
        busy = self._busy_until.get(src, -1)
        if not self.tdma:
            if busy > t_tx_ns:
                return None
            return -(-t_tx_ns // self.slot_ns) * self.slot_ns if self.slotted else t_tx_ns
        try:
            index = self._slot_order.index(src)
        except ValueError:          # a sender nobody had announced: it gets the next slot
            self._slot_order.append(src)
            index = len(self._slot_order) - 1
        cycle, offset = self.cycle_ns, index * self.slot_ns
        earliest = max(t_tx_ns, busy)
        k = -(-(earliest - offset) // cycle)       # the first slot at or after ``earliest``
        return k * cycle + offset

    def on_air(self, src: str, t_tx_ns: int, t_start_ns: int, air_ns: int) -> list | None:
        """Record that ``src``'s modem sends from ``t_start_ns`` for ``air_ns``. Returns the
        list that collects the receptions of a frame waiting for its slot (they are the
        ones a newer frame supersedes), or None when the frame goes on air at once."""
        self._busy_until[src] = t_start_ns + air_ns
        self._on_air[src] = (t_start_ns, t_start_ns + air_ns)
        if t_start_ns > t_tx_ns:       # only TDMA and slotted ALOHA wait
            receptions: list = []
            self._waiting[src] = (t_start_ns, receptions, air_ns)
            return receptions
        return None

    def busy_until(self, src: str) -> int:
        return self._busy_until.get(src, -1)

    def immediate(self, src: str, t_ns: int, air_ns: int) -> bool:
        """An ack: on air at once, whatever the schedule (a modem answers as soon as it has
        received), unless it would overlap the modem's own transmission, on air or waiting
        for its slot (False: ``modem_busy``)."""
        start, end = self._on_air.get(src, (-1, -1))
        if start < t_ns + air_ns and t_ns < end:
            return False
        if end <= t_ns:
            self._on_air[src] = (t_ns, t_ns + air_ns)
            self._busy_until[src] = t_ns + air_ns
        return True
