"""The loss processes of the acoustic channel, decided per (frame, receiver) at transmit
(ACOUSTICS.md, "Loss processes").

- ``outage``: scheduled link failures, periodic (period, fraction down, phase) and
  explicit windows, fleet-wide or per directed link. A frame that starts while its
  link is down leaves no signal at the receiver.
- ``bernoulli``: independent loss with probability p per (frame, receiver).
- ``burst``: a Gilbert-Elliott chain per directed link (Gilbert 1960, Elliott 1963)
  with transition *rates* in time rather than per packet, since acoustic traffic is
  sparse and irregular: P(stay good over dt) = [r + p e^{-(p+r) dt}] / (p + r).
- ``bit_errors``: the SNR chain (source level, Thorp absorption, spreading, Wenz-style
  noise; ``netem.physics``) gives Eb/N0, the modulation's BER, and the frame's PER; or,
  with ``snr.per = "curve"``, the PER from the modem's measured (SNR -> FER) curve.

Every draw is counter-based (``shoal.rng``): a pure function of (seed, stream, directed
link, sequence number), so a fate does not depend on the order in which frames reach
the channel. The Gilbert-Elliott state is the one thing carried from frame to frame;
it evolves per directed link in that link's own frame order.
"""

from __future__ import annotations

import math
from collections.abc import Container

from netem import physics
from shoal.clock import s_to_ns
from shoal.modems import ModemCfg
from shoal.rng import name_key, stream_base, uniform2_at, uniform_at
from shoal.scenario import BurstCfg, ChannelCfg, OutageCfg, OutageWindowCfg, SnrCfg


class _Everyone:
    """The receivers of a fleet-wide outage: every one of them."""

    __slots__ = ()

    def __contains__(self, dst: object) -> bool:
        return True


EVERYONE = _Everyone()
NOBODY: frozenset[str] = frozenset()


class Link:
    """One directed link: the bases of its random streams and its Gilbert-Elliott state."""

    __slots__ = ("bernoulli", "burst", "bit_errors", "bad", "at_ns")

    def __init__(self, seed: int, src: str, dst: str, prefix: str = "") -> None:
        # the stream names are part of the keys: renaming one changes every draw. ``prefix``
        # names streams of their own (acks: "ack_"), so new draws leave the old ones alone
        self.bernoulli = stream_base(seed, name_key(prefix + "bernoulli", src, dst))
        self.burst = stream_base(seed, name_key(prefix + "burst", src, dst))
        self.bit_errors = stream_base(seed, name_key(prefix + "bit_errors", src, dst))
        self.bad: bool | None = None     # None until the link's first frame
        self.at_ns = 0


class Outages:
    """The outage schedule: which links are down when a frame starts."""

    def __init__(self, periodic: OutageCfg | None, windows: list[OutageWindowCfg]) -> None:
        self._period_ns = 0
        if periodic is not None and periodic.down_fraction > 0:
            self._period_ns = s_to_ns(periodic.period_s)
            self._up_ns = s_to_ns(periodic.period_s * (1.0 - periodic.down_fraction))
            self._phase_ns = s_to_ns(periodic.phase_s)
            self._periodic_dsts = _by_src(periodic.links)
        self._windows = [(s_to_ns(w.start_s), s_to_ns(w.end_s), _by_src(w.links)) for w in windows]
        self.active = bool(self._period_ns or self._windows)

    def down(self, src: str, t_ns: int) -> Container[str]:
        """The receivers whose link from ``src`` is down at ``t_ns``: ``EVERYONE`` (a
        fleet-wide outage), or a set (often empty). Asked once per frame, then per
        receiver with ``in``: the seed paper's fleet-wide schedule costs one test a frame."""
        down: set[str] | None = None
        if self._period_ns and (t_ns - self._phase_ns) % self._period_ns >= self._up_ns:
            if self._periodic_dsts is None:
                return EVERYONE
            down = set(self._periodic_dsts.get(src, ()))
        for start, end, dsts in self._windows:
            if start <= t_ns < end:
                if dsts is None:
                    return EVERYONE
                if src in dsts:
                    down = (down or set()) | dsts[src]
        return NOBODY if down is None else down

    def link_up(self, src: str, dst: str, t_ns: int) -> bool:
        return dst not in self.down(src, t_ns)


