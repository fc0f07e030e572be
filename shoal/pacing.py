"""The paced clock of a live fleet: t_sim = (wall - epoch) * rtf.

netem owns ``epoch`` and ``rtf`` and serves them on ``shoal/<fleet>/clock``; every
process that has learnt them serves them too, so a restarted netem finds the
running clock again instead of starting a new one. This module is the only place
that reads the wall clock on behalf of logic, and only to pace it.
"""

from __future__ import annotations

import threading
import time

from shoal import messages as m


class PacedClock:
    def __init__(self, info: m.ClockInfo) -> None:
        self.info = info
        self.epoch_wall_ns = info.epoch_wall_ns
        self.rtf = info.rtf

    @classmethod
    def starting_in(cls, delay_s: float, rtf: float) -> PacedClock:
        return cls(m.ClockInfo(epoch_wall_ns=time.time_ns() + int(delay_s * 1e9), rtf=rtf))

    def now_ns(self) -> int:
        """Simulation time now (negative before the epoch)."""
        return int((time.time_ns() - self.epoch_wall_ns) * self.rtf)

    def wall_ns_at(self, t_ns: int) -> int:
        return self.epoch_wall_ns + int(t_ns / self.rtf)

    def wait_until(self, t_ns: int, stop: threading.Event) -> float:
        """Block until sim time ``t_ns`` (or ``stop``); return how late we are, in wall s."""
        deadline = self.wall_ns_at(t_ns)
        while True:
            now = time.time_ns()
            if now >= deadline:
                return (now - deadline) * 1e-9
            if stop.wait((deadline - now) * 1e-9):
                return 0.0

    def encode(self) -> bytes:
        return m.encode(self.info)


def fetch_clock(bus, key: str, timeout_s: float = 1.0) -> PacedClock | None:
    """Ask the fleet for its clock; the first valid answer wins."""
    for payload in bus.query(key, timeout_s):
        try:
            return PacedClock(m.decode(payload, m.ClockInfo))
        except m.DecodeError:
            continue
    return None
