"""``ZenohBus``: the ``Bus`` protocol over Eclipse Zenoh (peer mode, explicit endpoints).

Defaults that matter here (measured, NOTES.md): ``zenoh.Config()`` listens on
``tcp/[::]:0`` and scouts by multicast, so both are always overridden: multicast
scouting off, every endpoint explicit (``tcp/127.0.0.1:<port>`` on a developer
machine and in tests). The lease is 5 s (``DEFAULT_LEASE_MS``): a killed process is lost at
once (its link closes), a frozen one within 5 s. Each callback subscriber runs on a non-daemon Zenoh thread:
``close()`` (or ``with``) must be called, or Ctrl-C leaves the process alive.

Payload callbacks get ``(key, bytes)``; liveliness callbacks ``(key, alive)``.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from shoal.bus import Callback, GapCallback, LivelinessCallback
from shoal.protocol import encoding_for_key

# The session lease: a process that has not been heard for this long is gone (its tokens
# with it). 1 s was too short under load: 60 lockstep vehicles on two cores lost 17 tokens in
# a 20 s run (sessions expired while their processes waited for the CPU, then came back),
# and netem went on without them; at 3 s and 5 s none. A killed process is gone at once
# (its TCP link closes); only a frozen one waits for the lease.
DEFAULT_LEASE_MS = 5000
# Every put carries an attachment of 16 bytes: the publishing session's life (a random u64,
# new at every open) and the put's number on its key in that life (u64, from 0), both big
# endian (docs/PROTOCOL.md, "Sequence numbers"). A subscriber that asks (``on_gap``) learns
# of every number that never came: a message lost between two that came.
SEQ = struct.Struct(">QQ")
# ``recovery`` (``--cache N``): every publisher keeps its key's last N puts (Zenoh's advanced
# publisher: a cache and a sporadic heartbeat of its latest number, sent only when it changed,
# this often), and a subscriber that asks for gaps (the recorder) asks it for any number it
# missed: a session that dropped and came back within its lease, a router restarted. What the
# cache no longer holds is still a gap, recorded as before.
RECOVERY_HEARTBEAT_S = 1.0


class BusConfigError(ValueError):
    """Bad Zenoh settings (endpoint syntax, config file): user input, exit code 2."""


@dataclass(frozen=True)
class ZenohSettings:
    """The zenoh-python examples' flags: --mode, --connect, --listen, --config."""

    mode: str = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    config_file: str | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    tls: dict | None = None            # ``fleet.secure.TlsFiles.zenoh_settings()``: TLS only, mutual
    access_control: dict | None = None  # a router's ACL (``fleet.secure.acl``)
    recovery: int = 0                   # puts each publisher keeps per key for recovery (0: none)

    def to_config(self):
        import zenoh

        for ep in [*self.connect, *self.listen]:
            proto, sep, addr = ep.partition("/")
            if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not addr:
                raise BusConfigError(f"endpoint {ep!r} is not of the form tcp/<host>:<port>")
        if self.tls is not None:
            plain = [ep for ep in [*self.connect, *self.listen] if not ep.startswith("tls/")]
            if plain:
                raise BusConfigError("with --tls every endpoint is tls/<host>:<port>; "
                                     f"not {', '.join(plain)}")
        if not isinstance(self.recovery, int) or self.recovery < 0:
            raise BusConfigError(f"recovery {self.recovery!r} must be a whole number of messages, 0 or more")
        if self.mode not in ("peer", "client", "router"):
            raise BusConfigError(f"mode {self.mode!r} must be peer, client or router")
        if self.config_file:
            try:
                conf = zenoh.Config.from_json5(Path(self.config_file).read_text())
            except OSError as exc:
                raise BusConfigError(f"cannot read zenoh config {self.config_file!r}: {exc}") from None
            except Exception as exc:  # zenoh reports parse errors as its own exception type
                raise BusConfigError(f"zenoh config {self.config_file!r}: {exc}") from None
        else:
            conf = zenoh.Config()
        try:
            conf.insert_json5("mode", json.dumps(self.mode))
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            conf.insert_json5("transport/link/tx/lease", str(int(self.lease_ms)))
            # Reconnect within a second of the medium coming back (a restarted netem, a
            # network cut healed); Zenoh's default backoff grows to 4 s.
            conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
            for path, value in (self.tls or {}).items():
                conf.insert_json5(path, json.dumps(value))
            if self.access_control is not None:
                conf.insert_json5("access_control", json.dumps(self.access_control))
        except Exception as exc:
            raise BusConfigError(f"zenoh settings rejected: {exc}") from None
        return conf


CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


class _Handle:
    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare = undeclare
        self._done = False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            with contextlib.suppress(Exception):  # the session may already be closed
                self._undeclare()


