"""The recorder node: every message of a fleet, into MCAP.

Subscribes to ``shoal/<fleet>/**``; callbacks only enqueue, ``tick`` decodes and
writes. A payload that does not decode as the type its key promises is counted
and kept raw (``_rejected/<key>``), so a recording never silently drops data.
"""

from __future__ import annotations

from collections import Counter

from shoal import messages as m
from shoal.bus import Bus
from shoal.keys import Keys
from viz.mcap_io import McapRunWriter

KIND_TYPES: dict[str, type[m.Message]] = {
    "nav": m.Nav,
    "tx": m.AcommsTx,
    "rx": m.AcommsRx,
    "events": m.ChannelEvent,
}


class RecorderNode:
    def __init__(self, writer: McapRunWriter, bus: Bus, keys: Keys) -> None:
        self.writer, self.keys = writer, keys
        self._queue: list[tuple[str, bytes]] = []
        self.rejected: Counter = Counter()
        self._sub = bus.subscribe(keys.everything, self._on_msg)

    def _on_msg(self, key: str, payload: bytes) -> None:
        self._queue.append((key, payload))

    def tick(self, t_ns: int) -> None:
        queue, self._queue = self._queue, []
        for key, payload in queue:
            kind, vid = self.keys.classify(key)
            expected = KIND_TYPES.get(kind)
            try:
                if expected is None:
                    raise m.DecodeError(f"no message type for key {key}")
                msg = m.decode(payload, expected)
                if vid is not None and msg.vehicle_id != vid:
                    raise m.DecodeError("payload names another vehicle than its key")
            except m.DecodeError:
                self.rejected[kind] += 1
                self.writer.write_raw(key, payload, t_ns)
                continue
            self.writer.write(key, msg)

    def close(self) -> None:
        self._sub.undeclare()
