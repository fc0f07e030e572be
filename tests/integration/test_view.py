"""The live viewer: a web viewer on 127.0.0.1 that answers, and a live fleet drawn to a file."""

from __future__ import annotations

import io
import re
import shutil
import signal
import subprocess
import sys
import urllib.request

import pytest
from rerun.chunk import RrdReader

from fleet.commands.up import free_port
from tests.integration.browser import chromium, screenshot
from tests.integration.fleetproc import PAPER, ROOT, wait_for_line

IDS = ("auv1", "auv2", "auv3")


def test_web_viewer_answers_on_loopback_and_leaves_nothing_behind(tmp_path):
    web, grpc = free_port(), free_port()
    log = tmp_path / "view.log"
    with open(log, "w") as fh:
        argv = ["view", "-s", str(PAPER), "-e", f"tcp/127.0.0.1:{free_port()}", "--web-port", str(web),
                "--grpc-port", str(grpc)]
        p = subprocess.Popen([sys.executable, "-m", "fleet.cli", *argv], stdout=fh, stderr=subprocess.STDOUT,
                             cwd=ROOT)
    try:
        text = wait_for_line(p, log, "open http://127.0.0.1:", 30)   # the URL line: ready
        assert f"open http://127.0.0.1:{web}/?url=rerun%2Bhttp" in text
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=5) as r:
            page = r.read().decode()
        assert r.status == 200 and "Rerun" in page and "<html" in page
        listening = subprocess.run(["ss", "-ltn"], capture_output=True, text=True, check=False).stdout
        for port in (web, grpc):
            lines = [ln for ln in listening.splitlines() if f":{port} " in ln]
            assert lines and all("127.0.0.1:" in ln for ln in lines), lines
    finally:
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=20) == 0
    after = subprocess.run(["ss", "-ltn"], capture_output=True, text=True, check=False).stdout
    assert f":{web} " not in after and f":{grpc} " not in after


def test_live_fleet_drawn_to_a_file(live, tmp_path):
    f = live(rtf=20.0)
    rrd = tmp_path / "live.rrd"
    f.start_netem("--wait-for", "viewer")
    f.spawn("view", ["view", "-s", str(PAPER), "-e", f.endpoint, "--save", str(rrd)])
    for v in IDS:
        f.start_agent(v, "--duration-s", "40")
    for v in IDS:
        assert f.procs[v].wait(timeout=60) == 0
    assert f.stop("view") == 0, f.log("view")
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    for v in IDS:
        assert rows.get(f"/world/paths/{v}") == 1
        # every nav of t = 0 ... 39.9 s, and its colour
        assert rows.get(f"/timeseries/path_error/{v}") == 400 + 1
    # a value at every nav of either vehicle once both are drawn (800, less the first vehicle's
    # one or two navs before the other's first came), and the series' style
    assert 1 + 800 - 2 <= rows.get("/timeseries/coordination/auv1-auv2", 0) <= 1 + 800 - 1
    log = f.log("view")
    assert "dropped 0 (behind), 0 rejected" in log
    for v in IDS:                                   # the log says when each vehicle appears
        assert f"view: drawing {v} (first nav at t = 0.0 s)" in log


