"""Live-fleet timing on this machine (issues: the live fleet; one fleet, three clocks).

Prints, each next to a baseline measured in the same run:

0. Lockstep (`shoal up --rtf max`) against the in-process run (`shoal sim`) of the same
   scenario: the paper (1000 s) and the benchmarks' 30-vehicle fleet; wall time of the
   run itself and of the whole command (process start-up and analysis included).
1. Paced fidelity: the paper at rising rtf, three runs each, nav and fates compared with
   `shoal sim` sample by sample: the highest rtf at which all three are equal.
2. Delivery lateness (the sim time at which the receiving vehicle first uses a frame
   minus its scheduled arrival), p50 / p99, at rtf 1, 10 and 50, beside the VM's own
   scheduling noise (overshoot of a 1 ms sleep, sampled while the fleet runs).
3. The netem hop: tx -> rx wall latency with zero modelled delay, against a raw Zenoh
   relay (a process that republishes what it receives) over the same loopback.
4. Pacing jitter (steps started late; harmless) of 3 vehicles + netem + recorder at rising rtf.
5. Twenty vehicles at rtf 1: CPU and resident memory per agent, late steps.
6. Fleets of 30, 60 and 200 vehicles (``--sizes``; 1000 is the issue's moonshot) in lockstep,
   200 s each, beside `shoal sim --no-record` of the same scenario in the same run: vehicles
   hosted (``--vehicles-per-process auto``: one process per core beyond 5 a core) and, up to
   60, one process per vehicle; CPU seconds of each kind of process, resident memory per
   hosted vehicle (a host's peak RSS minus an interpreter's, over its vehicles), and
   nav and fates equal to `shoal sim`.
7. Recovery's cost: the paper and the 30-vehicle fleet in lockstep with ``--cache 0`` and the
   default ``--cache 256``, alternated: run time, CPU of all processes, agents' peak memory.

Usage: python bench/bench_live.py [--quick] [--only NAME] [--sizes 30,60,200]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.fleets import write_fleet_toml  # noqa: E402
from fleet.commands.up import free_port  # noqa: E402
from shoal import messages as m  # noqa: E402
from shoal.frame import CoordFrame, encode_frame  # noqa: E402
from shoal.keys import Keys  # noqa: E402
from shoal.pacing import PacedClock, fetch_clock  # noqa: E402
from shoal.zbus import ZenohBus, ZenohSettings  # noqa: E402
from viz.mcap_io import read_recording  # noqa: E402

PAPER = ROOT / "scenarios" / "paper.toml"
CLI = [sys.executable, "-m", "fleet.cli"]


class SleepNoise(threading.Thread):
    """Overshoot of time.sleep(1 ms), sampled continuously: the VM's own stalls."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples: list[float] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            t0 = time.perf_counter()
            time.sleep(0.001)
            self.samples.append(time.perf_counter() - t0 - 0.001)

    def pct(self, q: float) -> float:
        return float(np.percentile(self.samples, q)) if self.samples else float("nan")


def up(scenario: Path, rtf, duration_s: float, out: Path, sets=()) -> subprocess.CompletedProcess:
    argv = [*CLI, "up", str(scenario), "--rtf", str(rtf), "--duration-s", str(duration_s),
            "--out", str(out), "--no-analyze", "--no-view", *[a for s in sets for a in ("--set", s)]]
    return subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=900, check=False)


def sim_wall_s(scenario: Path, duration_s: float, out: Path | None = None) -> float:
    """`shoal sim`'s own wall time for the run (its --json summary), as a fresh process."""
    argv = [*CLI, "sim", str(scenario), "--duration-s", str(duration_s), "--json", "-q"]
    argv += ["--out", str(out)] if out else ["--no-record"]
    res = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=900, check=True)
    return json.loads(res.stdout)["wall_s"]


def lockstep_run_s(out: Path) -> float:
    """The lockstep run's own wall time, from netem's last line."""
    log = (out.with_suffix(".logs") / "netem.log").read_text()
    return float(log.split(" windows, ")[1].split(" s of wall time")[0])


