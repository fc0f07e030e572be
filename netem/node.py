"""The netem node: binds an ``AcousticChannel`` to a ``Bus``.

Subscribes to every vehicle's ``acomms/tx`` (frames to transmit), ``nav``
(geometry) and ``announce`` (whom a vehicle hears, who hears it), and to the
fleet's liveliness. Publishes each delivery on ``shoal/<fleet>/<dst>/acomms/rx`` at
its arrival time, every fate and every membership change (``joined``/``lost``) on
``shoal/<fleet>/netem/events``, and the hears-map on ``shoal/<fleet>/netem/topology``
whenever it changes and every ``topology_period_ns`` of simulation time.

Callbacks only enqueue (thread-safe: Zenoh calls back on its own threads);
``tick(t_ns)`` does the work. Malformed input is counted per kind, never raised:
the medium keeps running whatever is thrown at it.
"""

from __future__ import annotations

import threading
from collections import Counter

from netem.channel import AcousticChannel
from shoal import messages as m
from shoal import scenario as sc
from shoal.bus import Bus, Inbox
from shoal.frame import FrameError, decode_frame
from shoal.keys import Keys

TOPOLOGY_PERIOD_NS = 10_000_000_000


class NetemNode:
    def __init__(
        self, channel: AcousticChannel, bus: Bus, keys: Keys, hears: dict[str, list[str]],
        wake: threading.Event | None = None, topology_period_ns: int = TOPOLOGY_PERIOD_NS,
    ) -> None:
        self.channel, self.bus, self.keys = channel, bus, keys
        self.hears = {k: list(v) for k, v in hears.items()}
        self.channel.set_topology(self.hears)
        self.positions: dict[str, tuple[float, float, float]] = {}
        # Latest raw nav payload per vehicle, decoded only when geometry is needed
        # (at a transmission): nav comes at 10 Hz, frames at ~2 Hz.
        self._nav_raw: dict[str, bytes] = {}
        self._nav_lock = threading.Lock()
        self.inbox = Inbox(wake)                  # (vid, AcommsTx) to transmit
        self.control = Inbox(wake)                # announcements and liveliness changes
        self.rejected: Counter = Counter()
        self.members: dict[tuple[str, str], bool] = {}
        self.changes: list[m.ChannelChange] = []
        self._topology_period_ns = topology_period_ns
        self._next_topology_ns = 0
        self._subs = [
            bus.subscribe(keys.all_tx, self._on_tx),
            bus.subscribe(keys.all_nav, self._on_nav),
            bus.subscribe(keys.all_announce, self._on_announce),
            bus.subscribe(keys.netem_control, self._on_control),
            bus.subscribe_liveliness(keys.all_alive, self._on_alive),
        ]
        self._token = bus.declare_token(keys.alive("netem", "netem"))

    # -- callbacks: decode, check, enqueue ------------------------------------------
    def _on_tx(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        msg = m.decode_counted(payload, m.AcommsTx, self.rejected, "tx_decode")
        if msg is None:
            return
        if msg.vehicle_id != vid:
            self.rejected["tx_key_mismatch"] += 1
            return
        self.inbox.put((vid, msg))

    def _on_nav(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        if vid is not None:
            with self._nav_lock:
                self._nav_raw[vid] = payload

    def _on_announce(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        msg = m.decode_counted(payload, m.Announce, self.rejected, "announce_decode")
        if msg is None:
            return
        if msg.vehicle_id != vid:
            self.rejected["announce_key_mismatch"] += 1
            return
        self.control.put(msg)

    def _on_control(self, key: str, payload: bytes) -> None:
        msg = m.decode_counted(payload, m.ChannelSet, self.rejected, "control_decode")
        if msg is not None:
            self.control.put(msg)

    def _reconfigure(self, msg: m.ChannelSet, t_ns: int) -> m.ChannelChange:
        """Apply ``channel.*`` assignments to the running channel, validated as at load."""
        raw = {"channel": sc.to_builtins(self.channel.cfg)}
        try:
            for a in msg.assignments:
                if not a.strip().startswith("channel."):
                    raise sc.ScenarioError(a.partition("=")[0], "only channel.* keys can change at run time")
                sc.apply_override(raw, a)
            cfg = sc.msgspec_convert_channel(raw["channel"])
        except sc.ScenarioError as exc:
            return m.ChannelChange(t_ns=t_ns, assignments=msg.assignments, applied=False, error=str(exc))
        self.channel.configure(cfg)
        return m.ChannelChange(t_ns=t_ns, assignments=msg.assignments, applied=True)

    def _on_alive(self, key: str, alive: bool) -> None:
        parsed = self.keys.parse_alive(key)
        if parsed is not None:
            self.control.put((parsed, alive))

    # -- work -------------------------------------------------------------------------
    def _geometry(self) -> dict[str, tuple[float, float, float]]:
        with self._nav_lock:
            raw, self._nav_raw = self._nav_raw, {}
        for vid, payload in raw.items():
            msg = m.decode_counted(payload, m.Nav, self.rejected, "nav_decode")
            if msg is None:
                continue
            if msg.vehicle_id != vid:
                self.rejected["nav_key_mismatch"] += 1
                continue
            self.positions[vid] = msg.position_m
        return self.positions

    def _apply_announce(self, msg: m.Announce) -> bool:
        new = {k: list(v) for k, v in self.hears.items()}
        new[msg.vehicle_id] = [h for h in msg.hears if h != msg.vehicle_id]
        for other in msg.heard_by:
            if other != msg.vehicle_id and msg.vehicle_id not in new.setdefault(other, []):
                new[other].append(msg.vehicle_id)
        if new == self.hears:
            return False
        self.hears = new
        self.channel.set_topology(new)
        return True

    def publish_topology(self, t_ns: int) -> None:
        msg = m.Topology(t_ns=t_ns, hears={k: list(v) for k, v in sorted(self.hears.items())})
        self.bus.publish(self.keys.topology, m.encode(msg))
        self._next_topology_ns = t_ns + self._topology_period_ns

    def tick(self, t_ns: int, release_ns: int | None = None) -> None:
        """Apply control input, submit queued transmissions, publish what arrives by
        ``release_ns`` (default ``t_ns``).

        A live netem releases deliveries a little ahead of their arrival time: each
        carries its arrival time and the receiving node holds it until then, so the
        transport's latency and jitter do not shift when a vehicle uses a frame.
        """
        publish, events_key = self.bus.publish, self.keys.events
        changed = False
        for item in self.control.drain():
            if isinstance(item, m.Announce):
                changed |= self._apply_announce(item)
            elif isinstance(item, m.ChannelSet):
                change = self._reconfigure(item, t_ns)
                self.changes.append(change)
                publish(events_key, m.encode(change))
            else:
                (role, ident), alive = item
                if self.members.get((role, ident)) == alive or (role, ident) == ("netem", "netem"):
                    continue
                self.members[(role, ident)] = alive
                change = "joined" if alive else "lost"
                publish(events_key, m.encode(
                    m.Membership(t_ns=t_ns, role=role, vehicle_id=ident, change=change)))
        if changed or t_ns >= self._next_topology_ns:
            self.publish_topology(t_ns)

        pending = self.inbox.drain()
        positions = self._geometry() if pending else self.positions
        for vid, tx in pending:
            try:
                frame = decode_frame(tx.frame)
            except FrameError as exc:
                self.rejected[f"frame_{exc.kind}"] += 1
                continue
            if frame.src != vid:
                self.rejected["frame_src_mismatch"] += 1
                continue
            for ev in self.channel.submit(vid, frame.seq, tx.t_ns, tx.frame, positions):
                publish(events_key, m.encode(ev))
        release = t_ns
        if release_ns is not None:          # never beyond the deliveries whose fate is final
            final_ns = self.channel.final_horizon_ns(t_ns)
            release = release_ns if final_ns is None else min(release_ns, final_ns)
        for rx, ev in self.channel.due(release):
            if rx is not None:
                publish(self.keys.rx(rx.vehicle_id), m.encode(rx))
            publish(events_key, m.encode(ev))

    def next_due_ns(self) -> int | None:
        """Arrival time of the next queued delivery (for a live loop to sleep until)."""
        return self.channel.next_due_ns()

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._token.undeclare()