@pytest.mark.skipif(chromium() is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_headless_chromium_renders_the_fleet(tmp_path):
    """A replay served in the web viewer, loaded by a real browser: paths and panels drawn."""
    import numpy as np
    from PIL import Image

    from fleet.runner import run
    from shoal import scenario as sc

    mcap = tmp_path / "run.mcap"
    run(sc.load(PAPER, ["clock.duration_s=100"]), mcap)
    web, grpc = free_port(), free_port()
    log = tmp_path / "replay.log"
    with open(log, "w") as fh:
        p = subprocess.Popen([sys.executable, "-m", "fleet.cli", "replay", str(mcap), "--web-port", str(web),
                              "--grpc-port", str(grpc)], stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        url = wait_for_line(p, log, "open http://", 60).split("open ")[1].split(" ")[0]
        shot = tmp_path / "viewer.png"
        colours = ((31, 119, 180), (255, 127, 14), (44, 160, 44))   # auv1, auv2, auv3

        def three_d_view(png: bytes) -> np.ndarray:
            img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
            return img[60:img.shape[0] - 60, : int(0.58 * img.shape[1])]

        def drawn(png: bytes) -> bool:          # light background, a path in each colour
            left = three_d_view(png)
            return bool((left.mean(axis=2) > 200).mean() > 0.5 and all(
                (np.abs(left - np.array(c)).sum(axis=2) < 60).sum() > 200 for c in colours))

        screenshot(url, str(shot), ready=drawn)
    finally:
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=20) == 0
    img = np.asarray(Image.open(shot).convert("RGB"))
    h, w = img.shape[:2]
    assert w == 1280 and h > 500
    assert drawn(shot.read_bytes())


def read_time_field(png: bytes) -> float | None:
    """The seconds in the time panel's field (bottom right: "+186.5s"), read by tesseract.
    Only the integer part is trusted: the field's last digit and its "s" are often confused."""
    import re

    from PIL import Image, ImageOps

    img = Image.open(io.BytesIO(png)).convert("L")
    w, h = img.size
    field = img.crop((w - 185, h - 26, w - 12, h - 8))
    field = field.resize((field.width * 5, field.height * 5), Image.LANCZOS)
    field = field.point(lambda v: 255 if v > 150 else 0)
    buf = io.BytesIO()
    ImageOps.expand(field, border=20, fill=255).save(buf, format="PNG")
    text = subprocess.run(["tesseract", "stdin", "stdout", "--psm", "7", "-c",
                           "tessedit_char_whitelist=+-0123456789.ms"], input=buf.getvalue(),
                          capture_output=True, timeout=30, check=False).stdout.decode()
    found = re.search(r"\+(\d+)\.", text) or re.search(r"\+(\d+)s", text)   # "+947s" past some range
    return float(found.group(1)) if found else None


@pytest.mark.alone       # beside another live fleet (two test workers) its fleet never got going
@pytest.mark.skipif(chromium() is None or shutil.which("tesseract") is None,
                    reason="needs Debian's chromium and tesseract-ocr (.ci/run installs both)")
def test_a_page_opened_late_follows_the_fleet(tmp_path):
    """The issue's case: `shoal up` at rtf 5, the page opened when the fleet is well into its
    run. The page replays what the server kept and then follows: its time cursor passes the
    time the page was opened at (+25 s: it shows what came after) and is within 150 s of
    simulation time, 30 s of wall time, of the fleet's clock (the newest nav sample on the bus).
    Chromium draws in software here, in a 960 x 600 window: at a load average of 6 (two cores,
    five fleet processes and other work) the page passed 175 s 36 s after it was opened, 133 s
    behind the fleet; at 1280 x 800 it fell further behind all the while (638 s against 1000 s
    at the end), the viewer of 12-15 even more (439 s against ~1050 s)."""
    import threading

    from shoal import messages as m
    from shoal.zbus import ZenohBus, ZenohSettings

    web, grpc = free_port(), free_port()
    log = tmp_path / "up.log"
    with open(log, "w") as fh:
        argv = ["up", str(PAPER), "--rtf", "5", "--no-analyze", "--web-port", str(web),
                "--grpc-port", str(grpc),
                "--out", str(tmp_path / "up.mcap")]
        p = subprocess.Popen([sys.executable, "-m", "fleet.cli", *argv], stdout=fh, stderr=subprocess.STDOUT,
                             cwd=ROOT)
    bus = None
    try:
        # "netem on tcp/127.0.0.1:PORT; logs ..." or "netem on tcp/...:PORT (port 7447 is taken ...); ..."
        said = wait_for_line(p, log, "netem on tcp/", 60)
        endpoint = re.search(r"netem on (tcp/127\.0\.0\.1:\d+)", said)[1]
        url = wait_for_line(p, log, "watch it at http://", 60).split("watch it at ")[1].split()[0]
        newest = [0]
        moved = threading.Event()

        def on_nav(_key, payload):
            newest[0] = max(newest[0], m.decode(payload, m.Nav).t_ns)
            if newest[0] >= 150e9:
                moved.set()

        bus = ZenohBus(ZenohSettings(connect=[endpoint]))
        bus.subscribe("shoal/paper/*/nav", on_nav)
        assert moved.wait(300), f"the fleet did not reach 150 s: newest nav at {newest[0] * 1e-9:.1f} s"
        readings: list[tuple[float, float | None]] = []
        at_capture = [0.0]

        def following(png: bytes) -> bool:
            cursor, fleet = read_time_field(png), at_capture[0]
            readings.append((fleet, cursor))
            return cursor is not None and cursor >= opened + 25 and -10.0 <= fleet - cursor <= 150.0

        def before_capture() -> None:
            at_capture[0] = newest[0] * 1e-9

        opened = newest[0] * 1e-9
        try:
            took = screenshot(url, str(tmp_path / "late.png"), ready=following, timeout_s=180,
                              size=(960, 600), before_capture=before_capture)
        except TimeoutError as exc:
            raise AssertionError(f"{exc}; opened at {opened:.0f} s; (fleet, page) readings: "
                                 f"{readings[-8:]}") from None
        print(f"page opened at {opened:.0f} s of the fleet's time; following after {took:.0f} s: "
              f"{readings[-3:]}")
        assert p.poll() is None, "the fleet ended before the page caught up"
    finally:
        if bus is not None:
            bus.close()
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)


def test_the_web_viewer_runs_with_analytics_off():
    """Rerun's viewer collects usage data unless told not to; ours is told, in a config
    directory of its own (the user's own Rerun settings are left alone)."""
    import json

    from viz.live_view import WebViewer

    w = WebViewer(free_port(), free_port())
    try:
        assert w.wait_ready(60)
        cfg = subprocess.run([w.exe, "analytics", "config"], env=w.env, capture_output=True, text=True,
                             timeout=60, check=True).stdout
        settings = json.loads(cfg[cfg.index("{"):])
        assert settings["analytics_enabled"] is False
        assert settings["config_file_path"].startswith(w.env["XDG_CONFIG_HOME"])
    finally:
        w.close()
    assert w.proc.poll() is not None
