"""The netem node: binds an ``AcousticChannel`` to a ``Bus``.

Subscribes to every vehicle's ``acomms/tx`` (frames to transmit) and ``nav``
(geometry), publishes each delivery on ``shoal/<fleet>/<dst>/acomms/rx`` at its
arrival time and every fate on ``shoal/<fleet>/netem/events``. Callbacks only
enqueue; ``tick(t_ns)`` does the work. Malformed input is counted per kind,
never raised: the medium keeps running whatever is thrown at it.
"""

from __future__ import annotations

from collections import Counter

from netem.channel import AcousticChannel
from shoal import messages as m
from shoal.bus import Bus
from shoal.frame import FrameError, decode_frame
from shoal.keys import Keys


class NetemNode:
    def __init__(self, channel: AcousticChannel, bus: Bus, keys: Keys) -> None:
        self.channel, self.bus, self.keys = channel, bus, keys
        self.positions: dict[str, tuple[float, float, float]] = {}
        # Latest raw nav payload per vehicle, decoded only when geometry is needed
        # (at a transmission): nav comes at 10 Hz, frames at ~2 Hz.
        self._nav_raw: dict[str, bytes] = {}
        self._tx: list[tuple[str, m.AcommsTx]] = []
        self.rejected: Counter = Counter()
        self._subs = [
            bus.subscribe(keys.all_tx, self._on_tx),
            bus.subscribe(keys.all_nav, self._on_nav),
        ]
        self._token = bus.declare_token(keys.alive("netem", "netem"))

    def _on_tx(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        try:
            msg = m.decode(payload, m.AcommsTx)
        except m.DecodeError:
            self.rejected["tx_decode"] += 1
            return
        if msg.vehicle_id != vid:
            self.rejected["tx_key_mismatch"] += 1
            return
        self._tx.append((vid, msg))

    def _on_nav(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        if vid is not None:
            self._nav_raw[vid] = payload

    def _geometry(self) -> dict[str, tuple[float, float, float]]:
        for vid, payload in self._nav_raw.items():
            try:
                msg = m.decode(payload, m.Nav)
            except m.DecodeError:
                self.rejected["nav_decode"] += 1
                continue
            if msg.vehicle_id != vid:
                self.rejected["nav_key_mismatch"] += 1
                continue
            self.positions[vid] = msg.position_m
        self._nav_raw.clear()
        return self.positions

    def tick(self, t_ns: int) -> None:
        """Submit queued transmissions, then publish everything due by ``t_ns``."""
        pending, self._tx = self._tx, []
        publish, events_key = self.bus.publish, self.keys.events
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
        for rx, ev in self.channel.due(t_ns):
            publish(self.keys.rx(rx.vehicle_id), m.encode(rx))
            publish(events_key, m.encode(ev))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._token.undeclare()