def samples(path: Path):
    rec = read_recording(path)
    nav = sorted((n.vehicle_id, n.t_ns, n) for _, n in rec.of_type(m.Nav))
    fates = sorted((e.src, e.dst, e.seq, e.fate, e.reason or "", e.t_rx_ns or 0)
                   for _, e in rec.of_type(m.ChannelEvent))
    return nav, fates


def bench_lockstep(tmp: Path, quick: bool) -> None:
    print("== 0. lockstep (shoal up --rtf max) against the in-process run (shoal sim) ==")
    fleet30 = write_fleet_toml(30, tmp / "fleet30.toml")
    for name, scenario, dur in (("paper, 3 vehicles", PAPER, 1000.0),
                                ("30 vehicles", fleet30, 200.0 if quick else 1000.0)):
        ref = tmp / "ref.mcap"
        sim_rec = sim_wall_s(scenario, dur, ref)
        sim_bare = sim_wall_s(scenario, dur)
        out = tmp / "lockstep.mcap"
        t0 = time.perf_counter()
        proc = up(scenario, "max", dur, out)
        whole = time.perf_counter() - t0
        if proc.returncode != 0:
            print(f"  {name}: shoal up --rtf max failed: {proc.stderr[-500:]}")
            continue
        run_s = lockstep_run_s(out)
        equal = samples(out) == samples(ref)
        print(f"  {name}, {dur:g} s: shoal sim --no-record {sim_bare:6.2f} s (recording: {sim_rec:.2f} s) | "
              f"lockstep run {run_s:6.2f} s = {run_s / sim_bare:.2f}x the in-process run "
              f"({run_s / sim_rec:.2f}x with recording); the whole `shoal up` {whole:.1f} s | "
              f"nav and fates equal to sim: {equal}")


def bench_paced_fidelity(tmp: Path, quick: bool) -> None:
    print("\n== 1. paced: nav and fates equal to shoal sim (the paper, 1000 s, three runs each) ==")
    ref = tmp / "ref.mcap"
    sim_wall_s(PAPER, 1000.0, ref)
    want = samples(ref)
    best = None
    for rtf in ((100, 400) if quick else (100, 200, 400, 600, 800)):
        results = []
        for i in range(1 if quick else 3):
            out = tmp / f"paced{rtf}-{i}.mcap"
            proc = up(PAPER, rtf, 1000.0, out)
            if proc.returncode != 0:
                results.append(f"failed ({proc.stderr[-200:]})")
                continue
            nav, fates = samples(out)
            nav_diff = sum(1 for a, b in zip(nav, want[0], strict=False) if a != b)
            nav_diff += abs(len(nav) - len(want[0]))
            stats = [s for _, s in read_recording(out).of_type(m.Stats) if s.final]
            late = sum(s.counters.get("frames_used_late", 0) for s in stats)
            jitter = sum(s.counters.get("pacing_late_steps", 0) for s in stats)
            steps = sum(s.counters.get("steps", 0) for s in stats)
            same_fates = fates == want[1]
            results.append((nav_diff == 0 and same_fates, nav_diff, same_fates, late, jitter, steps))
        ok = all(isinstance(r, tuple) and r[0] for r in results)
        if ok:
            best = rtf
        for r in results:
            if isinstance(r, str):
                print(f"  rtf {rtf:>4}: {r}")
            else:
                print(f"  rtf {rtf:>4}: equal {r[0]} (nav samples differing {r[1]}, fates equal {r[2]}); "
                      f"frames used late {r[3]}; pacing jitter {r[4]} of {r[5]} steps")
    print(f"  highest rtf with every run equal to shoal sim: {best}")


def agent_stats(out: Path) -> list[m.Stats]:
    rec = read_recording(out)
    return [s for _, s in rec.of_type(m.Stats) if s.role == "agent"]


