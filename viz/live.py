"""The recorder as a live process: every message of a fleet, into MCAP, crash-tolerant.

Subscribes to ``shoal/<fleet>/**`` and writes as messages come. It finishes the
chunk in progress and flushes the file at least every ``flush_every_s`` of wall time
(64 KiB zstd chunks), so a SIGKILL loses at most about that much; SIGINT/SIGTERM
finish the file (summary, indexes) before exit. ``shoal analyze`` reads a killed
file as far as it goes.
"""

from __future__ import annotations

import threading
import time

from shoal.bus import RejectLog
from shoal.keys import Keys
from shoal.pacing import PacedClock, fetch_clock
from viz.mcap_io import McapRunWriter
from viz.recorder import RecorderNode


class LiveRecorder:
    """``end_ns``: stop by itself once the fleet clock has passed it, ``end_grace_s`` of wall
    time later (the vehicles' and netem's final stats are published at the end)."""

    def __init__(self, writer: McapRunWriter, bus, keys: Keys, *, flush_every_s: float = 1.0,
                 log=print, end_ns: int | None = None, end_grace_s: float = 2.0) -> None:
        self.writer, self.flush_every_s = writer, flush_every_s
        self.bus, self.keys, self.log = bus, keys, log
        self.end_ns, self.end_grace_s = end_ns, end_grace_s
        self.clock: PacedClock | None = None
        self.ended = False
        self.wake = threading.Event()
        self.node = RecorderNode(writer, bus, keys)
        self.node.inbox.wake = self.wake
        self._token = bus.declare_token(keys.alive("recorder", "recorder"))
        self.flushes = 0
        self.rejects = RejectLog(log, "record")

    def _run_over(self) -> bool:
        """True once the fleet clock is ``end_grace_s`` of wall time past ``end_ns``."""
        if self.end_ns is None:
            return False
        if self.clock is None:
            self.clock = fetch_clock(self.bus, self.keys.clock, timeout_s=0.2)
            if self.clock is None:
                return False
        return time.time_ns() >= self.clock.wall_ns_at(self.end_ns) + int(self.end_grace_s * 1e9)

    def run(self, stop: threading.Event) -> None:
        next_flush = time.monotonic() + self.flush_every_s
        while not stop.is_set():
            self.wake.wait(min(0.1, self.flush_every_s))
            self.wake.clear()
            self.node.tick(self.node.last_t_ns)
            if time.monotonic() >= next_flush:
                self.rejects.check(self.node.rejected)
                self.writer.flush()
                self.flushes += 1
                next_flush = time.monotonic() + self.flush_every_s
                if self._run_over():
                    self.ended = True
                    self.log(f"record: the run ended at t = {self.end_ns * 1e-9:g} s")
                    break
        self.node.tick(self.node.last_t_ns)

    def close(self) -> None:
        self._token.undeclare()
        self.node.close()
        self.node.tick(self.node.last_t_ns)
        self.writer.add_metadata("shoal.recorder", {
            **{f"rejected.{k}": v for k, v in sorted(self.node.rejected.items())},
            "messages": self.writer.messages,
        })
        self.writer.close()
