"""`make compose-smoke`: the compose fleet end to end, with its figures.

    python docker/smoke.py [--rtf 20] [--duration-s 300] [--keep]

Builds the images (`compose build`), starts a short paper run (`compose up -d`),
checks that the viewer page answers on the published port and that the first nav
message reaches the viewer, samples CPU and memory of every container, waits for
the recorder to finish the file by itself, runs `shoal analyze` on it, asserts that
the fleet converged, and takes the project down (`down -v`). Prints the figures:
build time, image sizes, time from `up` to the first nav drawn, CPU and memory.
Exit 0 only if every check passed.
"""

from __future__ import annotations

import argparse
import calendar
import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from composectl import ROOT, Compose, image_size_mb, wait_for  # noqa: E402


def say(msg: str) -> None:
    print(f"compose-smoke: {msg}", flush=True)


def docker_stats(cids: list[str]) -> dict[str, tuple[float, float]]:
    """{container name: (CPU % of one core, resident MiB)} from one `docker stats` sample."""
    out = subprocess.run(["docker", "stats", "--no-stream", "--format", "{{json .}}", *cids],
                         capture_output=True, text=True, check=False, timeout=60).stdout
    stats = {}
    for line in out.splitlines():
        row = json.loads(line)
        got = re.match(r"\s*([\d.]+)\s*([kKMGT]?i?B)", row["MemUsage"])     # "21.3MiB / 23.5GiB"
        if not got:
            raise ValueError(f"docker stats: unexpected memory figure {row['MemUsage']!r}")
        unit = got.group(2)
        scale = (1024 if "i" in unit else 1000) ** "BKMGT".index(unit[0].upper()) / 2**20
        stats[row["Name"]] = (float(row["CPUPerc"].rstrip("%")), float(got.group(1)) * scale)
    return stats


def first_nav_s(c: Compose, t_up: float) -> float:
    """Wall seconds from `compose up` to the viewer's first nav (its log line's timestamp)."""
    def found():
        for line in c.logs("view", timestamps=True).splitlines():
            if "view: drawing " in line and "(first nav" in line:
                stamp = line.split("|", 1)[-1].strip().split()[0]       # 2026-12-13T11:40:01.123456789Z
                whole, _, frac = stamp.rstrip("Z").partition(".")
                t = calendar.timegm(time.strptime(whole, "%Y-%m-%dT%H:%M:%S")) + float("0." + (frac or "0"))
                return max(t - t_up, 1e-6)
        return None
    return wait_for(found, 120, "the viewer's first nav")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rtf", type=float, default=20.0,
                    help="real-time factor (default 20; two cores run out of CPU near 50 with the viewer)")
    ap.add_argument("--duration-s", type=float, default=300.0, help="simulated seconds (default 300)")
    ap.add_argument("--keep", action="store_true", help="leave the project up (for a look)")
    args = ap.parse_args()

    opts = f"--set clock.duration_s={args.duration_s:g}"
    c = Compose(f"shoal-smoke-{os.getpid()}", rtf=args.rtf, opts=opts)
    say(f"project {c.project}, base image {c.env['SHOAL_BASE_IMAGE']}, rtf {args.rtf:g}, "
        f"{args.duration_s:g} s simulated")
    t0 = time.monotonic()
    c("build", timeout_s=1800)
    build_s = time.monotonic() - t0
    sizes = {tag: image_size_mb(tag) for tag in ("shoal:core", "shoal:viewer")}
    say(f"built in {build_s:.0f} s; images: " + ", ".join(f"{t} {s:.0f} MB" for t, s in sizes.items()))
    c.recording.unlink(missing_ok=True)
    failures: list[str] = []
    try:
        t_up = time.time()
        c("up", "-d", timeout_s=600)
        up_s = time.time() - t_up
        nav_s = first_nav_s(c, t_up)
        say(f"`up -d` returned in {up_s:.1f} s; first nav drawn in the viewer {nav_s:.1f} s after `up`")
        url = f"http://127.0.0.1:{c.web_port}/"
        page = wait_for(lambda: _get(url), 30, f"the viewer page at {url}")
        say(f"viewer page {url}: HTTP 200, {len(page)} bytes")
        if b"rerun" not in page.lower():
            failures.append("the viewer page does not look like Rerun's")
        services = ["netem", "record", "view", "auv1", "auv2", "auv3"]
        cids = [x for x in (c.container(s) for s in services) if x]
        samples: list[dict[str, tuple[float, float]]] = []
        done = threading.Event()
        sampler = threading.Thread(target=_sample, args=(cids, samples, done), daemon=True)
        sampler.start()
        code = c.wait_exit("record", timeout_s=args.duration_s / args.rtf + 180)
        done.set()
        sampler.join(timeout=90)
        say(f"recorder exited by itself with code {code}")
        _report_stats(samples, services)
        if code != 0:
            failures.append(f"recorder exit code {code}")
        for s in ("netem", "auv1", "auv2", "auv3"):
            code = c.wait_exit(s, timeout_s=60)
            if code != 0:
                failures.append(f"{s} exit code {code}")
        res = subprocess.run([sys.executable, "-m", "fleet.cli", "analyze", str(c.recording), "--json"],
                             capture_output=True, text=True, cwd=ROOT, check=False)
        if res.returncode != 0:
            failures.append(f"shoal analyze failed: {res.stderr.strip()}")
        else:
            rep = json.loads(res.stdout)
            pairs = rep["coordination"]["pairs"]
            worst = max(abs(p["final"]) for p in pairs.values())
            settle = max(p["settle_0.1_s"] or float("inf") for p in pairs.values())
            say(f"analyze: vehicles {rep['run']['vehicles']}, truncated {rep['run']['truncated']}, worst "
                f"final error {worst:.4f}, worst pair below 0.1 at {settle:.1f} s, fleet speed "
                f"{rep['speed']['fleet_mean_gamma_dot_last_fifth']:.5f}")
            late = _late_steps(c.recording)
            say("pacing late steps (jitter, no effect on results): " + ", ".join(
                f"{v} {n} of {s} ({100 * n / max(s, 1):.1f} %)" for v, (n, s) in sorted(late.items())))
            if rep["run"]["git_revision"] != c.env["SHOAL_GIT_REVISION"]:
                failures.append(f"recorded git revision {rep['run']['git_revision']!r}, "
                                f"expected {c.env['SHOAL_GIT_REVISION']!r}")
            if rep["run"]["truncated"]:
                failures.append("the recording was not finished")
            if sorted(rep["run"]["vehicles"]) != ["auv1", "auv2", "auv3"]:
                failures.append(f"vehicles {rep['run']['vehicles']}")
            # shoal sim: below 0.1 at 176.7 s; a CPU-starved run (rtf 50 with the viewer at full
            # share, 60 % late steps) took 256.9 s
            if not worst < 0.1 or not settle < min(240.0, args.duration_s):
                failures.append(f"no convergence: worst final error {worst}, below 0.1 at {settle} s "
                                "(shoal sim: 176.7 s)")
    finally:
        if args.keep:
            say(f"left up: {' '.join(c.cmd)} -p {c.project} down -v")
        else:
            c.down()
            label = f"label=com.docker.compose.project={c.project}"
            left = subprocess.run(["docker", "ps", "-aq", "--filter", label], capture_output=True, text=True,
                                  check=False).stdout.split()
            if left:
                failures.append(f"containers left after down: {left}")
    if failures:
        say("FAILED: " + "; ".join(failures))
        return 1
    say(f"passed ({time.monotonic() - t0:.0f} s in all); recording {c.recording.relative_to(ROOT)}")
    return 0


