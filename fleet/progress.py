"""A progress line on stderr: redrawn in place on a terminal, every 10 % otherwise."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    def __init__(self, label: str, stream=None, width: int = 30, unit: str | None = None) -> None:
        """``unit``: also show the count done, e.g. ``7/21 runs``."""
        self.label, self.width, self.unit = label, width, unit
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self._last_decile = -1

    def __call__(self, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        count = f"  {done}/{total} {self.unit}" if self.unit else ""
        if self.tty:
            n = int(frac * self.width)
            bar = "#" * n + "-" * (self.width - n)
            self.stream.write(
                f"\r{self.label} [{bar}] {frac * 100:5.1f}%{count}  {elapsed:5.1f} s  eta {eta:4.1f} s"
            )
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(frac * 10)
            if decile != self._last_decile:
                self._last_decile = decile
                left = f"  eta {eta:.1f} s" if 0 < frac < 1 else ""
                self.stream.write(f"{self.label} {decile * 10:3d}%{count}  {elapsed:5.1f} s{left}\n")
                self.stream.flush()
