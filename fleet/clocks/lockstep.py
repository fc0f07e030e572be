"""The lockstep driver: a fleet of processes as fast as its slowest, equal to a discrete run.

Conservative synchronisation. netem (the coordinator) grants a window of simulation time
``[t0, t1)`` on ``shoal/<fleet>/lockstep/window``; every member (a vehicle) runs its
steps with t < t1 as fast as it can and answers ``Done(t1)`` on
``shoal/<fleet>/lockstep/done/<id>``; netem then hands the channel every frame sent
before t1, publishes every delivery that makes final, and grants the next window.

Why the window may be that long: no frame sent at t can arrive before t + d, d = the
channel's smallest delay (fixed latency plus the shortest airtime), so no frame sent
inside a window of at most d is due inside it; a window is also cut at the arrival of
any delivery whose fate still waits on frames not yet sent (collisions, half-duplex), so
that it is released, final, before the step that uses it. At least one step.

Every report says how many messages its sender published since its previous one, per
key (``Window.sent``, ``Done.sent``); a receiver goes on only once it holds them all
(``shoal.bus.Ledger``), so nothing depends on the order Zenoh delivers keys in. The
recorder is an observer: it answers ``Done(t1)`` once it has written everything the
window's members published, and netem lets it trail by one window, no more (its memory
stays bounded whatever the speed).

Faults: a member that dies is dropped when its liveliness token goes (at once when its link
closes, within the 5 s session lease when it froze), and forgotten; one that lives but does
not answer within ``lease_s`` of wall time is dropped from that window and logged. A
vehicle or recorder that joins says hello (a ``Done`` at t = 0) and is in the next window,
starting at its t0; one that comes back under an id already seen (a restarted recorder) is a
new participant, never waited for in a window granted before its hello. A restarted netem
asks for the clock: the followers answer where they are, and it grants from there.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

from fleet.clocks.live import (
    ClockRefused,
    Outcome,
    Reporter,
    running_clock,
    serve_clock,
    set_marks,
    tick_event_roles,
)
from shoal import messages as m
from shoal.bus import Inbox, Ledger, TrackedBus
from shoal.keys import ROOT, Keys
from shoal.trust import identity_problem

LEASE_S = 5.0              # participants: wall time they wait for netem's messages of a window
SAY_SLOW_S = 5.0           # netem names the slow participants this often while it waits for them
ANNOUNCED_WAIT_S = 10.0    # a Done came: what it announced was published before it, on the same
#                            link; still missing this long after, it was lost (or never existed)
HELLO_EVERY_S = 1.0
MANY_MEMBERS = 50          # netem takes the reports of a window with more members in batches
MISSING_POLL_S = 0.002     # messages a report announced are on their way: look again this soon
BATCH_S = 0.002            # an observer takes what is arriving in batches: at full speed a recorder
#                            gets ~10 000 messages a second, and a check after each cost more than
#                            writing them (measured: 1 s of netem's 1.5 s of CPU on the paper)


def window_of(channel, dt_ns: int) -> tuple[int, str]:
    """The window length for ``channel``, and why (for the start-up log line)."""
    d = channel.min_delay_ns
    w = max(dt_ns, d // dt_ns * dt_ns)
    lat, air = channel.latency_ns * 1e-9, channel.modem.min_airtime_s
    if d == 0:
        why = "the channel's smallest delay is zero (no latency, no airtime): one-step windows"
    elif d < dt_ns:
        why = (f"the channel's smallest delay, {d * 1e-9:g} s, is shorter than a step: "
               "one-step windows")
    else:
        why = f"the channel's smallest delay: latency {lat:g} s + shortest airtime {air:g} s"
    if channel.final_horizon_ns(0) is not None:
        why += ("; a window also ends where a delivery's fate waits on frames not sent yet "
                "(collisions, half-duplex, TDMA)")
    return w, why


def _sender(key: str) -> str:
    """Who publishes on ``shoal/<fleet>/<id>/...`` (what a ``Done`` may announce: its own keys)."""
    parts = key.split("/")
    return parts[2] if len(parts) > 2 else ""


def _ceil(t_ns: int, dt_ns: int) -> int:
    return -(-t_ns // dt_ns) * dt_ns


class _Reports:
    """The ``Done`` reports seen: the latest time each sender has reached, and the ledger
    of what they said they sent.

    A report is believed only as far as its sender could have done it: its ``id`` is its
    key's (``shoal.trust``), and its ``sent`` names only the sender's own keys
    (``shoal/<fleet>/<id>/...``), each at most once a step since its previous report plus
    two a wall second (stats, announcements). Beyond that it is cut to the bound and
    counted: a forged "1000 nav" would otherwise hold every window for nav that never
    come. Rejections go into ``rejected`` (the role's own counter: its ``Stats``)."""

    def __init__(self, bus: TrackedBus, keys: Keys, dt_ns: int, rejected: Counter | None = None) -> None:
        self.event = threading.Event()     # set by a report: what a coordinator waits on
        self.inbox = Inbox(self.event)
        self.keys, self.dt_ns = keys, dt_ns
        self.reached: dict[str, int] = {}
        self.final: set[str] = set()
        self.hello: set[str] = set()
        self.restarted: set[str] = set()    # a hello from before where its id had reached: a new process
        self.ledger = Ledger(bus)
        self.rejected = Counter() if rejected is None else rejected
        self._seen_at: dict[str, float] = {}
        self._taken: set[tuple[str, int, bool]] = set()    # (id, t_ns, final) already believed
        self.horizon_ns = None           # the latest window end granted (None: not checked)
        self._sub = bus.subscribe(keys.all_done, self._on_done)

    def _on_done(self, key: str, payload: bytes) -> None:
        msg = m.decode_counted(payload, m.Done, self.rejected, "done_decode")
        if msg is None:
            return
        problem = identity_problem(self.keys, key, msg)
        if problem is not None:
            self.rejected[problem] += 1
            return
        self.inbox.put((msg, time.monotonic()))

    def _bounded(self, d: m.Done, at: float) -> dict[str, int]:
        own = f"{ROOT}/{self.keys.fleet}/{d.id}/"
        steps = max(0, d.t_ns - self.reached.get(d.id, 0)) // self.dt_ns + 1
        wall_s = at - self._seen_at.get(d.id, at)
        most = steps + 2 + int(2 * wall_s)
        sent = {}
        for key, n in d.sent.items():
            if not key.startswith(own):
                self.rejected["done_sent_foreign_key"] += 1
            elif n > most:
                self.rejected["done_sent_over_bound"] += 1
                sent[key] = most
            else:
                sent[key] = n
        return sent

    def take(self) -> None:
        for d, at in self.inbox.drain():
            if self.horizon_ns is not None and d.t_ns > self.horizon_ns():
                self.rejected["done_beyond_window"] += 1      # nobody was granted that far
                continue
            if (d.id, d.t_ns, d.final) in self._taken:
                if d.sent:                   # one Done per window and sender says what it sent
                    self.rejected["done_duplicate"] += 1
                    continue
                # the same again with nothing sent: a hello (a participant waiting for a grant)
            else:
                self._taken.add((d.id, d.t_ns, d.final))
            if d.id in self.hello and not d.sent and not d.final and d.t_ns < self.reached.get(d.id, -1):
                self.restarted.add(d.id)
            self.ledger.expect(self._bounded(d, at))
            self._seen_at[d.id] = at
            self.hello.add(d.id)
            if d.t_ns >= self.reached.get(d.id, -1):
                self.reached[d.id] = d.t_ns
            if d.final:
                self.final.add(d.id)

    def close(self) -> None:
        self._sub.undeclare()


class LockstepCoordinator:
    """netem's side: grants windows, waits for the members and the observers."""

    def __init__(self, medium, bus: TrackedBus, keys: Keys, scn, *, end_ns: int, log,
                 wait_for=(), require=(), ready_timeout_s: float = 30.0,
                 lease_s: float | None = None) -> None:
        self.medium, self.bus, self.keys, self.scn, self.log = medium, bus, keys, scn, log
        self.end_ns, self.lease_s = end_ns, lease_s
        self.wait_for, self.require, self.ready_timeout_s = wait_for, require, ready_timeout_s
        self.dt_ns = medium.dt_ns
        self.window_ns, self.why = window_of(medium.channel, self.dt_ns)
        self.t_ns = 0
        self.windows = 0
        self.dropped: dict[str, int] = {}         # by --lease-s: alive, never answered
        self.written_off: dict[str, int] = {}     # messages announced by one who is gone
        self.lost: set[str] = set()               # members whose token went before the end
        self.slow_waits = 0
        self.reporter = Reporter([medium], bus, keys, log)

    def _extra(self, role):
        return {"windows": self.windows, "window_ns": self.window_ns,
                "members_dropped": sum(self.dropped.values()), "members_lost": len(self.lost),
                "messages_written_off": sum(self.written_off.values()), "slow_waits": self.slow_waits}, 0.0

    def _start_time(self, stop: threading.Event) -> int | None:
        info = running_clock(self.bus, self.keys, self.medium.presence, self.scn, stop, self.log,
                             end_ns=self.end_ns, rejected=self.medium._rejected,
                             wait_for=self.wait_for, require=self.require, timeout_s=self.ready_timeout_s)
        if stop.is_set():
            return None
        if info is not None and info.kind != "lockstep":
            raise ClockRefused("netem: the fleet runs a paced clock (rtf "
                               f"{info.rtf:g}); start netem with that --rtf to join it, not --rtf max")
        if info is not None:
            self.log(f"netem: joined the lockstep clock at t = {info.t_ns * 1e-9:.2f} s")
            return info.t_ns
        return 0

    def _next_end(self, t: int) -> int:
        t1 = min(t + self.window_ns, self.end_ns)
        head = self.medium.channel.next_due_ns()      # a delivery whose fate is not final yet
        if head is not None:
            t1 = min(t1, max(t + self.dt_ns, _ceil(head, self.dt_ns)))
        return t1

    def _wait(self, stop, reports: _Reports, members, until: int, observers, obs_until: int,
              *, final: bool = False) -> bool:
        """Until every member has reached ``until``, every observer ``obs_until`` (``final``:
        has finished), and every message they said they sent is here. A participant whose
        token is alive is waited for, however slow (a line every ``SAY_SLOW_S`` names who and
        for how long); only a lost token lets it go, and what it said it sent with it. With
        a ``lease_s``, one alive but silent that long is dropped from the window, and the run
        is one that went on without it. False if stopped."""
        presence, wake = self.medium.presence, reports.event
        began = time.monotonic()
        said = began
        since: dict[str, float] = {}      # sender -> when it first owed announced messages
        let_go: set[str] = set()
        many = len(members) > MANY_MEMBERS
        while not stop.is_set():
            wake.clear()
            if many:
                # the reports of a big fleet come by the hundred: take them in batches (a scan of
                # every member and every announced key after each one was O(n^2) a window)
                stop.wait(BATCH_S)
            reports.take()
            alive_agents, alive_obs = presence.ids("agent"), presence.ids("recorder")
            # gone (its token: forgotten between windows, once its last Done has had time to
            # come; a vehicle that ran to its end exits at once), or back as a new process that
            # never saw this window (its hello from before where it had reached): not waited
            # for in this window again
            gone = [v for v in members if v not in alive_agents]
            let_go.update(gone + [o for o in observers if o not in alive_obs])
            for who in reports.restarted & (set(members) | set(observers)):
                self._gone(who, reports, final)
                reports.restarted.discard(who)
                reports.hello.add(who)          # the new one said hello: in the next window
                let_go.add(who)
            waiting = [v for v in members if v in alive_agents and v not in let_go
                       and reports.reached.get(v, -1) < until]
            waiting += [o for o in observers if o in alive_obs and o not in let_go and (
                o not in reports.final if final else reports.reached.get(o, -1) < obs_until)]
            missing = reports.ledger.missing()
            if not waiting and not missing:
                return True
            now = time.monotonic()
            # messages announced by one who is not being waited for (its Done came, or its
            # token went): they were put before, so they are on their way; one that misses
            # some ANNOUNCED_WAIT_S later lost them on the way or announced what never was
            owed = {k: n for k, n in missing.items() if _sender(k) not in waiting}
            for who in {_sender(k) for k in owed}:
                since.setdefault(who, now)
            for who in list(since):
                if who not in {_sender(k) for k in owed}:
                    del since[who]
            late = {k: n for k, n in owed.items() if now - since[_sender(k)] >= ANNOUNCED_WAIT_S}
            if late:
                reports.ledger.write_off(late)
                whom = sorted({_sender(k) for k in late})
                for k, n in late.items():
                    if not final:             # the run is over: nothing of it waited on them
                        self.written_off[_sender(k)] = self.written_off.get(_sender(k), 0) + n
                self.log(f"netem: lockstep window [{self.t_ns * 1e-9:.2f}, {until * 1e-9:.2f}) s: "
                         f"{sum(late.values())} messages announced by {', '.join(whom)} never came within "
                         f"{ANNOUNCED_WAIT_S:g} s of its Done (or of its token going): going on without them")
                for who in whom:
                    since.pop(who, None)
                continue
            slow = waiting or sorted({_sender(k) for k in missing})
            if self.lease_s is not None and now - began >= self.lease_s:
                for who in slow:
                    self.dropped[who] = self.dropped.get(who, 0) + 1
                self.log(f"netem: lockstep window [{self.t_ns * 1e-9:.2f}, {until * 1e-9:.2f}) s: no answer "
                         f"within --lease-s {self.lease_s:g} s from {', '.join(slow)} (alive)"
                         + (f"; {sum(missing.values())} messages announced never came" if missing else "")
                         + "; going on without them: this run is not the discrete one")
                reports.ledger.write_off(missing)
                for who in waiting:
                    reports.reached[who] = max(until, obs_until)
                return True
            if now - said >= SAY_SLOW_S:
                said = now
                what = (f"{sum(missing.values())} announced messages from " if not waiting else "")
                self.log(f"netem: lockstep window [{self.t_ns * 1e-9:.2f}, {until * 1e-9:.2f}) s: waiting "
                         f"{now - began:.0f} s for {what}{', '.join(slow)} (alive: waited for until its "
                         "token goes)")
                self.slow_waits += 1
            self.reporter.beat(self.t_ns, self._extra)
            # woken by a report; membership changes and late messages are looked at soon anyway
            wake.wait(MISSING_POLL_S if missing else min(0.25, self.reporter.seconds_to_next() or 0.25))
        return False

    def _gone(self, who: str, reports: _Reports, final: bool = False) -> None:
        """``who``'s token went: it is let go, and forgotten. A process that comes back under the
        same id (a recorder or a vehicle restarted) is a new participant: it is waited for only
        from the window after its own hello, never in a window granted before it was there to
        see it (a restarted recorder waited for in such a window held the run forever)."""
        if who in reports.hello and who not in reports.final:
            reports.hello.discard(who)
            reports.reached.pop(who, None)
            if not final and who not in self.lost:
                self.lost.add(who)
                self.log(f"netem: lockstep: {who} is gone (its token) at t = {self.t_ns * 1e-9:g} s, before "
                         "the end: the run goes on without it")

    def _greet(self, stop: threading.Event, reports: _Reports) -> None:
        """Before the first window: every process alive now has found the clock and said
        hello (so the first window has them all), or the ready time has run out."""
        presence = self.medium.presence
        deadline = time.monotonic() + self.ready_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            self.bus.wake.clear()
            reports.take()
            alive = presence.ids("agent") | presence.ids("recorder")
            if alive <= reports.hello:
                return
            self.bus.wake.wait(0.25)
        late = (presence.ids("agent") | presence.ids("recorder")) - reports.hello
        if late and not stop.is_set():
            self.log(f"netem: starting without {', '.join(sorted(late))}: alive but not following the "
                     "lockstep clock yet (they join a later window)")

    def run(self, stop: threading.Event) -> Outcome:
        out = Outcome(driver="lockstep")
        start = self._start_time(stop)
        if start is None:
            out.why = "signal"
            return out
        self.t_ns = t = start
        self.granted_ns = t
        # no member can be past the window granted: a nav beyond it is a forgery
        self.medium.nav_horizon_ns = lambda: self.granted_ns
        began = time.monotonic()
        self.log(f"netem: lockstep clock, windows of up to {self.window_ns * 1e-9:g} s of simulation "
                 f"time: {self.why}")
        served = serve_clock(self.bus, self.keys, lambda: m.ClockInfo(
            kind="lockstep", window_ns=self.window_ns, t_ns=self.t_ns))
        reports = _Reports(self.bus, self.keys, self.dt_ns, self.medium._rejected)
        reports.horizon_ns = lambda: self.granted_ns
        self._greet(stop, reports)
        seq = 0
        medium, publish, skip = self.medium, self.bus.publish, self.keys.is_lockstep
        before: list[str] = []
        try:
            while not stop.is_set():
                medium.tick(t)
                reports.take()
                members = sorted(v for v in medium.presence.ids("agent") if v in reports.hello)
                observers = sorted(o for o in medium.presence.ids("recorder") if o in reports.hello)
                for who in set(before) - set(members) - set(observers) - reports.final:
                    self._gone(who, reports)
                before = members + observers
                if t >= self.end_ns:
                    self.reporter.beat(t, self._extra, final=True)
                    publish(self.keys.window, m.encode(m.Window(
                        seq=seq, t0_ns=t, t1_ns=t, members=members, observers=observers,
                        sent=self.bus.take_sent(skip=skip), final=True)))
                    wall = time.monotonic() - began
                    speed = (t - start) * 1e-9 / max(wall, 1e-9)
                    self.log(f"netem: the run ended at t = {t * 1e-9:g} s after {self.windows} windows, "
                             f"{wall:.2f} s of wall time ({speed:.0f}x real time)")
                    self._wait(stop, reports, [], t, observers, t, final=True)
                    out.why = "end"
                    break
                t1 = self._next_end(t)
                self.granted_ns = t1
                publish(self.keys.window, m.encode(m.Window(
                    seq=seq, t0_ns=t, t1_ns=t1, members=members, observers=observers,
                    sent=self.bus.take_sent(skip=skip))))
                self.windows += 1
                # the next window only once the observers have finished the one before this: they
                # trail by one window, no more (``prev_t0``, the previous window's start, let them
                # trail by two: a window granted while the recorder still had two to write)
                if not self._wait(stop, reports, members, t1, observers, t):
                    break
                seq, t = seq + 1, t1
                self.t_ns = t
                self.reporter.beat(t, self._extra)
            else:
                out.why = "signal"
            if out.why != "end":
                out.why = out.why or "signal"
                self.reporter.beat(t, self._extra, final=True)
        finally:
            reports.close()
            served.undeclare()
        out.went_without = sorted(self.lost | set(self.dropped) | set(self.written_off))
        return out


class LockstepParticipant:
    """Every other process: runs its vehicles through each window granted to them; a
    recorder answers as an observer; a viewer just draws what comes."""

    def __init__(self, roles, bus: TrackedBus, keys: Keys, info: m.ClockInfo, *, log, dt_ns: int,
                 presence=None, lease_s: float = LEASE_S) -> None:
        self.roles, self.bus, self.keys, self.log = list(roles), bus, keys, log
        self.dt_ns = dt_ns
        self.window_ns, self.lease_s = info.window_ns, lease_s
        self.stepped = [r for r in self.roles if r.stepped]
        self.observers = [r for r in self.roles if r.kind == "recorder"]
        self.reporter = Reporter(self.roles, bus, keys, log)
        set_marks(self.roles, 20 * info.window_ns)     # the last 8 marks span 160 windows
        self.presence = presence
        self.reached = info.t_ns
        self.started: set[str] = set()       # the stepped roles granted a window already
        for role in self.stepped:
            role.defer_leave = True          # a vehicle that stops is reported, then let go
        self.waited_s = 0.0
        self.windows = 0

    def _extra(self, role):
        if role.stepped or role.kind == "recorder":
            return {"windows": self.windows, "wait_ms": int(self.waited_s * 1e3)}, 0.0
        return {}, 0.0

    def _ids(self) -> list[tuple[str, str]]:
        # a hosted vehicle that stopped alone (``VehicleNode.contain``) is no member any more
        return [(r.kind, r.id) for r in (*self.stepped, *self.observers)
                if getattr(r, "stopped", None) is None or getattr(r, "leaving", False)]

    def _report(self, t_ns: int, seq: int, final: bool = False, hello: bool = False) -> None:
        sent = self.bus.take_sent(skip=self.keys.is_lockstep)
        if hello:
            # whoever hears a hello counts from here: what this process published while it
            # waited (re-announcements, stats) went out while no netem may have listened
            sent = {}
        # each report says what its own participant sent, on its own keys (netem believes no
        # more: ``_Reports._bounded``); a host's vehicles share the session, whose order on its
        # link keeps every put before the Done that counts it
        prefix = f"{ROOT}/{self.keys.fleet}/"
        mine: dict[str, dict[str, int]] = {}
        for key, n in sent.items():
            owner = key[len(prefix):].split("/", 1)[0] if key.startswith(prefix) else ""
            mine.setdefault(owner, {})[key] = n
        for kind, ident in self._ids():
            self.bus.publish(self.keys.done(ident), m.encode(m.Done(
                t_ns=t_ns, seq=seq, role=kind, id=ident, sent=mine.get(ident, {}), final=final)))
        for role in self.stepped:            # stopped in this window: reported, now it goes
            if getattr(role, "leaving", False):
                role.leave()

    def _hold(self, stop, ready, what: str, ledger: Ledger | None = None) -> bool:
        """Wait (writing observers' input meanwhile) until ``ready()``; after the lease,
        say what never came and go on, writing off what ``ledger`` still misses (counted:
        ``announced_never_came``) so that no later window waits for it again. False if stopped."""
        deadline = time.monotonic() + self.lease_s
        t0 = time.monotonic()
        wake = self.bus.wake
        while not stop.is_set():
            wake.clear()
            if ready():
                self.waited_s += time.monotonic() - t0
                return True
            if time.monotonic() >= deadline:
                self.log(f"lockstep: {what} did not come within {self.lease_s:g} s; going on")
                missing = ledger.missing() if ledger is not None else {}
                if missing:
                    ledger.write_off(missing)
                    for role in self.observers:
                        counter = getattr(role, "_rejected", None)
                        if counter is not None:
                            counter["announced_never_came"] += sum(missing.values())
                return True
            tick_event_roles(self.roles, self.reached)
            wake.wait(0.25)
            if self.observers:
                stop.wait(BATCH_S)
        return False

    def run(self, stop: threading.Event) -> Outcome:
        out = Outcome(driver="lockstep")
        windows = Inbox()
        sub = self.bus.subscribe(self.keys.window, lambda k, p: windows.put(p))
        reports = _Reports(self.bus, self.keys, self.dt_ns, getattr(self.observers[0], "_rejected", None)) \
            if self.observers else None
        served = serve_clock(self.bus, self.keys, lambda: m.ClockInfo(
            kind="lockstep", window_ns=self.window_ns, t_ns=self.reached), ident=self.roles[0].id)
        said_hello = 0.0
        ledger = reports.ledger if reports else Ledger(self.bus)
        last_t1 = -1
        last_members: list[str] = []
        try:
            while not stop.is_set():
                self.bus.wake.clear()
                grants = []
                for payload in windows.drain():
                    try:
                        grants.append(m.decode(payload, m.Window))
                    except m.DecodeError:
                        continue
                grants.sort(key=lambda g: (g.t0_ns, g.final))
                if grants:
                    said_hello = time.monotonic()
                elif self._ids() and time.monotonic() - said_hello >= HELLO_EVERY_S:
                    # hello: to a netem that does not know us yet (a join, a restarted netem)
                    self._report(self.reached if self.started else 0, 0, hello=True)
                    said_hello = time.monotonic()
                for g in grants:
                    if g.t1_ns <= last_t1 and not g.final:
                        continue                    # an old window (a restarted netem's first is newer)
                    ledger.expect(g.sent)
                    if g.final:
                        out.why = "end"
                        break
                    last_t1, last_members = g.t1_ns, g.members
                    if not self._window(stop, g, ledger, reports):
                        break
                if out.why == "end":
                    break
                if self.stepped and all(r.due_ns() is None for r in self.stepped):
                    out.why = "end"
                    break
                tick_event_roles(self.roles, self.reached)
                self.reporter.beat(self.reached, self._extra)
                self.bus.wake.wait(min(0.25, self.reporter.seconds_to_next() or 0.25))
                if self.observers:
                    stop.wait(BATCH_S)
            else:
                out.why = "signal"
            if out.why == "end" and self.observers:
                alive = (lambda: self.presence.ids("agent")) if self.presence else (lambda: set())

                def all_in() -> bool:
                    reports.take()
                    living = alive()             # once a check: it is a set of the whole fleet
                    return not ledger.missing() and all(
                        v in reports.final or v not in living for v in last_members)

                self._hold(stop, all_in, "the last messages of the run", ledger)
            tick_event_roles(self.roles, self.reached)
            self.reporter.beat(self.reached, self._extra, final=True)
            if out.why == "end" and self._ids():
                self._report(self.reached, 0, final=True)
        finally:
            sub.undeclare()
            served.undeclare()
            if reports:
                reports.close()
        out.steps = {r.id: r.vehicle.counters.steps for r in self.stepped}
        return out

    def _window(self, stop, g: m.Window, ledger: Ledger, reports: _Reports | None) -> bool:
        mine = [r for r in self.stepped if r.id in g.members]
        watching = [r for r in self.observers if r.id in g.observers]
        if not mine and not watching:
            return True
        for role in mine:       # each vehicle joins at its own first window (a host's may differ)
            if role.id not in self.started and role.due_ns() is not None and role.due_ns() < g.t0_ns:
                role.start_at(g.t0_ns)
                if g.t0_ns:
                    self.log(f"{role.id}: joining at t = {g.t0_ns * 1e-9:.2f} s of simulation time")
            self.started.add(role.id)
        if watching:
            self.started.add("")             # an observer's process has started too
        # netem's own (trusted: under TLS nobody else publishes them) are not written off: slow
        # ones still count for the next window
        if not self._hold(stop, lambda: not ledger.missing(), f"netem's messages of window {g.seq}"):
            return False
        for role in mine:
            while (due := role.due_ns()) is not None and due < g.t1_ns:
                role.tick(due)
        if watching:
            alive = (lambda: self.presence.ids("agent")) if self.presence else (lambda: set(g.members))

            def members_done() -> bool:
                reports.take()
                living = alive()                 # once a check (it was once a member: O(n^2))
                return all(reports.reached.get(v, -1) >= g.t1_ns or v not in living for v in g.members) \
                    and not ledger.missing()

            if not self._hold(stop, members_done, f"the members' messages of window {g.seq}", ledger):
                return False
            for role in watching:
                role.tick(g.t1_ns)
        self.windows += 1
        self.reached = g.t1_ns
        self.reporter.beat(self.reached, self._extra)
        self._report(g.t1_ns, g.seq)
        return True