def _sample(cids: list[str], samples: list, done: threading.Event) -> None:
    """`docker stats` samples (each takes ~2 s) until the run is over."""
    while not done.is_set():
        st = docker_stats(cids)
        if len(st) == len(cids):            # every container still running
            samples.append(st)


def _report_stats(samples: list[dict[str, tuple[float, float]]], services: list[str]) -> None:
    if not samples:
        say("no CPU/memory sample: the run was shorter than one `docker stats` call")
        return
    names = sorted(samples[0])
    cpu = {n: sum(s[n][0] for s in samples) / len(samples) for n in names}
    mem = {n: max(s[n][1] for s in samples) for n in names}
    say(f"running fleet ({len(samples)} samples): mean {sum(cpu.values()):.0f} % of a core, peak "
        f"{sum(mem.values()):.0f} MiB in all; " + ", ".join(
            f"{_service(n, services)} {cpu[n]:.0f} % / {mem[n]:.0f} MiB" for n in names))


def _service(container_name: str, services: list[str]) -> str:
    """compose names containers <project>_<service>_<n> (v1) or <project>-<service>-<n> (v2)."""
    return next((s for s in services if f"_{s}_" in container_name or f"-{s}-" in container_name),
                container_name)


def _late_steps(recording: Path) -> dict[str, tuple[int, int]]:
    """{vehicle: (late steps, steps)} from the agents' final stats in the recording."""
    from shoal import messages as m
    from viz.mcap_io import read_recording

    out = {}
    for _, st in read_recording(recording).of_type(m.Stats):
        if st.role == "agent":
            out[st.id] = (st.counters.get("pacing_late_steps", 0), st.counters.get("steps", 0))
    return out


def _get(url: str) -> bytes | None:
    try:
        with urllib.request.urlopen(url, timeout=2) as r:
            return r.read() if r.status == 200 else None
    except OSError:
        return None


if __name__ == "__main__":
    sys.exit(main())
