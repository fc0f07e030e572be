"""One vehicle as a live OS process: the ``VehicleNode`` on a bus, paced by the fleet clock.

The loop steps the vehicle on the simulation grid t_k = k dt, sleeping until each
step's wall deadline epoch + t_k / rtf. It never falls behind silently: a step that
starts more than one step period (dt / rtf of wall time) after its deadline is
counted late, and the worst lag is reported. Steps are never skipped: the physics
needs every one, so a late agent catches up as fast as it can.

Every second of wall time the agent re-announces itself (so a restarted netem
learns whom it hears) and publishes its ``Stats`` (steps, late steps, frames used,
rejected input by kind, and the lateness of every frame it used: the step time
that used it minus its scheduled arrival).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from agents.vehicle import Vehicle, VehicleNode
from shoal import messages as m
from shoal.bus import RejectLog
from shoal.keys import Keys
from shoal.pacing import PacedClock, fetch_clock

Log = Callable[[str], None]
REPORT_EVERY_S = 1.0


@dataclass
class AgentResult:
    steps: int = 0
    late_steps: int = 0
    max_lag_s: float = 0.0
    lateness_ns: list[int] = field(default_factory=list)
    stopped_by: str = ""


def wait_for_clock(bus, keys: Keys, stop: threading.Event, log: Log,
                   retry_s: float = 1.0) -> PacedClock | None:
    """Ask for the fleet clock until someone answers; say so, and keep asking."""
    said_at = None
    while not stop.is_set():
        clock = fetch_clock(bus, keys.clock, timeout_s=retry_s)
        if clock is not None:
            if said_at is not None:
                log("clock found, starting")
            return clock
        now = time.monotonic()
        if said_at is None or now - said_at >= 10.0:
            log(f"waiting for the fleet clock on {keys.clock} (is `shoal netem` running and "
                "reachable at the --connect endpoint?); retrying every second")
            said_at = now
        stop.wait(retry_s * 0.25)
    return None


class LiveAgent:
    def __init__(self, vehicle: Vehicle, bus, keys: Keys, *, duration_ns: int,
                 heard_by: list[str] = (), log: Log = print) -> None:
        self.vehicle, self.bus, self.keys, self.log = vehicle, bus, keys, log
        self.duration_ns = duration_ns
        self.node = VehicleNode(vehicle, bus, keys, heard_by)
        self.clock: PacedClock | None = None
        self._clock_q = bus.serve(keys.clock, lambda: self.clock.encode() if self.clock else None)
        self.result = AgentResult()
        self._lateness: list[int] = []

    def _on_used(self, t_ns: int, rx: m.AcommsRx) -> None:
        if len(self._lateness) < 100_000:
            self._lateness.append(t_ns - rx.t_ns)

    def stats(self, t_ns: int, final: bool = False) -> m.Stats:
        c = self.vehicle.counters
        lat, self._lateness = self._lateness, []
        self.result.lateness_ns.extend(lat)
        return m.Stats(
            t_ns=max(t_ns, 0), role="agent", id=self.vehicle.id,
            counters={"steps": self.result.steps, "late_steps": self.result.late_steps,
                      "frames_sent": c.frames_sent, "frames_used": c.frames_used},
            rejected=dict(sorted((c.rejected + self.node.rejected).items())),
            max_lag_ms=self.result.max_lag_s * 1e3, lateness_ns=lat, final=final,
        )

    def run(self, stop: threading.Event) -> AgentResult:
        res = self.result
        self.clock = clock = wait_for_clock(self.bus, self.keys, stop, self.log)
        if clock is None:
            res.stopped_by = "signal"
            return res
        v = self.vehicle
        dt = v.dt_ns
        k = max(0, -(-clock.now_ns() // dt))
        v.start_at(k * dt)
        if k:
            self.log(f"{v.id}: joining at t = {k * dt * 1e-9:.2f} s of simulation time")
        step_wall_s = dt * 1e-9 / clock.rtf
        self.node.on_used = self._on_used
        rejects = RejectLog(self.log, v.id)
        next_report = time.monotonic()
        t = k * dt
        while t <= self.duration_ns:
            lag = clock.wait_until(t, stop)
            if stop.is_set():
                res.stopped_by = "signal"
                break
            if lag > step_wall_s:
                res.late_steps += 1
            res.max_lag_s = max(res.max_lag_s, lag)
            self.node.tick(t)
            res.steps += 1
            if time.monotonic() >= next_report:
                next_report += REPORT_EVERY_S
                rejects.check(v.counters.rejected, self.node.rejected)
                self.node.announce(t)
                self.bus.publish(self.keys.stats(v.id), m.encode(self.stats(t)))
            t += dt
        else:
            res.stopped_by = "duration"
        self.bus.publish(self.keys.stats(v.id), m.encode(self.stats(min(t, self.duration_ns), True)))
        return res

    def close(self) -> None:
        self._clock_q.undeclare()
        self.node.close()
