"""Integer-nanosecond simulation time.

Every message carries ``t_ns`` (an ``int``). Float seconds exist only inside
integrators and at the edges (CLI, plots). Converting through these helpers keeps
rounding in one place: ``s_to_ns`` rounds to the nearest nanosecond, so a step of
0.05 s is exactly 50_000_000 ns and 20 000 of them are exactly 1000 s.
"""

from __future__ import annotations

NS_PER_S = 1_000_000_000


def s_to_ns(seconds: float) -> int:
    """Seconds (float) to integer nanoseconds, rounded to nearest."""
    return int(round(seconds * NS_PER_S))


def ns_to_s(t_ns: int) -> float:
    return t_ns / NS_PER_S


class DiscreteClock:
    """The in-process clock: ``t_ns = k * dt_ns``, exact, no drift."""

    __slots__ = ("dt_ns", "step_index")

    def __init__(self, dt_ns: int, start_step: int = 0) -> None:
        if dt_ns <= 0:
            raise ValueError(f"dt_ns must be positive, got {dt_ns}")
        self.dt_ns = dt_ns
        self.step_index = start_step

    @property
    def t_ns(self) -> int:
        return self.step_index * self.dt_ns

    def advance(self) -> int:
        self.step_index += 1
        return self.t_ns
