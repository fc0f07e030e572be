"""The live viewer: a web viewer on 127.0.0.1 that answers, and a live fleet drawn to a file."""

from __future__ import annotations

import signal
import subprocess
import sys
import urllib.request

from rerun.chunk import RrdReader

from fleet.launcher import free_port
from tests.integration.fleetproc import PAPER, ROOT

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
        for _ in range(300):                      # the URL line is the readiness condition
            if "open http://127.0.0.1:" in log.read_text():
                break
            try:
                p.wait(timeout=0.1)
                raise AssertionError(log.read_text())
            except subprocess.TimeoutExpired:
                pass
        assert f"open http://127.0.0.1:{web}/?url=rerun%2Bhttp" in log.read_text()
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
        assert rows.get(f"/timeseries/path_error/{v}") == 401       # every nav of t = 0 ... 40 s
    assert rows.get("/timeseries/coordination/auv1-auv2", 0) > 400
    assert "dropped 0" in f.log("view")