def lateness_and_late_steps(out: Path) -> tuple[np.ndarray, int, int]:
    stats = agent_stats(out)
    lat = np.array([x for s in stats for x in s.lateness_ns], dtype=float) * 1e-9
    finals = {s.id: s for s in stats if s.final}
    late = sum(s.counters["pacing_late_steps"] for s in finals.values())
    steps = sum(s.counters["steps"] for s in finals.values())
    return lat, late, steps


def bench_lateness(tmp: Path, quick: bool) -> None:
    print("\n== 2. delivery lateness (sim time a frame is first used - its arrival time) ==")
    for rtf, dur in ((1, 20 if quick else 60), (10, 60 if quick else 200), (50, 200 if quick else 600)):
        noise = SleepNoise()
        noise.start()
        out = tmp / f"lat{rtf}.mcap"
        proc = up(PAPER, rtf, dur, out)
        noise.stop.set()
        noise.join()
        if proc.returncode != 0:
            print(f"  rtf {rtf}: shoal up failed: {proc.stderr[-500:]}")
            continue
        lat, late, steps = lateness_and_late_steps(out)
        p50, p99 = np.percentile(lat, 50) * 1e3, np.percentile(lat, 99) * 1e3
        print(f"  rtf {rtf:>3}  frames used {lat.size:5d}  lateness p50 {p50:7.2f} ms "
              f"p99 {p99:7.2f} ms max {lat.max() * 1e3:7.2f} ms (sim)  | "
              f"VM sleep overshoot p50 {noise.pct(50) * 1e3:.2f} p99 {noise.pct(99) * 1e3:.2f} "
              f"max {max(noise.samples) * 1e3:.1f} ms (wall) -> x rtf p99 {noise.pct(99) * rtf * 1e3:.1f} ms "
              f"| late steps {late}/{steps}")


def _percentiles(xs: list[float]) -> str:
    a = np.array(xs) * 1e3
    return f"p50 {np.percentile(a, 50):.3f} ms  p99 {np.percentile(a, 99):.3f} ms"