def _by_src(links: list[tuple[str, str]] | None) -> dict[str, frozenset[str]] | None:
    """Directed links as src -> receivers (None: fleet-wide)."""
    if links is None:
        return None
    out: dict[str, set[str]] = {}
    for src, dst in links:
        out.setdefault(src, set()).add(dst)
    return {src: frozenset(dsts) for src, dsts in out.items()}


class LinkBudget:
    """The SNR chain of one modem in one sea: received level, SNR, PER (ACOUSTICS.md, "snr")."""

    def __init__(self, modem: ModemCfg, snr: SnrCfg) -> None:
        self.source_level_db = modem.source_level_db
        self.noise_db = physics.noise_level_db(modem.center_khz, modem.bandwidth_khz * 1e3, snr.shipping,
                                               snr.wind_mps)
        self.noise_lin = 10 ** (self.noise_db / 10)
        self._k10 = snr.spreading_k * 10.0
        self._alpha_db_per_m = physics.thorp_db_per_km(modem.center_khz) / 1000.0
        # Eb/N0 = SNR + 10 log10(B / R); an ideal modem (no bit rate) has no bit errors to speak of
        self._ebn0_offset_db = 0.0 if modem.bitrate_bps is None else \
            10 * math.log10(modem.bandwidth_khz * 1e3 / modem.bitrate_bps)
        self._modulation = modem.modulation
        self._curve = modem if snr.per == "curve" else None

    def level_db(self, range_m: float) -> float:
        """Received level SL - TL, dB re 1 uPa: ``physics.transmission_loss_db`` with the
        absorption of the carrier computed once (this runs once per receiver)."""
        r = range_m if range_m > 1.0 else 1.0
        return self.source_level_db - (self._k10 * math.log10(r) + self._alpha_db_per_m * r)

    def per(self, snr_db: float, n_bytes: int) -> float:
        if self._curve is not None:          # the modem's measured error curve
            return self._curve.curve_per(snr_db, n_bytes)
        return physics.per(physics.ber(snr_db + self._ebn0_offset_db, self._modulation), n_bytes)

    def bit_errors(self, link: Link, seq: int, snr_db: float, n_bytes: int) -> bool:
        """The one bit-error draw of (frame ``seq``, ``link``): at transmit from the SNR, or at
        arrival from the SINR when interference is modelled (``netem.interference``)."""
        return uniform_at(link.bit_errors, seq) < self.per(snr_db, n_bytes)


def burst_loss(b: BurstCfg, link: Link, seq: int, t_ns: int) -> bool:
    """Advance ``link``'s Gilbert-Elliott chain to ``t_ns`` and draw the loss in its state."""
    u, u_loss = uniform2_at(link.burst, seq)       # state transition, then loss: one draw
    if link.bad is None:                           # first frame on the link: the steady state
        bad = u < b.p_gb_per_s / (b.p_gb_per_s + b.p_bg_per_s)
    else:
        bad = link.bad
        dt_s = max(0, t_ns - link.at_ns) * 1e-9
        stay = (physics.ge_stay_bad if bad else physics.ge_stay_good)(b.p_gb_per_s, b.p_bg_per_s, dt_s)
        if u >= stay:
            bad = not bad
    link.bad, link.at_ns = bad, t_ns
    return u_loss < (b.loss_bad if bad else b.loss_good)


class Losses:
    """The losses drawn at transmit for a frame that reaches the receiver: ``bernoulli``,
    ``burst``, ``bit_errors``; the first that applies names the drop. A frame lost to an
    earlier process never reaches a later one's draw (nor moves the burst chain)."""

    def __init__(self, cfg: ChannelCfg, budget: LinkBudget | None) -> None:
        self._p = cfg.bernoulli.p
        self._burst = cfg.burst
        # with SINR collisions the bit-error draw waits for the arrival, when the
        # interferers' power is known (netem.interference)
        self._budget = budget if cfg.collisions != "sinr" else None
        self.active = self._p > 0.0 or self._burst is not None or self._budget is not None

    def reason(self, link: Link, seq: int, t_ns: int, snr_db: float | None, n_bytes: int) -> str | None:
        if self._p > 0.0 and uniform_at(link.bernoulli, seq) < self._p:
            return "bernoulli"
        if self._burst is not None and burst_loss(self._burst, link, seq, t_ns):
            return "burst"
        if self._budget is not None and snr_db is not None and \
                self._budget.bit_errors(link, seq, snr_db, n_bytes):
            return "bit_errors"
        return None