class ZenohBus:
    def __init__(self, settings: ZenohSettings) -> None:
        import zenoh

        self._zenoh = zenoh
        try:
            self.session = zenoh.open(settings.to_config())
        except BusConfigError:
            raise
        except Exception as exc:
            raise BusConfigError(f"cannot open a zenoh session: {exc}") from None
        self._publishers: dict[str, list] = {}          # key -> [publisher, next number]
        self.recovery = settings.recovery
        self.life = int.from_bytes(os.urandom(8), "big")
        self._lock = threading.Lock()
        self._closed = False
        self.callback_errors = 0

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:          # one number per put, in the order of the puts on the key
            slot = self._publishers.get(key)
            if slot is None:
                # BLOCK, not Zenoh's default DROP: under a burst (a flood of garbage,
                # a slow disk under the recorder) good messages are delayed, not lost.
                # Every put names its format and type (``shoal.protocol``): a stock
                # Zenoh tool can tell what it got.
                slot = self._publishers[key] = [self._declare_publisher(key), 0]
            n = slot[1]
            slot[1] = n + 1
            slot[0].put(payload, attachment=SEQ.pack(self.life, n))

    def _declare_publisher(self, key: str):
        z = self._zenoh
        opts = {"congestion_control": z.CongestionControl.BLOCK,
                "encoding": z.Encoding(encoding_for_key(key))}
        if not self.recovery:
            return self.session.declare_publisher(key, **opts)
        from zenoh import ext

        return ext.declare_advanced_publisher(
            self.session, key, **opts, cache=ext.CacheConfig(max_samples=self.recovery),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=None,
                                                          sporadic_heartbeat=RECOVERY_HEARTBEAT_S))

    def subscribe(self, keyexpr: str, callback: Callback, on_gap: GapCallback | None = None) -> _Handle:
        """``on_gap(key, life, first, last)``: numbers first..last of one publisher's life on
        ``key`` never came (called on Zenoh's thread, before the message after them). With
        ``recovery``, a subscriber that asks for gaps first asks the publisher for them (its
        cache, ``RECOVERY_HEARTBEAT_S``): only what it no longer holds is a gap."""
        if on_gap is None:
            def on_sample(sample) -> None:
                try:
                    callback(str(sample.key_expr), sample.payload.to_bytes())
                except Exception:  # a callback must never kill Zenoh's thread
                    self.callback_errors += 1
        else:
            expected: dict[tuple[str, int], int] = {}
            unpack, size = SEQ.unpack, SEQ.size

            def on_sample(sample) -> None:
                try:
                    key = str(sample.key_expr)
                    att = sample.attachment
                    if att is not None:
                        raw = att.to_bytes()
                        if len(raw) == size:
                            life, n = unpack(raw)
                            want = expected.get((key, life))
                            if want is not None and n > want:
                                on_gap(key, life, want, n - 1)
                            if want is None or n >= want:
                                expected[(key, life)] = n + 1
                    callback(key, sample.payload.to_bytes())
                except Exception:
                    self.callback_errors += 1

        if on_gap is not None and self.recovery:
            from zenoh import ext

            recovery = ext.RecoveryConfig(periodic_queries=None, heartbeat=True)
            sub = ext.declare_advanced_subscriber(self.session, keyexpr, on_sample, recovery=recovery)
        else:
            sub = self.session.declare_subscriber(keyexpr, on_sample)
        return _Handle(sub.undeclare)

    def declare_token(self, key: str) -> _Handle:
        token = self.session.liveliness().declare_token(key)
        return _Handle(token.undeclare)

    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback) -> _Handle:
        put = self._zenoh.SampleKind.PUT

        def on_sample(sample) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == put)
            except Exception:
                self.callback_errors += 1

        sub = self.session.liveliness().declare_subscriber(keyexpr, on_sample, history=True)
        return _Handle(sub.undeclare)

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> _Handle:
        """A queryable on ``key`` answering ``reply()`` (no answer when it returns None)."""

        encoding = self._zenoh.Encoding(encoding_for_key(key))

        def on_query(query) -> None:
            try:
                data = reply()
                if data is not None:
                    query.reply(key, data, encoding=encoding)
            except Exception:
                self.callback_errors += 1

        q = self.session.declare_queryable(key, on_query)
        return _Handle(q.undeclare)

    def query(self, key: str, timeout_s: float = 1.0) -> list[bytes]:
        """Every answer of every queryable on ``key`` (no consolidation, all targets)."""
        return [b for _, b in self.query_keyed(key, timeout_s)]

    def query_keyed(self, key: str, timeout_s: float = 1.0) -> list[tuple[str, bytes]]:
        """``query``, each answer with the key it came on (under ``--tls`` the routers let a
        process answer only on its own keys: the key says who answered)."""
        z = self._zenoh
        out = []
        replies = self.session.get(key, timeout=timeout_s, target=z.QueryTarget.ALL,
                                   consolidation=z.ConsolidationMode.NONE)
        for reply in replies:
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self.session.close()
