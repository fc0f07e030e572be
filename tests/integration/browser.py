"""A screenshot of a page in headless Chromium, over the DevTools protocol (tests only).

``chromium --screenshot`` stops at the viewer's "Loading…" screen (NOTES.md): the page
needs ~25 s to start with software WebGL, so we drive it: navigate, wait, capture.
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

import websocket

from fleet.commands.up import free_port


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(url: str, out_png: str, settle_s: float = 25.0, size=(1280, 800)) -> None:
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
        time.sleep(settle_s)             # the viewer renders in software: give it the time it needs
        data = call("Page.captureScreenshot", format="png")["result"]["data"]
        with open(out_png, "wb") as fh:
            fh.write(base64.b64decode(data))
        ws.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
