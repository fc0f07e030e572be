"""Real processes on loopback for the integration tests.

``LiveFleet`` starts ``shoal netem``, ``shoal record`` and ``shoal agent`` as child
processes on a free 127.0.0.1 port, and watches the fleet over its own Zenoh
session: the latest nav of each vehicle, membership events, stats. Tests wait on
conditions (a ``threading.Condition`` the callbacks notify) with timeouts, never
on sleeps.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from fleet.commands.up import free_port
from shoal import messages as m
from shoal.keys import Keys
from shoal.zbus import ZenohBus, ZenohSettings

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper.toml"


def wait_for_line(proc: subprocess.Popen, log: Path, needle: str, timeout_s: float) -> str:
    """Wait until ``needle`` appears in a process's log (the condition), while the process
    lives; return the log. Fails if the process exits first or the time runs out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace")
        if needle in text:
            return text
        try:
            proc.wait(timeout=0.1)              # returns at once if the process has exited
            raise AssertionError(f"process exited before logging {needle!r}: {text[-800:]}")
        except subprocess.TimeoutExpired:
            pass
    raise AssertionError(f"no {needle!r} in the log within {timeout_s} s: {log.read_text()[-800:]}")


class LiveFleet:
    def __init__(self, tmp: Path, *, rtf: float | str, sets: list[str] = (), fleet: str = "paper",
                 endpoint: str | None = None, scenario: Path = PAPER) -> None:
        self.tmp, self.rtf, self.scenario = tmp, rtf, scenario
        self.sets = [a for s in sets for a in ("--set", s)]
        self.own_port = endpoint is None
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.keys = Keys(fleet)
        self.procs: dict[str, subprocess.Popen] = {}
        self.cond = threading.Condition()
        self.nav: dict[str, m.Nav] = {}
        self.nav_count: dict[str, int] = {}
        self.membership: list[tuple[float, m.Membership]] = []
        self.stats: dict[str, m.Stats] = {}
        self.delivered = 0
        self.bus: ZenohBus | None = None

    # -- processes --------------------------------------------------------------------
    def spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115
        p = subprocess.Popen([sys.executable, "-m", "fleet.cli", *argv], stdout=log,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"}, cwd=ROOT)
        log.close()
        self.procs[name] = p
        return p

    def start_netem(self, *extra: str) -> subprocess.Popen:
        rtf = self.rtf if isinstance(self.rtf, str) else repr(self.rtf)
        return self.spawn("netem", ["netem", "-s", str(self.scenario), "--rtf", rtf,
                                    "-l", self.endpoint, *self.sets, *extra])

    def start_recorder(self, out: Path) -> subprocess.Popen:
        return self.spawn("record", ["record", "-s", str(self.scenario), "-o", str(out),
                                     "-e", self.endpoint, *self.sets])

    def start_agent(self, vid: str, *extra: str) -> subprocess.Popen:
        return self.spawn(vid, ["agent", "-s", str(self.scenario), "--id", vid, "-e", self.endpoint,
                                *self.sets, *extra])

    def start_fleet(self, ids, duration_s: float, out: Path | None = None, *, until_s: float = 0.0,
                    netem_args=()):
        """netem (waiting for the recorder when there is one), the recorder, the agents;
        then watch, and wait until every vehicle has reached ``until_s``."""
        self.start_netem(*(("--wait-for", "recorder") if out else ()), *netem_args)
        if out:
            self.start_recorder(out)
        for v in ids:
            self.start_agent(v, "--duration-s", repr(float(duration_s)))
        self.watch()
        self.wait_for(lambda: all(self.t_s(v) >= until_s for v in ids), 60,
                      f"the fleet to reach t = {until_s} s")
        return self

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    # -- watching -----------------------------------------------------------------------
    def watch(self) -> LiveFleet:
        self.bus = ZenohBus(ZenohSettings(connect=[self.endpoint]))
        self.bus.subscribe(self.keys.all_nav, self._on_nav)
        self.bus.subscribe(self.keys.events, self._on_event)
        self.bus.subscribe(f"shoal/{self.keys.fleet}/*/stats", self._on_stats)
        return self

    def _on_nav(self, key: str, payload: bytes) -> None:
        nav = m.decode(payload, m.Nav)
        with self.cond:
            self.nav[nav.vehicle_id] = nav
            self.nav_count[nav.vehicle_id] = self.nav_count.get(nav.vehicle_id, 0) + 1
            self.cond.notify_all()

    def _on_event(self, key: str, payload: bytes) -> None:
        ev = m.decode(payload, m.EventMessage)
        with self.cond:
            if isinstance(ev, m.Membership):
                self.membership.append((time.monotonic(), ev))
            elif ev.fate == "delivered":
                self.delivered += 1
            self.cond.notify_all()

    def _on_stats(self, key: str, payload: bytes) -> None:
        st = m.decode(payload, m.Stats)
        with self.cond:
            self.stats[st.id] = st
            self.cond.notify_all()

    def wait_for(self, predicate, timeout_s: float, what: str):
        with self.cond:
            ok = self.cond.wait_for(predicate, timeout=timeout_s)
        if not ok:
            silent = self.dump_stacks()
            logs = {n: self.log(n)[-600:] for n in self.procs if n not in silent}
            stacks = {n: self.log(n)[-3000:] for n in silent}
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; logs: {logs}; "
                                 f"where the processes that had logged nothing were: {stacks}")
        return ok

    def dump_stacks(self, timeout_s: float = 5.0) -> list[str]:
        """Every live process whose log is empty is asked for its threads' stacks (SIGUSR1:
        ``fleet.cli`` registers faulthandler on it), so a failure says where it was stuck.
        Returns their names once each has written them (or ``timeout_s`` has passed)."""
        silent = [n for n, p in self.procs.items() if p.poll() is None and not self.log(n).strip()]
        for n in silent:
            self.procs[n].send_signal(signal.SIGUSR1)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not all("File " in self.log(n) for n in silent):
            time.sleep(0.1)          # polling the logs the processes write, bounded by the deadline
        return silent

    def t_s(self, vid: str) -> float:
        nav = self.nav.get(vid)
        return nav.t_ns * 1e-9 if nav else -1.0

    def coordination_error(self, ids) -> float:
        g = [self.nav[i].gamma for i in ids]
        return max(g) - min(g)

    # -- teardown -------------------------------------------------------------------------
    def stop(self, name: str, sig=signal.SIGINT, timeout_s: float = 15.0) -> int:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(sig)
        try:
            return p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            raise AssertionError(f"{name} did not stop within {timeout_s} s after {sig!r}") from None

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 15
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
