"""A screenshot of a page in headless Chromium, over the DevTools protocol (tests only).

``chromium --screenshot`` stops at the viewer's "Loading…" screen (NOTES.md): the page
needs ~25 s to start with software WebGL, so we drive it: navigate, then capture again
and again until the caller's condition holds on the picture (or a deadline passes).
The browser may reach 127.0.0.1 and nothing else (host resolver rules).
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable

import websocket

from fleet.commands.up import free_port


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(url: str, out_png: str, ready: Callable[[bytes], bool], timeout_s: float = 150.0,
               size=(1280, 800), before_capture: Callable[[], None] | None = None) -> float:
    """Capture ``url`` until ``ready(png)`` holds; write that picture to ``out_png`` and
    return the seconds it took. On the deadline the last picture is written and
    ``TimeoutError`` raised, so a failing test leaves the picture to look at.
    ``before_capture()`` is called just before each capture is asked for (a software-rendered
    capture takes up to a second: what the picture shows is compared with that moment)."""
    port = free_port()
    profile = tempfile.mkdtemp(prefix="shoal-chromium-")
    proc = subprocess.Popen(
        [chromium(), "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", f"--window-size={size[0]},{size[1]}",
         f"--remote-debugging-port={port}",
         "--remote-debugging-address=127.0.0.1", f"--user-data-dir={profile}", "--no-first-run",
         "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE localhost , EXCLUDE 127.0.0.1", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        tabs = None
        deadline = time.monotonic() + 30
        while tabs is None and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=1) as r:
                    tabs = json.load(r)
            except OSError:
                proc.poll()
                time.sleep(0.2)          # the browser is starting; bounded by the deadline
        if tabs is None:
            raise RuntimeError("chromium's DevTools endpoint did not come up")
        page = next(t for t in tabs if t["type"] == "page")
        ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=60, suppress_origin=True)
        ids = iter(range(1, 1_000_000))

        def call(method: str, **params):
            i = next(ids)
            ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                msg = json.loads(ws.recv())
                if msg.get("id") == i:
                    return msg

        call("Page.enable")
        call("Page.navigate", url=url)
        start = time.monotonic()
        shots = 0
        png: bytes | None = None
        while True:
            if before_capture is not None:
                before_capture()
            reply = call("Page.captureScreenshot", format="png")
            if "result" in reply:        # not while the page is still being replaced
                png = base64.b64decode(reply["result"]["data"])
                shots += 1
                if ready(png):
                    break
            if time.monotonic() - start > timeout_s:
                if png is None:
                    raise TimeoutError(f"no capture of the page in {timeout_s:.0f} s: {reply}")
                break
            time.sleep(1.0)              # between captures; the condition decides, not the time
        with open(out_png, "wb") as fh:
            fh.write(png)
        ws.close()
        took = time.monotonic() - start
        if not ready(png):
            raise TimeoutError(f"the page was not ready after {took:.0f} s ({shots} captures); "
                               f"the last one is {out_png}")
        return took
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
