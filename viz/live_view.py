"""The live viewer: a fleet's messages through the Rerun bridge, as they come.

Subscribes to ``shoal/<fleet>/**`` (nav and channel events are drawn). Callbacks only
append to a bounded ring buffer: if the bridge falls behind, the oldest telemetry is
dropped (and counted), never the simulation's own frames; the viewer cannot slow the
fleet. Where it draws: a native viewer (``--connect URL``), a file (``--save``), or the
Rerun web viewer served on 127.0.0.1 by the ``rerun`` binary of rerun-sdk (started as
its own process group, analytics disabled in a private config directory).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections import deque
from pathlib import Path
from urllib.parse import quote

import rerun as rr

from shoal import messages as m
from shoal import scenario as sc
from shoal.keys import Keys
from viz.rerun_bridge import Bridge, blueprint, log_batch, log_to

RING = 50_000
DRAW_PERIOD_S = 0.1          # at most ten drawing batches per second of wall time


class ViewerNode:
    """The viewer as a role (``shoal.roles``): callbacks fill a bounded ring buffer; ``tick``
    draws what came as one batch (repeating samples sent as columns). Drivers tick it at
    most every ``min_period_s`` of wall time: one Rerun call per message costs far more
    than one per batch (the compose demo at rtf 5: the viewer took 69 % of a core drawing
    message by message, 20 % in batches)."""

    kind = "viewer"
    id = "viewer"
    stepped = False
    min_period_s = DRAW_PERIOD_S

    def __init__(self, bus, keys: Keys, stream: rr.RecordingStream, scn: sc.Scenario | None,
                 ring: int = RING, log=None) -> None:
        self.keys, self.stream, self.log = keys, stream, log
        self.bridge = Bridge(scn)
        self.ring: deque = deque(maxlen=ring)
        self.dropped = 0
        self.drawn = 0
        self._rejected = 0           # payloads that did not decode: counted (the recorder keeps them)
        self.first_nav_wall_ns: dict[str, int] = {}      # vehicle -> wall time its first nav was drawn
        self._sub = bus.subscribe(keys.everything, self._on_msg)
        self._token = bus.declare_token(keys.alive("viewer", "viewer"))
        log_to(stream, self.bridge.static(), None)

    def _on_msg(self, key: str, payload: bytes) -> None:
        kind, _ = self.keys.classify(key)
        if kind not in ("nav", "events"):
            return
        if len(self.ring) == self.ring.maxlen:
            self.dropped += 1        # the oldest sample goes: telemetry, not the fleet's frames
        self.ring.append(payload)

    def tick(self, t_ns: int = 0) -> int:
        """Draw what has arrived, as one batch."""
        batch = []
        while self.ring:
            try:
                msg = m.decode(self.ring.popleft())
            except (m.DecodeError, IndexError):
                self._rejected += 1
                continue
            if isinstance(msg, m.Nav) and msg.vehicle_id not in self.first_nav_wall_ns:
                self.first_nav_wall_ns[msg.vehicle_id] = time.time_ns()
                if self.log:
                    self.log(f"view: drawing {msg.vehicle_id} (first nav at t = {msg.t_ns * 1e-9:.1f} s)")
            items = self.bridge.feed(msg)
            if items:
                batch.append((msg.t_ns, items))
        if batch:
            log_batch(self.stream, batch)
        self.drawn += len(batch)
        return len(batch)

    def due_ns(self) -> int | None:
        return None

    def has_input(self) -> bool:
        return bool(self.ring)

    def heartbeat(self, t_ns: int) -> None:
        pass

    def counters(self) -> dict[str, int]:
        return {"drawn": self.drawn, "dropped_behind": self.dropped}

    def rejected(self) -> dict[str, int]:
        return {"decode": self._rejected} if self._rejected else {}

    def close(self) -> None:
        self._token.undeclare()
        self._sub.undeclare()
        self.tick()
        self.stream.flush()


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The page to open: the web viewer, pointed at its data port (WebGL: no WebGPU here)."""
    grpc = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    return f"http://127.0.0.1:{web_port}/?url={quote(grpc, safe='')}&renderer=webgl"


class WebViewer:
    """``rerun --serve-web`` bound to 127.0.0.1 (or ``bind``), in its own process group."""

    def __init__(self, web_port: int, grpc_port: int, bind: str = "127.0.0.1") -> None:
        self.web_port, self.grpc_port, self.bind = web_port, grpc_port, bind
        self._cfg = tempfile.mkdtemp(prefix="shoal-rerun-")
        self.env = {**os.environ, "XDG_CONFIG_HOME": self._cfg, "XDG_DATA_HOME": self._cfg}
        exe = Path(sys.executable).with_name("rerun")
        self.exe = str(exe) if exe.exists() else "rerun"
        subprocess.run([self.exe, "analytics", "disable"], env=self.env, capture_output=True, timeout=60,
                       check=False)
        self.proc = subprocess.Popen(
            [self.exe, "--serve-web", "--bind", bind, "--port", str(grpc_port),
             "--web-viewer-port", str(web_port)],
            env=self.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def page_url(self) -> str:
        return viewer_url(self.web_port, self.grpc_port)

    def wait_ready(self, timeout_s: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.web_port}/", timeout=1) as r:
                    if r.status == 200:
                        return True
            except OSError:
                time.sleep(0.2)       # polling a server that is starting: bounded by the deadline
        return False

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(self.proc.pid, signal.SIGKILL)


def open_stream(save: str | None, connect: str | None, web: WebViewer | None) -> rr.RecordingStream:
    stream = rr.RecordingStream("shoal", recording_id=f"live-{int(time.time())}")
    bp = blueprint()
    if save:
        stream.save(save, default_blueprint=bp)
    elif connect or web:
        stream.connect_grpc(connect or web.grpc_url, default_blueprint=bp)
    return stream
