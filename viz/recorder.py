"""The recorder node: every message of a fleet, into MCAP.

Subscribes to ``shoal/<fleet>/**``; callbacks only enqueue, ``tick`` decodes and
writes. A payload that does not decode as the type its key promises is counted
and kept raw (``_rejected/<key>``), so a recording never silently drops data.
"""

from __future__ import annotations

from collections import Counter

from shoal import messages as m
from shoal.bus import Bus, Inbox
from shoal.keys import Keys
from viz.mcap_io import McapRunWriter

KIND_TYPES = {
    "nav": m.Nav,
    "tx": m.AcommsTx,
    "rx": m.AcommsRx,
    "announce": m.Announce,
    "stats": m.Stats,
    "netem_stats": m.Stats,
    "events": m.EventMessage,
    "topology": m.Topology,
    "control": m.ChannelSet,
}


class RecorderNode:
    def __init__(self, writer: McapRunWriter, bus: Bus, keys: Keys) -> None:
        self.writer, self.keys = writer, keys
        self.inbox = Inbox()
        self.rejected: Counter = Counter()
        self.last_t_ns = 0        # latest message time seen: the log time of raw rejects
        self._sub = bus.subscribe(keys.everything, self._on_msg)

    def _on_msg(self, key: str, payload: bytes) -> None:
        self.inbox.put((key, payload))

    def tick(self, t_ns: int) -> None:
        for key, payload in self.inbox.drain():
            kind, vid = self.keys.classify(key)
            expected = KIND_TYPES.get(kind)
            try:
                if expected is None:
                    raise m.DecodeError(f"no message type for key {key}")
                msg = m.decode(payload, expected)
                if vid is not None and getattr(msg, "vehicle_id", getattr(msg, "id", vid)) != vid:
                    raise m.DecodeError("payload names another vehicle than its key")
            except m.DecodeError:
                self.rejected[kind] += 1
                self.writer.write_raw(key, payload, t_ns)
                continue
            t = msg.t_ns
            if t > self.last_t_ns:
                self.last_t_ns = t
            self.writer.write(key, msg, expected)

    def close(self) -> None:
        self._sub.undeclare()
