"""The fates decided at arrival, once every frame that could overlap a reception has been
submitted (ACOUSTICS.md, "Half-duplex" and "collision").

- ``half_duplex``: a modem cannot receive while it transmits; a reception that overlaps
  any transmission of its receiver is lost.
- ``collision``: another arrival overlaps the reception at the same receiver, from a
  sender within ``interference_range_m``. ``drop`` mode: both are lost (the classic
  ALOHA collision, S = G e^{-2G}). ``sinr`` mode: the interferers' received power is
  added to the noise and the frame's bit-error draw decides with that SINR; a frame
  lost with interferers present is a ``collision``, without them ``bit_errors``.

A reception occupies its receiver from its first bit (``t_begin_ns``) to its last
(``t_arrival_ns``). This module keeps, per receiver, the receptions that may still
overlap a pending one (frames lost at transmit to Bernoulli, burst or bit errors still
radiate: they interfere), and per sender its transmissions, and forgets what can no
longer overlap anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from netem.loss import Link, LinkBudget
from netem.mac import SUPERSEDED
from shoal.scenario import ChannelCfg

# Sim time kept beyond the pruning horizon: a live netem sees frames a few ms (x rtf)
# after their transmit time, so a reception may be checked a little after ``now``.
PRUNE_SLACK_NS = 250_000_000


@dataclass(slots=True)
class Reception:
    """One (frame, receiver) on its way: its timing, its level, its fate so far."""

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
    power_lin: float             # the same in linear units (0 unless SINR needs it)
    snr_db: float | None
    frame: bytes                 # carried, never read: the medium is opaque
    n_bytes: int                 # modem header + payload
    airtime_s: float
    link: Link
    fate: str | None = None      # a drop decided before arrival (the frame may still radiate)
    draw: int = 0                # the counter of its random draws (netem.link: not always seq)
    tag: object = None           # a link-layer frame's netem.link.Tag (None: a plain frame)


class Interference:
    """Transmissions and arrivals, and the fates they decide at arrival."""

    def __init__(self, cfg: ChannelCfg, budget: LinkBudget | None) -> None:
        self._tx: dict[str, list[tuple[int, int]]] = {}     # sender -> [(start, end)] on air
        self._energy: dict[str, list[Reception]] = {}       # receiver -> arrivals
        self.configure(cfg, budget)

    def configure(self, cfg: ChannelCfg, budget: LinkBudget | None) -> None:
        """New rules; what is on its way keeps its times."""
        self.half_duplex = cfg.half_duplex
        self.collisions = cfg.collisions
        self.sinr = cfg.collisions == "sinr" and budget is not None
        self.active = self.half_duplex or self.collisions != "none"
        self._ir_m = cfg.interference_range_m
        self._budget = budget

    def transmitting(self, src: str, t_start_ns: int, t_end_ns: int) -> None:
        on_air = self._tx.setdefault(src, [])
        if on_air and on_air[-1][0] == t_start_ns:
            # Two frames of one sender start together only when the newer one took the
            # slot of the one it superseded (netem.mac), which never went on air.
            on_air[-1] = (t_start_ns, t_end_ns)
        else:
            on_air.append((t_start_ns, t_end_ns))

    def arriving(self, rec: Reception) -> None:
        energy = self._energy.get(rec.dst)
        if energy is None:
            self._energy[rec.dst] = [rec]
        else:
            energy.append(rec)

    def fate(self, rec: Reception) -> str | None:
        """``half_duplex``, ``collision``, ``bit_errors`` (SINR) or None (delivered)."""
        begin, end = rec.t_begin_ns, rec.t_arrival_ns
        if self.half_duplex:
            for a, b in self._tx.get(rec.dst, ()):
                if a < end and b > begin:
                    return "half_duplex"
        if self.collisions == "none":
            return None
        src, ir = rec.src, self._ir_m
        interferers = [o for o in self._energy.get(rec.dst, ())
                       if o.t_begin_ns < end and o.t_arrival_ns > begin and o.src != src
                       and o.fate != SUPERSEDED and (ir is None or o.range_m is None or o.range_m <= ir)]
        if not self.sinr or rec.power_db is None:
            return "collision" if interferers else None
        i_lin = 0.0
        for o in interferers:
            i_lin += o.power_lin
        sinr_db = rec.power_db - 10 * math.log10(self._budget.noise_lin + i_lin)
        if self._budget.bit_errors(rec.link, rec.draw, sinr_db, rec.n_bytes):
            return "collision" if interferers else "bit_errors"
        return None

    def prune(self, horizon_ns: int) -> None:
        """Forget arrivals and transmissions that ended before ``horizon_ns`` (less the
        slack): the caller guarantees that no reception still to be checked begins
        before it."""
        horizon = horizon_ns - PRUNE_SLACK_NS
        for dst, recs in self._energy.items():
            if recs and recs[0].t_arrival_ns < horizon:
                self._energy[dst] = [r for r in recs if r.t_arrival_ns >= horizon]
        for src, iv in self._tx.items():
            if iv and iv[0][1] < horizon:
                self._tx[src] = [x for x in iv if x[1] >= horizon]
