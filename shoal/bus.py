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
from collections.abc import Callable
from typing import Protocol

from shoal.keys import keyexpr_matches

Callback = Callable[[str, bytes], None]
LivelinessCallback = Callable[[str, bool], None]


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

    def subscribe(self, keyexpr: str, callback: Callback) -> Subscription: ...

    def declare_token(self, key: str) -> Token: ...

    def subscribe_liveliness(
        self, keyexpr: str, callback: LivelinessCallback
    ) -> Subscription: ...

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> Subscription: ...

    def query(self, key: str, timeout_s: float = 1.0) -> list[bytes]: ...

    def close(self) -> None: ...


class _MemorySub:
    __slots__ = ("_bus", "_entry")

    def __init__(self, bus: MemoryBus, entry: list) -> None:
        self._bus, self._entry = bus, entry

    def undeclare(self) -> None:
        for table in (self._bus._subs, self._bus._live_subs, self._bus._queryables):
            if self._entry in table:
                table.remove(self._entry)
        self._bus._route_cache.clear()


class _MemoryToken:
    __slots__ = ("_bus", "key")

    def __init__(self, bus: MemoryBus, key: str) -> None:
        self._bus, self.key = bus, key

    def undeclare(self) -> None:
        self._bus._drop_token(self.key)


class MemoryBus:
    """Synchronous, deterministic, single-process bus."""

    def __init__(self) -> None:
        self._subs: list[list] = []          # [keyexpr, callback]
        self._live_subs: list[list] = []
        self._tokens: dict[str, int] = {}
        self._route_cache: dict[str, list[Callback]] = {}
        self._queryables: list[list] = []
        self.published = 0

    def publish(self, key: str, payload: bytes) -> None:
        self.published += 1
        route = self._route_cache.get(key)
        if route is None:
            route = [cb for pattern, cb in self._subs if keyexpr_matches(pattern, key)]
            self._route_cache[key] = route
        for cb in route:
            cb(key, payload)

    def subscribe(self, keyexpr: str, callback: Callback) -> _MemorySub:
        entry = [keyexpr, callback]
        self._subs.append(entry)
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
        out = [reply() for k, reply in self._queryables if keyexpr_matches(key, k)]
        return [b for b in out if b is not None]

    def close(self) -> None:
        self._queryables.clear()
        self._subs.clear()
        self._live_subs.clear()
        self._route_cache.clear()
