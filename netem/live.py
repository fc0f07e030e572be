"""netem as a live process: the medium, and the owner of the fleet clock.

Start-up: ask the fleet for a running clock (every process that knows it serves it),
so that a restarted netem keeps the clock it had. If nobody answers, wait up to
``ready_timeout_s`` for the scenario's vehicles to be alive (liveliness), then start
a new clock ``start_delay_s`` in the future, so that every vehicle steps from t = 0.

Loop: sleep until the next delivery is due or a frame arrives (an event the bus
callbacks set), then ``NetemNode.tick(now)``: frames are submitted as soon as they
arrive and released on ``acomms/rx`` ``lookahead_s`` of wall time before their
arrival time; the receiving agent holds each until its arrival time, so Zenoh's
latency and the VM's scheduling jitter (tens of ms, NOTES.md) do not move the
simulation time at which a vehicle uses a frame. Every second of wall time,
``Stats`` (frames, fates, rejected input).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from netem.channel import AcousticChannel
from netem.node import NetemNode
from shoal import messages as m
from shoal import scenario as sc
from shoal.bus import RejectLog
from shoal.keys import Keys
from shoal.pacing import PacedClock, fetch_clock

Log = Callable[[str], None]
MAX_SLEEP_S = 0.05


class LiveNetem:
    def __init__(self, scn: sc.Scenario, bus, keys: Keys, *, rtf: float, log: Log = print,
                 ready_timeout_s: float = 30.0, start_delay_s: float = 0.5,
                 lookahead_s: float = 0.02, wait_for: tuple[str, ...] = (),
                 end_ns: int | None = None) -> None:
        self.scn, self.bus, self.keys, self.log = scn, bus, keys, log
        self.end_ns = end_ns            # stop by itself at this simulation time (None: on stop only)
        self.ended = False
        self.rtf, self.ready_timeout_s, self.start_delay_s = rtf, ready_timeout_s, start_delay_s
        self.lookahead_s = lookahead_s
        self.wait_for_roles = set(wait_for)      # e.g. {"recorder"}: wait for it too
        self.wake = threading.Event()
        hears = {v.id: list(v.hears) for v in scn.vehicle}
        self.channel = AcousticChannel(scn.channel, hears, scn.seed)
        self.clock: PacedClock | None = None
        self._alive: set[str] = set()
        self._alive_changed = threading.Event()
        self._ready_sub = bus.subscribe_liveliness(keys.all_alive, self._on_alive)
        self.node: NetemNode | None = None
        self.node_hears = hears

    def _on_alive(self, key: str, alive: bool) -> None:
        parsed = self.keys.parse_alive(key)
        if parsed and parsed[0] == "agent":
            (self._alive.add if alive else self._alive.discard)(parsed[1])
            self._alive_changed.set()
        elif parsed:
            (self._alive.add if alive else self._alive.discard)(f"{parsed[0]}:{parsed[1]}")
            self._alive_changed.set()

    def _start_clock(self, stop: threading.Event) -> PacedClock | None:
        """Join the clock the fleet runs, or start one once everyone awaited is here.

        Agents serve the clock they run on, so a restarted netem finds it as soon as
        they have reconnected (about a second after it listens again).
        """
        want = set(self.scn.ids()) | {f"{r}:{r}" for r in self.wait_for_roles}
        deadline = time.monotonic() + self.ready_timeout_s
        said = False
        while not stop.is_set():
            found = fetch_clock(self.bus, self.keys.clock, timeout_s=0.5)
            if found is not None:
                self.log(f"netem: joined the running clock (rtf {found.rtf:g}, "
                         f"t = {found.now_ns() * 1e-9:.1f} s)")
                return found
            missing = want - self._alive
            if not missing:
                break
            if time.monotonic() >= deadline:
                self.log(f"netem: starting without {', '.join(sorted(missing))} (they join when they come)")
                break
            if not said:
                self.log(f"netem: waiting up to {self.ready_timeout_s:g} s for {', '.join(sorted(missing))}")
                said = True
            self._alive_changed.wait(0.5)
            self._alive_changed.clear()
        if stop.is_set():
            return None
        clock = PacedClock.starting_in(self.start_delay_s, self.rtf)
        self.log(f"netem: clock starts, rtf {self.rtf:g}")
        return clock

    def stats(self, t_ns: int, final: bool = False) -> m.Stats:
        st = self.channel.stats
        counters = {"frames": st.frames, "delivered": st.delivered, "in_flight": self.channel.pending,
                    **{f"dropped_{k}": v for k, v in sorted(st.dropped.items())}}
        return m.Stats(t_ns=max(t_ns, 0), role="netem", id="netem", counters=counters,
                       rejected=dict(sorted(self.node.rejected.items())) if self.node else {},
                       final=final)

    def run(self, stop: threading.Event) -> None:
        self.clock = clock = self._start_clock(stop)
        if clock is None:
            return
        self._clock_q = self.bus.serve(self.keys.clock, clock.encode)
        if self.channel.cfg.mac.kind == "tdma":
            how = " (computed: airtime + latency + max propagation + guard)" \
                if self.channel.cfg.mac.slot_s is None else ""
            self.log(f"netem: TDMA slot {self.channel.slot_ns * 1e-9:.3f} s{how}, "
                     f"cycle {self.channel.cycle_ns * 1e-9:.3f} s")
        self.node = node = NetemNode(self.channel, self.bus, self.keys, self.node_hears, wake=self.wake)
        rejects = RejectLog(self.log, "netem")
        next_report = time.monotonic()
        ahead_ns = int(self.lookahead_s * 1e9 * clock.rtf)
        while not stop.is_set():
            now = clock.now_ns()
            if self.end_ns is not None and now >= self.end_ns:
                self.ended = True
                self.log(f"netem: the run ended at t = {self.end_ns * 1e-9:g} s")
                break
            if now >= 0:
                node.tick(now, now + ahead_ns)
                for change in node.changes:
                    self.log(f"netem: channel {'changed' if change.applied else 'change refused'}: "
                             f"{', '.join(change.assignments)}"
                             + (f" ({change.error})" if change.error else ""))
                node.changes.clear()
            due = node.next_due_ns()
            wait_ns = MAX_SLEEP_S * 1e9 if due is None else (due - ahead_ns - now) / clock.rtf
            sleep = min(MAX_SLEEP_S, max(0.0, wait_ns * 1e-9))
            if time.monotonic() >= next_report:
                next_report += 1.0
                rejects.check(node.rejected)
                self.bus.publish(self.keys.netem_stats, m.encode(self.stats(now)))
            if sleep > 0:
                self.wake.wait(sleep)
            self.wake.clear()
        self.bus.publish(self.keys.netem_stats, m.encode(self.stats(clock.now_ns(), final=True)))

    def close(self) -> None:
        self._ready_sub.undeclare()
        if self.node is not None:
            self._clock_q.undeclare()
            self.node.close()