def bench_hop(tmp: Path, quick: bool) -> None:
    print("\n== 3. the netem hop (zero modelled delay) against a raw Zenoh relay ==")
    n = 200 if quick else 1000
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    relay_port = free_port()
    relay_ep = f"tcp/127.0.0.1:{relay_port}"
    relay_src = (
        "import sys, threading, signal\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from shoal.zbus import ZenohBus, ZenohSettings\n"
        f"bus = ZenohBus(ZenohSettings(listen=[{relay_ep!r}]))\n"
        "bus.subscribe('bench/ping', lambda k, p: bus.publish('bench/pong', p))\n"
        "stop = threading.Event(); signal.signal(signal.SIGTERM, lambda *a: stop.set())\n"
        "print('ready', flush=True); stop.wait(); bus.close()\n"
    )
    relay = subprocess.Popen([sys.executable, "-c", relay_src], stdout=subprocess.PIPE, text=True)
    netem = subprocess.Popen([*CLI, "netem", "-s", str(PAPER), "--rtf", "1", "-l", ep, "--lookahead-ms", "0",
                              "--ready-timeout-s", "0", "--set", "channel.latency_s=0",
                              "--set", "channel.outage.down_fraction=0"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    relay.stdout.readline()
    for line in netem.stderr:                      # wait for netem's clock to start
        if "clock starts" in line:
            break
    keys = Keys("paper")
    try:
        with ZenohBus(ZenohSettings(connect=[ep, relay_ep])) as bus:
            clock = None
            for _ in range(50):
                info = fetch_clock(bus, keys.clock, 0.5)
                if info:
                    clock = PacedClock(info)
                    break
            got: dict[int, float] = {}
            cond = threading.Condition()

            def on_rx(k, p):
                rx = m.decode(p, m.AcommsRx)
                with cond:
                    got[rx.seq] = time.perf_counter()
                    cond.notify_all()

            def on_pong(k, p):
                with cond:
                    got[int.from_bytes(p[:4], "big")] = time.perf_counter()
                    cond.notify_all()

            bus.subscribe(keys.rx("auv2"), on_rx)
            bus.subscribe("bench/pong", on_pong)

            def measure(send) -> list[float]:
                lat = []
                for i in range(n + 20):
                    got.pop(i, None)
                    t0 = time.perf_counter()
                    send(i)
                    with cond:
                        cond.wait_for(lambda i=i: i in got, timeout=2.0)
                    if i in got and i >= 20:                 # the first 20 warm routes up
                        lat.append(got[i] - t0)
                return lat

            def send_tx(i):
                t = max(0, clock.now_ns())
                frame = encode_frame(CoordFrame("auv1", i, t, 1.0))
                tx = m.AcommsTx(t_ns=t, vehicle_id="auv1", seq=i, frame=frame)
                bus.publish(keys.tx("auv1"), m.encode(tx))

            def send_ping(i):
                bus.publish("bench/ping", i.to_bytes(4, "big") + b"\0" * 80)

            raw = measure(send_ping)
            hop = measure(send_tx)
            raw2 = measure(send_ping)
            raw_all = raw + raw2
            print(f"  raw Zenoh relay (2 hops via a Python echo)  {_percentiles(raw_all)}  "
                  f"({len(raw_all)} pings)")
            print(f"  netem hop (tx -> netem -> rx)               {_percentiles(hop)}  ({len(hop)} frames)")
            print(f"  ratio of medians {statistics.median(hop) / statistics.median(raw_all):.2f}x raw")
    finally:
        netem.terminate()
        relay.terminate()
        netem.stderr.close()
        netem.wait(10)
        relay.wait(10)


def bench_rtf(tmp: Path, quick: bool) -> None:
    print("\n== 4. pacing jitter (steps started late; harmless), 3 vehicles + netem + recorder ==")
    for rtf in ((50, 100) if quick else (25, 50, 75, 100, 150)):
        out = tmp / f"rtf{rtf}.mcap"
        proc = up(PAPER, rtf, 5.0 * rtf if not quick else 2.0 * rtf, out)
        if proc.returncode != 0:
            print(f"  rtf {rtf}: shoal up failed: {proc.stderr[-300:]}")
            continue
        _, late, steps = lateness_and_late_steps(out)
        print(f"  rtf {rtf:>4}  late steps {late:5d} of {steps:6d}  ({late / max(steps, 1) * 100:.2f} %)")


def twenty_vehicle_scenario(path: Path) -> None:
    text = PAPER.read_text().split("[[vehicle]]")[0]
    for i in range(20):
        hears = ", ".join(f'"v{j}"' for j in (i - 1, i + 1) if 0 <= j < 20)
        text += (f'[[vehicle]]\nid = "v{i}"\npath = "helix"\npath_offset_m = [0.0, 0.0, {-5.0 * i}]\n'
                 f"start_position_m = [5.0, -10.0, {-5.0 * i + 5.0}]\ngamma0 = {79.5 - i}\n"
                 f"hears = [{hears}]\n\n")
    path.write_text(text)


def _proc_cpu_rss(pid: int) -> tuple[float, int]:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / 100.0          # utime + stime, clock ticks
    rss = 0
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) * 1024
    return cpu, rss


def bench_twenty(tmp: Path, quick: bool) -> None:
    print("\n== 5. twenty vehicles at rtf 1 ==")
    scn = tmp / "twenty.toml"
    twenty_vehicle_scenario(scn)
    dur = 15.0 if quick else 40.0
    out = tmp / "twenty.mcap"
    argv = [*CLI, "up", str(scn), "--rtf", "1", "--duration-s", str(dur), "--out", str(out), "--no-analyze",
            "--no-view"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    samples: dict[int, tuple[float, int, float]] = {}
    t_end = time.monotonic() + dur + 60
    while proc.poll() is None and time.monotonic() < t_end:
        for p in Path("/proc").iterdir():
            if not p.name.isdigit():
                continue
            try:
                cmd = (p / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"agent" in cmd and str(scn).encode() in cmd:
                try:
                    cpu, rss = _proc_cpu_rss(int(p.name))
                except OSError:
                    continue
                first = samples.get(int(p.name))
                samples[int(p.name)] = (cpu, max(rss, first[1] if first else 0),
                                        first[2] if first else time.monotonic())
        time.sleep(1.0)
    proc.wait(timeout=120)
    _, late, steps = lateness_and_late_steps(out)
    rss = [s[1] for s in samples.values()]
    cpu_pct = [s[0] / max(1e-9, dur) * 100 for s in samples.values()]
    print(f"  {len(samples)} agents: resident memory per agent max {max(rss) / 2**20:.1f} MB "
          f"(median {statistics.median(rss) / 2**20:.1f} MB); CPU per agent "
          f"~{statistics.median(cpu_pct):.1f} % of a core (sum {sum(cpu_pct):.0f} %); "
          f"late steps {late} of {steps} ({late / max(steps, 1) * 100:.2f} %)")


def _up_measured(scenario: Path, duration_s: float, out: Path, per_process, extra=()) -> dict:
    """``shoal up --rtf max``, sampling every child's CPU and RSS twice a second (a child's
    last sample is taken within half a second of its exit)."""
    argv = [*CLI, "up", str(scenario), "--rtf", "max", "--duration-s", str(duration_s), "--out", str(out),
            "--no-analyze", "--no-view", "--vehicles-per-process", str(per_process), *extra]
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    seen: dict[int, tuple[str, float, int, int]] = {}      # pid -> role, cpu, peak rss, vehicles
    while proc.poll() is None:
        for p in Path("/proc").iterdir():
            if not p.name.isdigit():
                continue
            try:
                cmd = [c.decode() for c in (p / "cmdline").read_bytes().split(b"\0")]
                if str(scenario) not in cmd or "fleet.cli" not in cmd or "up" in cmd[:4]:
                    continue
                cpu, rss = _proc_cpu_rss(int(p.name))
            except (OSError, IndexError, ValueError):
                continue
            role = cmd[cmd.index("fleet.cli") + 1]
            n = len(cmd[cmd.index("--ids") + 1].split(",")) if "--ids" in cmd else 1
            old = seen.get(int(p.name))
            seen[int(p.name)] = (role, cpu, max(rss, old[2] if old else 0), n)
        time.sleep(0.5)
    err = proc.stderr.read()
    whole = time.perf_counter() - t0
    cpu: dict[str, float] = {}
    for role, c, _, _ in seen.values():
        cpu[role] = cpu.get(role, 0.0) + c
    hosts = [(rss, n) for role, _, rss, n in seen.values() if role == "agent"]
    return {"rc": proc.returncode, "err": err, "whole_s": whole, "cpu": cpu, "hosts": hosts,
            "agents": len(hosts)}


def _interpreter_rss() -> int:
    """Resident memory of a process that has imported a vehicle's modules and opened nothing."""
    code = ("import agents.vehicle, fleet.clocks.process, shoal.zbus, zenoh;"
            "print([l for l in open('/proc/self/status') if l.startswith('VmRSS')][0].split()[1])")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    return int(res.stdout) * 1024


def bench_fleets(tmp: Path, quick: bool, sizes=(30, 60, 200)) -> None:
    import os

    print("\n== 6. fleets in lockstep, hosted and one process per vehicle, beside shoal sim ==")
    dur = 50.0 if quick else 200.0
    base_rss = _interpreter_rss()
    print(f"  load {os.getloadavg()[0]:.1f}; a bare vehicle process (imports, no session): "
          f"{base_rss / 2**20:.1f} MB resident")
    for n in sizes:
        scenario = write_fleet_toml(n, tmp / f"fleet{n}.toml")
        sim_bare = sim_wall_s(scenario, dur)
        ref = tmp / f"ref{n}.mcap"
        sim_wall_s(scenario, dur, ref)
        want = samples(ref)
        for per in ("auto", 1) if n <= 60 else ("auto",):
            out = tmp / f"fleet{n}-{per}.mcap"
            r = _up_measured(scenario, dur, out, per)
            if r["rc"] != 0:
                print(f"  {n} vehicles, --vehicles-per-process {per}: shoal up failed ({r['rc']}): "
                      f"{r['err'][-400:]}")
                continue
            run_s = lockstep_run_s(out)
            equal = samples(out) == want
            cpu = ", ".join(f"{k} {v:.1f} s" for k, v in sorted(r["cpu"].items(), key=lambda kv: -kv[1]))
            per_vehicle = ""
            if per == "auto" and r["agents"] < n:
                mb = [(rss - base_rss) / nv / 2**20 for rss, nv in r["hosts"] if nv > 1]
                per_vehicle = f"; {max(mb):.2f} MB resident per hosted vehicle (worst host)"
            print(f"  {n:4d} vehicles, {r['agents']:3d} agent processes: lockstep run {run_s:7.2f} s = "
                  f"{run_s / sim_bare:.2f}x shoal sim --no-record ({sim_bare:.2f} s); whole shoal up "
                  f"{r['whole_s']:.1f} s; CPU {cpu}{per_vehicle}; equal to sim: {equal}; "
                  f"load {os.getloadavg()[0]:.1f}")


def bench_cache(tmp: Path, quick: bool) -> None:
    """7. What recovery costs: the same lockstep runs with ``--cache 0`` (plain publishers) and
    the default ``--cache 256`` (Zenoh's advanced publishers, the recorder's subscriber with
    recovery), alternated, two rounds each: wall time of the run, CPU of every process, the
    worst agent process's peak resident memory."""
    import os

    from fleet.common import DEFAULT_RECOVERY

    print(f"\n== 7. recovery: --cache 0 against --cache {DEFAULT_RECOVERY} (lockstep, alternated) ==")
    rounds = 1 if quick else 2
    for label, scenario, dur, per in (("paper", PAPER, 300.0 if quick else 1000.0, 1),
                                      ("30 vehicles", write_fleet_toml(30, tmp / "cache30.toml"),
                                       50.0 if quick else 200.0, "auto")):
        res: dict[int, list] = {0: [], DEFAULT_RECOVERY: []}
        for _ in range(rounds):
            for n in res:
                out = tmp / f"cache-{n}.mcap"
                r = _up_measured(scenario, dur, out, per, ("--cache", str(n)))
                if r["rc"] != 0:
                    print(f"  {label}, --cache {n}: shoal up failed ({r['rc']}): {r['err'][-400:]}")
                    continue
                res[n].append((lockstep_run_s(out), sum(r["cpu"].values()), max(x for x, _ in r["hosts"]),
                               os.getloadavg()[0]))
        if not all(res.values()):
            continue
        (w0, c0, m0, _), (w1, c1, m1, _) = ([statistics.median(x[i] for x in v) for i in range(4)]
                                            for v in res.values())
        loads = ", ".join(f"{x[3]:.1f}" for v in res.values() for x in v)
        print(f"  {label}, {dur:g} s: run {w0:.2f} s -> {w1:.2f} s ({w1 / w0:.3f}x), CPU of all processes "
              f"{c0:.1f} s -> {c1:.1f} s ({c1 / c0:.3f}x), worst agent process peak RSS "
              f"{m0 / 2**20:.1f} -> {m1 / 2**20:.1f} MB (medians of {rounds}; load {loads})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=("lockstep", "fidelity", "lateness", "hop", "rtf", "twenty", "fleets",
                                       "cache"))
    ap.add_argument("--sizes", default="30,60,200", help="fleet sizes of section 6 (default 30,60,200)")
    args = ap.parse_args()
    sizes = tuple(int(x) for x in args.sizes.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for name, fn in (("lockstep", bench_lockstep), ("fidelity", bench_paced_fidelity),
                         ("lateness", bench_lateness), ("hop", bench_hop), ("rtf", bench_rtf),
                         ("twenty", bench_twenty),
                         ("fleets", lambda t, q: bench_fleets(t, q, sizes)), ("cache", bench_cache)):
            if args.only in (None, name):
                fn(t, args.quick)


if __name__ == "__main__":
    main()
