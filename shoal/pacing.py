"""The fleet clock as the processes of a live fleet see it.

``paced``: t_sim = (wall - epoch) x rtf, with ``epoch`` and ``rtf`` owned by netem.
``lockstep``: netem grants windows of simulation time (``fleet.clocks.lockstep``).
netem serves the clock on ``shoal/<fleet>/clock`` and so does every process that follows
it, so a restarted netem finds the running clock instead of starting a new one. This
module is the only place that reads the wall clock on behalf of logic, and only to pace it.
"""

from __future__ import annotations

import time
from collections import Counter

from shoal import messages as m

MAX_EPOCH_SKEW_NS = 86_400 * 10**9     # a paced epoch more than a day away is nonsense


class PacedClock:
    def __init__(self, info: m.ClockInfo) -> None:
        self.info = info
        self.epoch_wall_ns = info.epoch_wall_ns
        self.rtf = info.rtf

    @classmethod
    def starting_in(cls, delay_s: float, rtf: float, lead_ns: int | None = None) -> PacedClock:
        """A new clock ``delay_s`` from now; ``lead_ns``: the bounded lag (see ``ClockInfo``)."""
        return cls(m.ClockInfo(kind="paced", epoch_wall_ns=time.time_ns() + int(delay_s * 1e9), rtf=rtf,
                               window_ns=lead_ns))

    def now_ns(self) -> int:
        """Simulation time now (negative before the epoch)."""
        return int((time.time_ns() - self.epoch_wall_ns) * self.rtf)

    def wall_ns_at(self, t_ns: int) -> int:
        return self.epoch_wall_ns + int(t_ns / self.rtf)

    def seconds_until(self, t_ns: int) -> float:
        """Wall seconds until sim time ``t_ns`` (negative: that long ago)."""
        return (self.wall_ns_at(t_ns) - time.time_ns()) * 1e-9


def fleet_time_ns(info: m.ClockInfo) -> int:
    """Where the fleet is now, by its clock (0 before a paced clock's epoch)."""
    return max(0, PacedClock(info).now_ns() if info.kind == "paced" else info.t_ns)


def clock_problem(info: m.ClockInfo) -> str | None:
    """Why a clock answer cannot be the fleet's clock (None: it can)."""
    if info.kind == "paced":
        if info.rtf is None:
            return "paced clock without rtf"
        if abs(info.epoch_wall_ns - time.time_ns()) > MAX_EPOCH_SKEW_NS:
            return "paced clock whose epoch is more than a day away"
    elif info.window_ns is None:
        return "lockstep clock without window_ns"
    return None


def fetch_clock(bus, key: str, timeout_s: float = 1.0, rejected: Counter | None = None,
                kind: str | None = None) -> m.ClockInfo | None:
    """Ask the fleet for its clock. Lockstep answers carry the fleet's progress, so the
    most advanced one wins; among paced answers the first valid one. Answers that are not
    a clock, or a nonsensical one, are skipped and counted in ``rejected``."""
    best = None
    for payload in bus.query(key, timeout_s):
        try:
            info = m.decode(payload, m.ClockInfo)
        except m.DecodeError:
            if rejected is not None:
                rejected["clock_decode"] += 1
            continue
        if clock_problem(info) is not None or (kind is not None and info.kind != kind):
            if rejected is not None:
                rejected["clock_nonsense"] += 1
            continue
        if best is None or (info.kind == "lockstep" and best.kind == "lockstep" and info.t_ns > best.t_ns):
            best = info
    return best
