"""The ``Bus`` protocol and its in-process implementation.

A bus moves opaque payloads (bytes) between key expressions, with Zenoh's
semantics reduced to what shoal uses: publish, subscribe with ``*``/``**``
wildcards, and liveliness tokens. ``MemoryBus`` delivers synchronously, in
subscription order, inside ``publish``: with a discrete clock the whole run is
deterministic. Node callbacks must only enqueue (DESIGN.md); all logic runs in
their ``step``.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from typing import Protocol

from shoal.keys import keyexpr_matches

Callback = Callable[[str, bytes], None]
LivelinessCallback = Callable[[str, bool], None]
GapCallback = Callable[[str, int, int, int], None]     # key, publisher's life, first, last missing


class Inbox:
    """What bus callbacks put and a node's ``tick`` drains: thread-safe (Zenoh calls
    back on its own threads), optionally setting an event to wake a waiting loop."""

    __slots__ = ("_items", "_lock", "wake")

    def __init__(self, wake: threading.Event | None = None) -> None:
        self._items: list = []
        self._lock = threading.Lock()
        self.wake = wake

    def put(self, item) -> None:
        with self._lock:
            self._items.append(item)
        if self.wake is not None:
            self.wake.set()

    def drain(self) -> list:
        with self._lock:
            items, self._items = self._items, []
        return items

    def __len__(self) -> int:
        return len(self._items)


class RejectLog:
    """Log each kind of rejected input once, the first time it is counted."""

    def __init__(self, log: Callable[[str], None], who: str) -> None:
        self.log, self.who, self.seen = log, who, set()

    def check(self, *counters) -> None:
        for counter in counters:
            for kind, n in list(counter.items()):
                if n and kind not in self.seen:
                    self.seen.add(kind)
                    self.log(f"{self.who}: rejecting malformed input ({kind}); counted in its stats, "
                             "logged once per kind")


class Subscription(Protocol):
    def undeclare(self) -> None: ...


class Token(Protocol):
    def undeclare(self) -> None: ...


class Bus(Protocol):
    def publish(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, keyexpr: str, callback: Callback, on_gap: GapCallback | None = None) -> Subscription:
        """``on_gap``: told of every message a publisher numbered that never came (Zenoh)."""
        ...

    def declare_token(self, key: str) -> Token: ...

    def subscribe_liveliness(
        self, keyexpr: str, callback: LivelinessCallback
    ) -> Subscription: ...

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> Subscription: ...

    def query(self, key: str, timeout_s: float = 1.0) -> list[bytes]: ...

    def query_keyed(self, key: str, timeout_s: float = 1.0) -> list[tuple[str, bytes]]:
        """Every answer with the key it was given on (who answered: ``shoal.trust``)."""
        ...

    def close(self) -> None: ...


class _MemorySub:
    __slots__ = ("_bus", "_entry")

    def __init__(self, bus: MemoryBus, entry: list) -> None:
        self._bus, self._entry = bus, entry

    def undeclare(self) -> None:
        bus = self._bus
        for table in (bus._subs, bus._live_subs, bus._queryables, bus._wild,
                      bus._exact.get(self._entry[0], ())):
            if self._entry in table:
                table.remove(self._entry)
        bus._route_cache.clear()


class _MemoryToken:
    __slots__ = ("_bus", "key")

    def __init__(self, bus: MemoryBus, key: str) -> None:
        self._bus, self.key = bus, key

    def undeclare(self) -> None:
        self._bus._drop_token(self.key)


class MemoryBus:
    """Synchronous, deterministic, single-process bus."""

    def __init__(self) -> None:
        self._subs: list[list] = []          # [keyexpr, callback, order]
        # the same subscriptions indexed: a key's route is its exact subscriptions and the
        # wildcard ones that match, in subscription order (a fleet of n vehicles has ~2n exact
        # ones: matching every key against all of them was O(n^2), 21 s of 51 at 600 vehicles)
        self._exact: dict[str, list[list]] = {}
        self._wild: list[list] = []
        self._order = 0
        self._live_subs: list[list] = []
        self._tokens: dict[str, int] = {}
        self._route_cache: dict[str, list[Callback]] = {}
        self._queryables: list[list] = []
        self.published = 0

    def publish(self, key: str, payload: bytes) -> None:
        self.published += 1
        route = self._route_cache.get(key)
        if route is None:
            hits = [*self._exact.get(key, ()), *(e for e in self._wild if keyexpr_matches(e[0], key))]
            hits.sort(key=lambda e: e[2])
            route = self._route_cache[key] = [e[1] for e in hits]
        for cb in route:
            cb(key, payload)

    def subscribe(self, keyexpr: str, callback: Callback, on_gap: GapCallback | None = None) -> _MemorySub:
        entry = [keyexpr, callback, self._order]   # in process, nothing is ever lost: no gap to tell
        self._order += 1
        self._subs.append(entry)
        if "*" in keyexpr:
            self._wild.append(entry)
        else:
            self._exact.setdefault(keyexpr, []).append(entry)
        self._route_cache.clear()
        return _MemorySub(self, entry)

    def declare_token(self, key: str) -> _MemoryToken:
        self._tokens[key] = self._tokens.get(key, 0) + 1
        if self._tokens[key] == 1:
            self._notify(key, True)
        return _MemoryToken(self, key)

    def _drop_token(self, key: str) -> None:
        n = self._tokens.get(key, 0)
        if n <= 0:
            return
        if n == 1:
            del self._tokens[key]
            self._notify(key, False)
        else:
            self._tokens[key] = n - 1

    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback) -> _MemorySub:
        entry = [keyexpr, callback]
        self._live_subs.append(entry)
        for key in sorted(self._tokens):
            if keyexpr_matches(keyexpr, key):
                callback(key, True)
        return _MemorySub(self, entry)

    def _notify(self, key: str, alive: bool) -> None:
        for pattern, cb in list(self._live_subs):
            if keyexpr_matches(pattern, key):
                cb(key, alive)

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> _MemorySub:
        entry = [key, reply]
        self._queryables.append(entry)
        return _MemorySub(self, entry)

    def query(self, key: str, timeout_s: float = 1.0) -> list[bytes]:
        return [b for _, b in self.query_keyed(key, timeout_s)]

    def query_keyed(self, key: str, timeout_s: float = 1.0) -> list[tuple[str, bytes]]:
        out = [(k, reply()) for k, reply in self._queryables if keyexpr_matches(key, k)]
        return [(k, b) for k, b in out if b is not None]

    def close(self) -> None:
        self._queryables.clear()
        self._subs.clear()
        self._exact.clear()
        self._wild.clear()
        self._live_subs.clear()
        self._route_cache.clear()


class TrackedBus:
    """A ``Bus`` that counts, per key, what this process published and what its
    subscriptions delivered, and sets ``wake`` after every delivery.

    Live drivers run their roles on it: ``wake`` lets one loop sleep for every role's
    input at once, and the counts let a lockstep peer say "I published n messages on k
    since my last report" and a receiver wait until it holds all n (``Ledger``), whatever
    order the transport brings them in (Zenoh orders one publisher's messages per key, not
    across keys or across subscribers, which run on threads of their own)."""

    def __init__(self, inner: Bus, wake: threading.Event | None = None) -> None:
        self.inner = inner
        self.wake = wake or threading.Event()
        self.received: Counter = Counter()
        self._sent: Counter = Counter()
        self._patterns: Counter = Counter()          # keyexpr -> subscriptions alive
        self._holders: dict[str, list] = {}          # keyexpr -> its subscriptions, the counting one first
        self._matches: dict[str, bool] = {}          # key -> subscribed here (cleared on every change)
        self._lock = threading.Lock()

    def publish(self, key: str, payload: bytes) -> None:
        self.inner.publish(key, payload)
        with self._lock:
            self._sent[key] += 1

    def take_sent(self, skip=None) -> dict[str, int]:
        """What was published since the last call, per key (``skip(key)``: leave it out)."""
        with self._lock:
            sent, self._sent = self._sent, Counter()
        return {k: n for k, n in sorted(sent.items()) if not (skip and skip(k))}

    def subscribe(self, keyexpr: str, callback: Callback, on_gap: GapCallback | None = None) -> Subscription:
        """Counted once a message however many subscriptions of the same ``keyexpr`` there are
        (a host's vehicles each subscribe to the topology: counted at each, one message looked
        like n and a ledger stopped waiting for the rest); the first one alive counts."""
        received, lock, wake = self.received, self._lock, self.wake
        token = object()
        holders = self._holders

        def counted(key: str, payload: bytes) -> None:
            try:
                callback(key, payload)          # enqueue first: counted means "in the inbox"
            finally:
                subs = holders.get(keyexpr)
                if subs and subs[0] is token:
                    with lock:
                        received[key] += 1
                if not wake.is_set():       # a flag read: set() takes a lock and notifies
                    wake.set()

        with lock:
            holders.setdefault(keyexpr, []).append(token)
            self._patterns[keyexpr] += 1
            self._matches.clear()
        handle = self.inner.subscribe(keyexpr, counted) if on_gap is None else \
            self.inner.subscribe(keyexpr, counted, on_gap)
        return _TrackedSub(self, handle, keyexpr, token)

    def _undeclared(self, keyexpr: str, token) -> None:
        """A subscription went: its key no longer counts as received here once none is left
        (a ledger then stops waiting on it: a hosted vehicle that stopped gets no more)."""
        with self._lock:
            subs = self._holders.get(keyexpr, [])
            if token in subs:
                subs.remove(token)
                self._patterns[keyexpr] -= 1
                if not subs:
                    del self._holders[keyexpr], self._patterns[keyexpr]
                self._matches.clear()

    def subscribes_to(self, key: str) -> bool:
        hit = self._matches.get(key)
        if hit is None:
            with self._lock:
                patterns = list(self._patterns)
            hit = self._matches[key] = any(keyexpr_matches(p, key) for p in patterns)
        return hit

    def received_on(self, key: str) -> int:
        with self._lock:
            return self.received[key]

    def declare_token(self, key: str) -> Token:
        return self.inner.declare_token(key)

    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback) -> Subscription:
        wake = self.wake

        def woken(key: str, alive: bool) -> None:
            try:
                callback(key, alive)
            finally:
                wake.set()

        return self.inner.subscribe_liveliness(keyexpr, woken)

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> Subscription:
        return self.inner.serve(key, reply)

    def query(self, key: str, timeout_s: float = 1.0) -> list[bytes]:
        return self.inner.query(key, timeout_s)

    def query_keyed(self, key: str, timeout_s: float = 1.0) -> list[tuple[str, bytes]]:
        return self.inner.query_keyed(key, timeout_s)

    def close(self) -> None:
        self.inner.close()


class _TrackedSub:
    __slots__ = ("_bus", "_handle", "_keyexpr", "_token")

    def __init__(self, bus: TrackedBus, handle, keyexpr: str, token) -> None:
        self._bus, self._handle, self._keyexpr, self._token = bus, handle, keyexpr, token

    def undeclare(self) -> None:
        self._handle.undeclare()
        self._bus._undeclared(self._keyexpr, self._token)


class Ledger:
    """What peers said they sent against what arrived, on the keys this process receives.

    ``expect(sent)`` adds a peer's report (``Done.sent`` or ``Window.sent``); ``missing()``
    is what is still on its way. Counts are cumulative, so a report can be matched
    whatever order reports and messages arrive in; an extra message (a stray publisher on
    a key) can only make a wait end one message early, never block it."""

    def __init__(self, bus: TrackedBus) -> None:
        self.bus = bus
        self.expected: Counter = Counter()
        # the keys that may still owe messages: counts only grow, so a key found complete stays
        # so until a new report names it (a fleet of 1000 has ~4000 keys; looking at all of them
        # at every check made a big lockstep run O(n^2))
        self._pending: set[str] = set()

    def expect(self, sent: dict[str, int]) -> None:
        for key, n in sent.items():
            if n and self.bus.subscribes_to(key):
                self.expected[key] += n
                self._pending.add(key)

    def missing(self, keys=None) -> dict[str, int]:
        out, done = {}, []
        for key in self._pending:
            if keys is not None and key not in keys:
                continue
            short = self.expected[key] - self.bus.received_on(key)
            if short > 0 and self.bus.subscribes_to(key):     # nobody here receives it any more: not owed
                out[key] = short
            else:
                done.append(key)
        self._pending.difference_update(done)
        return out

    def write_off(self, missing: dict[str, int]) -> None:
        """Stop waiting for messages that will not come (a lease ran out)."""
        for key, n in missing.items():
            self.expected[key] -= n


class RoutedBus:
    """Several vehicles' own sessions as one ``Bus`` (``shoal agent --ids`` as a client, and
    under ``--tls``, where each vehicle presents its own certificate and the routers let it
    speak only as itself): what names a hosted vehicle goes on that vehicle's session (its
    keys, its liveliness token, its lockstep report, its clock answer, its subscriptions),
    the rest (the fleet's window, topology, progress, the clock's question) on ``common``.
    One session's puts keep their order on its link, so each vehicle's report still comes
    after everything it counts."""

    def __init__(self, buses: dict, common, fleet: str) -> None:
        self.buses, self.common = dict(buses), common
        self._prefix = f"shoal/{fleet}/"

    def owner(self, key: str):
        if not key.startswith(self._prefix):
            return self.common
        parts = key[len(self._prefix):].split("/")
        if len(parts) == 3 and (parts[0] == "alive" or parts[:2] == ["lockstep", "done"]):
            ident = parts[2]                                     # alive/<role>/<id>, lockstep/done/<id>
        elif parts[0] == "clock" and len(parts) == 2:            # a follower's clock/<id>
            ident = parts[1]
        else:                                                    # <id>/... (ids are never
            ident = parts[0]                                     # alive, lockstep, clock)
        return self.buses.get(ident, self.common)

    def publish(self, key: str, payload: bytes) -> None:
        self.owner(key).publish(key, payload)

    def subscribe(self, keyexpr: str, callback: Callback, on_gap: GapCallback | None = None):
        return self.owner(keyexpr).subscribe(keyexpr, callback, on_gap)

    def declare_token(self, key: str):
        return self.owner(key).declare_token(key)

    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback):
        return self.common.subscribe_liveliness(keyexpr, callback)

    def serve(self, key: str, reply):
        return self.owner(key).serve(key, reply)

    def query(self, key: str, timeout_s: float = 1.0) -> list[bytes]:
        return self.common.query(key, timeout_s)

    def query_keyed(self, key: str, timeout_s: float = 1.0):
        return self.common.query_keyed(key, timeout_s)

    @property
    def callback_errors(self) -> int:
        return sum(getattr(b, "callback_errors", 0) for b in {*self.buses.values(), self.common})

    def close(self) -> None:
        for bus in {*self.buses.values(), self.common}:
            bus.close()
