"""``shoal up``: the live fleet on this machine, every role its own OS process.

Starts netem (on 127.0.0.1:7447 when it is free, else on a free port, and says which; it
will not start the run without the recorder), waits until it listens, then the recorder, the
viewer and one agent per scenario vehicle (all connecting to netem); prints the command that
adds a vehicle to this fleet (``shoal agent`` finds the fleet by itself through netem's
runtime file, ``fleet.runtime``), shows a status line, stops every child cleanly at the end
or on Ctrl-C, then prints its final status and the ``shoal analyze`` summary. ``--rtf max``
runs the fleet in lockstep.

A port found free may be taken before netem binds it (another fleet, a test): netem then
exits at once ("the port is taken") and the launcher tries again on another port, up to
``BIND_ATTEMPTS`` times, before it starts anything else.

Children die with the launcher (Linux PR_SET_PDEATHSIG), so a killed launcher leaves no
orphans; their logs go to ``<out>.logs/<role>.log``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

from fleet import runtime
from fleet.common import (
    DEFAULT_RECOVERY,
    EXIT_CLOCK,
    EXIT_LOST,
    EXIT_OK,
    EXIT_RUNTIME,
    EXIT_SHORT,
    EXIT_WITHOUT,
    MAX_RECOVERY,
    NETEM_PORT,
    SUGGESTED_RECOVERY,
    InputError,
    add_scenario_args,
    cannot_write,
    float_arg,
    have_rerun,
    int_arg,
    load_scenario,
    port_arg,
    print_config,
    require_foxglove,
    rtf_arg,
    rtf_text,
    seed_arg,
    warn_before_run,
)
from shoal import messages as m
from shoal.keys import Keys
from shoal.trust import identity_problem

PR_SET_PDEATHSIG = 1
STOP_GRACE_S = 15.0
END_GRACE_S = 60.0          # lockstep: netem and the recorder end by themselves; this is the limit
EXIT_INTERRUPTED = 128 + signal.SIGINT      # a run the user stopped before its end
LOUD = (EXIT_CLOCK, EXIT_WITHOUT, EXIT_LOST, EXIT_SHORT)   # what a run says it did not do, worst first
SOLO_PER_CORE = 5          # --vehicles-per-process auto: one process each up to this many vehicles a
#                             core. Measured on 2 cores (lockstep, 200 s, load 5-10): 10 vehicles 4.4 s
#                             one each against 5.1 s in two hosts; 20 vehicles 9.6 s against 7.6 s


def usable_cores() -> int:
    """The cores this process may run on (a container limited to some has fewer than the host)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


SOLO_MAX = SOLO_PER_CORE * usable_cores()
READY_S_PER_PROCESS = 3.0   # how long netem waits for the fleet, per process (measured: 60 vehicles
#                             on two loaded cores took ~100 s to all be there)
BIND_ATTEMPTS = 5           # ports tried when the one chosen is taken before netem binds it
NETEM_READY_S = 90.0        # netem listens within a few seconds; a loaded machine may take longer
FINAL_STATS_S = 10.0        # how long the last status line waits for netem's and the agents' final Stats
LISTENING = "listening on"  # what netem logs once it is bound (``fleet.commands.netem``)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_free(port: int) -> bool:
    """Nobody listens on 127.0.0.1:``port`` now (a hint only: it may be taken the next moment).
    SO_REUSEADDR as a listener binds: the connections of a fleet that just ended (TIME_WAIT,
    about a minute) do not make the port look taken."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _next(vals: list[tuple[float, ...]]) -> tuple[float, ...]:
    """The next of a sequence of points: the last plus the last step (one point: 5 m down)."""
    if len(vals) == 1:
        return (*vals[0][:2], vals[0][2] + 5.0)
    return tuple(round(b + (b - a), 2) for a, b in zip(vals[-2], vals[-1], strict=True))


def new_vehicle_id(ids: list[str]) -> str:
    """An id the scenario does not use, after its last one: auv3 -> auv4."""
    last = ids[-1]
    stem = last.rstrip("0123456789")
    n = int(last[len(stem):] or 1)
    for cand in (f"{stem}{k}" for k in range(n + 1, n + 1000)):
        if len(cand) <= 8 and cand not in ids:
            return cand
    return next(f"v{k}" for k in range(1000) if f"v{k}" not in ids)


def add_vehicle_command(scenario: str, scn, extra: list[str]) -> str:
    """The ``shoal agent`` line that adds one more vehicle to this fleet: after the
    scenario's last vehicle (its path, the next offset, start and gamma0 in the fleet's own
    spacing), hearing it and heard by it; with the run's own overrides (``extra``), so it ends
    when the fleet does. It needs no ``--connect``: it finds this fleet's netem itself."""
    last = scn.vehicle[-1]
    vs = scn.vehicle[-2:]
    offset = _next([v.path_offset_m for v in vs])
    start = _next([v.start_position_m for v in vs])
    gamma0 = round(last.gamma0 - (vs[0].gamma0 - last.gamma0 if len(vs) == 2 else 5.0), 2)
    vec = lambda v: ",".join(f"{x:g}" for x in v)  # noqa: E731
    argv = ["shoal", "agent", "-s", scenario, "--id", new_vehicle_id(scn.ids()), "--path", last.path,
            "--path-offset", vec(offset), "--start", vec(start), "--gamma0", f"{gamma0:g}",
            "--hears", last.id, "--heard-by", last.id, *extra]
    return shlex.join(argv)


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def register(sub) -> None:
    u = sub.add_parser(
        "up", help="the live fleet on this machine: netem, recorder and every vehicle as processes",
        description="Start netem, the recorder, the viewer and one agent per vehicle of SCENARIO as OS "
        "processes on loopback (free ports, multicast off), show a status line, stop everything at the "
        "end or on Ctrl-C, then print the `shoal analyze` summary of the recording. --rtf X paces the "
        "fleet at X times real time; --rtf max runs it in lockstep, as fast as its slowest process, with "
        "every fate and nav sample equal to `shoal sim`'s.",
    )
    u.add_argument("scenario", metavar="SCENARIO", help="scenario TOML, e.g. scenarios/paper.toml")
    u.add_argument("--rtf", type=rtf_arg, default=20.0, metavar="X|max",
                   help="real-time factor (0.01 to 10000; default 20: the paper's 1000 s in 50 s), or "
                   "'max': lockstep")
    u.add_argument("--duration-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="simulated seconds (overrides clock.duration_s)")
    u.add_argument("--seed", type=seed_arg, metavar="N", help="random seed (overrides seed)")
    u.add_argument("--out", "-o", metavar="RUN.mcap", help="recording (default runs/<name>-live.mcap)")
    u.add_argument("--port", type=port_arg, metavar="PORT",
                   help=f"netem's port on 127.0.0.1 (default {NETEM_PORT} when it is free, else a free one; "
                   "`shoal agent` and the other commands find it by themselves)")
    u.add_argument("--no-analyze", action="store_true", help="do not print the analysis at the end")
    u.add_argument("--no-view", action="store_true", help="do not start the Rerun web viewer")
    u.add_argument("--no-foxglove", action="store_true",
                   help="record without the Foxglove channels (as shoal record --no-foxglove)")
    u.add_argument("--web-port", type=port_arg, default=9090, metavar="PORT",
                   help="web viewer port (default 9090)")
    u.add_argument("--grpc-port", type=port_arg, default=9876, metavar="PORT",
                   help="viewer data port (default 9876)")
    u.add_argument("--foxglove-port", type=port_arg, metavar="PORT",
                   help="also serve the fleet live to Foxglove or Lichtblick on ws://127.0.0.1:PORT (shoal "
                   "view --foxglove; needs pip install 'shoal[foxglove]'); default: no Foxglove server")
    u.add_argument("--ros2", action="store_true",
                   help="also publish the fleet as ROS 2 topics on rmw_zenoh (shoal ros2; needs pip install "
                   "'shoal[ros2]'): ROS 2 nodes connect to tcp/127.0.0.1:PORT (--ros2-port)")
    u.add_argument("--ros2-port", type=port_arg, default=7449, metavar="PORT",
                   help="with --ros2: where ROS 2 nodes connect (default 7449)")
    u.add_argument("--ros2-vehicle", action="append", default=[], metavar="ID",
                   help="with --ros2: a scenario vehicle a ROS 2 node drives instead of a shoal agent "
                   "(its frames on <ns>/<ID>/acomms/tx, its deliveries on <ns>/<ID>/acomms/rx; repeatable)")
    u.add_argument("--vehicles-per-process", type=per_process_arg, default="auto", metavar="N|auto",
                   help="vehicles hosted by one agent process (shoal agent --ids): 1 is one OS process per "
                   f"vehicle, the emulation mode; auto (default) is 1 up to {SOLO_PER_CORE} vehicles a core "
                   f"({SOLO_MAX} here) and beyond that as many processes as cores, each hosting its share "
                   "(more processes than cores spend the run switching between them)")
    u.add_argument("--cache", type=int_arg(0, MAX_RECOVERY, "a number of messages"),
                   default=DEFAULT_RECOVERY, metavar="N",
                   help="each process keeps each key's last N messages for the recorder to ask for when "
                   f"it missed them (as the other commands' --cache, e.g. {SUGGESTED_RECOVERY}; default "
                   f"{DEFAULT_RECOVERY}: off)")
    add_scenario_args(u)
    u.set_defaults(func=run)


def per_process_arg(text: str):
    return text if text == "auto" else int_arg(1, 5000, "auto or a number of vehicles")(text)


def agent_groups(ids: list[str], per_process, cores: int | None = None) -> list[list[str]]:
    """The vehicles of each agent process, in scenario order: ``per_process`` a number, or
    "auto" (one each up to ``SOLO_PER_CORE`` a core, else one process per core with its share)."""
    if not ids:
        return []
    if per_process == "auto":
        procs = max(1, cores if cores is not None else usable_cores())
        per_process = 1 if len(ids) <= SOLO_PER_CORE * procs else -(-len(ids) // procs)
    return [ids[i:i + per_process] for i in range(0, len(ids), per_process)]


def group_name(group: list[str]) -> str:
    """A process's name (its log file): the vehicle's id, or ``host+<first>`` for a host (no
    vehicle id has a '+': a host's name is never a vehicle's)."""
    return group[0] if len(group) == 1 else f"host+{group[0]}"


def group_argv(group: list[str]) -> list[str]:
    if len(group) == 1:
        return ["--id", group[0]]
    return ["--ids", ",".join(group)]


class Status:
    """What the status line shows, from the processes' ``Stats`` (once a second each): the
    launcher reads no nav and no fate, so it costs the fleet nothing at any speed."""

    def __init__(self, scn=None, keys=None) -> None:
        self.scn = scn                          # for the traffic's periodic reference
        self.keys = keys if keys is not None or scn is None else Keys(scn.fleet.name)
        self.stats: dict[str, m.Stats] = {}     # process -> its latest Stats
        self.rejected: Counter = Counter()      # malformed input seen by the status line
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)

    def on_stats(self, key: str, payload: bytes) -> None:
        st = m.decode_counted(payload, m.Stats, self.rejected, "stats")
        if st is None:
            return
        problem = identity_problem(self.keys, key, st) if self.keys is not None else None
        if problem is not None:            # one process's Stats in another's name: not shown
            self.rejected[problem] += 1
            return
        with self.lock:
            old = self.stats.get(st.id)
            if old is None or not old.final:       # a final report is the last word
                self.stats[st.id] = st
            self.changed.notify_all()

    def wait_final(self, ids, timeout_s: float) -> bool:
        """Wait until each of ``ids`` has sent its final ``Stats`` (False: not all within
        ``timeout_s``, e.g. a process killed; the line then shows their latest)."""
        with self.lock:
            return self.changed.wait_for(
                lambda: all(i in self.stats and self.stats[i].final for i in ids), timeout=timeout_s)

    def total(self, name: str) -> int:
        return sum(st.counters.get(name, 0) for st in self.stats.values())

    def coordination_error(self) -> float:
        """max - min gamma at the latest mark every vehicle has reported (nan before that)."""
        agents = [st for st in self.stats.values() if st.role == "agent"]
        marks = [{k: v for k, v in st.values.items() if k.startswith("gamma@")} for st in agents]
        common = set.intersection(*(set(mk) for mk in marks)) if len(marks) > 1 else set()
        if not common:
            return float("nan")
        latest = max(common, key=lambda k: float(k.partition("@")[2]))
        g = [mk[latest] for mk in marks]
        return max(g) - min(g)

    def line(self, duration_s: float) -> str:
        with self.lock:
            t_ns = max((st.t_ns for st in self.stats.values() if st.role == "agent"), default=0)
            err = self.coordination_error()
            netem = self.stats.get("netem")
            delivered = netem.counters.get("delivered", 0) if netem else 0
            dropped = sum(v for k, v in netem.counters.items() if k.startswith("dropped_")) if netem else 0
            defects = sum(self.total(k) for k in ("frames_used_late", "released_late", "submitted_late",
                                                        "positions_late"))
            # paced, a geometry-free channel: fates netem recorded without a late receiver's range
            unknown = netem.counters.get("ranges_unknown", 0) if netem else 0
            agents = [st for st in self.stats.values() if st.role == "agent"]
            sent = sum(st.counters.get("frames_sent", 0) for st in agents)
            gaps = [st.counters["tx_interval_min_ns"] for st in agents if "tx_interval_min_ns" in st.counters]
            notes = []
            if self.scn is not None:
                from viz.analysis import periodic_frames

                ref = sum(periodic_frames(self.scn, st.id, 0, st.t_ns) for st in agents)
                if ref:
                    notes.append(f"{sent / ref:.3g} of periodic")
            if gaps:
                notes.append(f"min interval {min(gaps) * 1e-9:.3g} s")
            tx = f"broadcasts {sent}" + (f" ({', '.join(notes)})" if notes else "")
            return (f"t {t_ns * 1e-9:7.1f} / {duration_s:g} s   worst coordination error {err:8.4f}   "
                    f"{tx}   frames delivered {delivered}, dropped {dropped}   "
                    f"pacing: {self.total('pacing_late_steps')} steps late (no effect)   "
                    f"fidelity defects: {defects}" + (f"   ranges unknown: {unknown}" if unknown else ""))


def _start_netem(spawn, children, logs: Path, args, argv_of) -> tuple[str, str]:
    """Start netem and wait until it listens: (its endpoint, what to say about the port).
    On 7447 when it is free (or ``--port``); if the port is taken before netem binds it,
    netem exits at once and another free port is tried."""
    wanted = args.port if args.port is not None else NETEM_PORT
    why = ""
    if args.port is None and not port_free(wanted):
        why = f"port {NETEM_PORT} is taken (another fleet?)"
        wanted = free_port()
    for attempt in range(BIND_ATTEMPTS):
        endpoint = f"tcp/127.0.0.1:{wanted}"
        spawn("netem", argv_of(endpoint))
        proc, log = children["netem"], logs / "netem.log"
        deadline = time.monotonic() + NETEM_READY_S
        while time.monotonic() < deadline:
            if LISTENING in log.read_text(errors="replace"):
                return endpoint, why
            try:
                proc.wait(timeout=0.05)     # returns at once once netem has exited
                break
            except subprocess.TimeoutExpired:
                pass
        else:
            raise LaunchError(f"netem did not listen on {endpoint} within {NETEM_READY_S:g} s; see {log}")
        text = log.read_text(errors="replace")
        taken = "the port is taken" in text or "Address already in use" in text
        if not taken:
            raise LaunchError(f"netem exited at start (code {proc.returncode}): "
                              f"{text.strip().splitlines()[-1] if text.strip() else 'no output'}; see {log}")
        if args.port is not None:
            raise InputError(f"port {args.port} is taken (another fleet's netem?); choose another with "
                             "--port, or leave --port out and a free one is taken")
        why = f"port {wanted} was taken as netem started (attempt {attempt + 1})"
        wanted = free_port()
    raise LaunchError(f"netem found no free port in {BIND_ATTEMPTS} attempts; see {logs / 'netem.log'}")


class LaunchError(Exception):
    """The fleet could not be started (netem would not listen): exit 1, said in one line."""


def run(args) -> int:
    scn, _ = load_scenario(args)
    if args.print_config:
        return print_config(scn)
    warn_before_run(scn)
    duration = scn.clock.duration_s
    lockstep = args.rtf is None
    if args.foxglove_port is not None:
        require_foxglove("shoal up --foxglove-port")
    ros2 = args.ros2 or bool(args.ros2_vehicle)
    if ros2:
        from fleet.commands.ros2 import require_rosbags

        require_rosbags("shoal up --ros2")
        unknown = [v for v in args.ros2_vehicle if v not in scn.ids()]
        if unknown:
            raise InputError(f"--ros2-vehicle {', '.join(unknown)}: not a vehicle of the scenario "
                             f"({', '.join(scn.ids())}); add a new one with shoal ros2 --vehicle")
    out = Path(args.out) if args.out else Path("runs") / f"{Path(args.scenario).stem}-live.mcap"
    logs = out.with_suffix(".logs")
    try:
        logs.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise cannot_write(logs, exc) from None
    # every process keeps the same recovery cache (``--cache``: the scenario's sets are on every
    # command line, and so is this)
    sets = [a for o in args.overrides for a in ("--set", o)] + ["--cache", str(args.cache)]
    if args.duration_s is not None:
        sets += ["--set", f"clock.duration_s={args.duration_s!r}"]
    if args.seed is not None:
        sets += ["--set", f"seed={args.seed}"]
    base = [sys.executable, "-m", "fleet.cli"]
    children: dict[str, subprocess.Popen] = {}

    def spawn(name: str, argv: list[str]) -> None:
        fh = open(logs / f"{name}.log", "wb")  # noqa: SIM115 - the child owns it
        children[name] = subprocess.Popen(
            base + argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        fh.close()

    # Every child before the launcher opens Zenoh: forking is only safe without threads.
    view = not args.no_view and have_rerun()
    if not args.no_view and not view:
        print("shoal up: no viewer: rerun-sdk is not installed (pip install 'shoal[view]'); "
              "the run is recorded as usual", file=sys.stderr)
    foxglove = args.foxglove_port is not None
    waits = ["--require", "recorder"] + (["--wait-for", "viewer"] if view or foxglove or ros2 else [])
    # every process starts at once: on two cores 60 of them take a minute or more to import and
    # say they are there, and one that comes after the start is not in the run from t = 0
    agents = [v.id for v in scn.vehicle if v.id not in args.ros2_vehicle]
    groups = agent_groups(agents, args.vehicles_per_process)
    waits += ["--ready-timeout-s", f"{max(30.0, READY_S_PER_PROCESS * (len(groups) + 2)):g}"]
    try:
        endpoint, why = _start_netem(spawn, children, logs, args, lambda ep: [
            "netem", "-s", args.scenario, "--rtf", rtf_text(args.rtf), "-l", ep, *waits, *sets])
    except LaunchError as exc:
        print(f"shoal up: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    spawn("record", ["record", "-s", args.scenario, "-o", str(out), "-e", endpoint, *sets,
                     *(["--no-foxglove"] if args.no_foxglove else [])])
    if view:
        spawn("view", ["view", "-s", args.scenario, "-e", endpoint, "--web-port", str(args.web_port),
                       "--grpc-port", str(args.grpc_port), *sets])
    if foxglove:
        spawn("foxglove", ["view", "-s", args.scenario, "-e", endpoint, "--foxglove", "--port",
                           str(args.foxglove_port), *sets])
    if ros2:
        driven = [a for v in args.ros2_vehicle for a in ("--vehicle", v)]
        spawn("ros2", ["ros2", "-s", args.scenario, "-e", endpoint, "--ros-listen",
                       f"tcp/127.0.0.1:{args.ros2_port}", *driven, *sets])
    procs = [group_name(g) for g in groups]
    for g, name in zip(groups, procs, strict=True):
        spawn(name, ["agent", "-s", args.scenario, *group_argv(g), "-e", endpoint, *sets])
    auto = f"; more than {SOLO_MAX}: one process per core" if args.vehicles_per_process == "auto" else ""
    hosted = (f" in {len(groups)} agent processes (up to {len(groups[0])} vehicles each{auto}; "
              "--vehicles-per-process chooses)") if len(groups) < len(agents) else ""
    print(f"shoal up: fleet {scn.fleet.name}, {len(agents)} vehicles{hosted}, rtf {rtf_text(args.rtf)}"
          f"{' (lockstep)' if lockstep else ''}, netem on {endpoint}"
          f"{f' ({why}: took a free one)' if why else ''}; logs in {logs}/", file=sys.stderr)
    found = runtime.entry_path(children["netem"].pid)
    print(f"shoal up: add a vehicle from another terminal (it finds this fleet by itself, through "
          f"{found}; from elsewhere add -e {endpoint}):\n    "
          f"{add_vehicle_command(args.scenario, scn, sets)}", file=sys.stderr)
    if view:
        from viz.live_view import viewer_url

        print(f"shoal up: watch it at {viewer_url(args.web_port, args.grpc_port)}", file=sys.stderr)
    if foxglove:
        print(f"shoal up: in Foxglove or Lichtblick, open ws://127.0.0.1:{args.foxglove_port} "
              "(Foxglove WebSocket)", file=sys.stderr)
    if ros2:
        print(f"shoal up: ROS 2 (rmw_zenoh) nodes: ZENOH_CONFIG_OVERRIDE='connect/endpoints="
              f"[\"tcp/127.0.0.1:{args.ros2_port}\"]' ros2 topic list", file=sys.stderr)

    stop = threading.Event()
    interrupted: list[bool] = []            # stopped by Ctrl-C / SIGTERM: the user ended it short
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: (interrupted.append(True), stop.set()))
    from shoal.zbus import ZenohBus, ZenohSettings

    status = Status(scn)
    tty = sys.stderr.isatty()
    failed = False
    t_start = time.monotonic()
    bus = ZenohBus(ZenohSettings(connect=[endpoint]))
    try:
        bus.subscribe(f"shoal/{scn.fleet.name}/*/stats", status.on_stats)
        last_print = 0.0
        while not stop.is_set():
            if all(children[a].poll() is not None for a in procs):
                break
            for name in ("netem", "record"):       # the viewer is optional: not in this list
                code = children[name].poll()
                # a lockstep netem and recorder end by themselves at the end of the run
                if code is not None and not (lockstep and code in (0, *LOUD)):
                    print(f"\nshoal up: {name} exited early (code {children[name].returncode}); "
                          f"see {logs / (name + '.log')}", file=sys.stderr)
                    failed = True
                    stop.set()
            now = time.monotonic()
            if tty or now - last_print >= 5.0:
                last_print = now
                line = status.line(duration)
                sys.stderr.write(f"\r{line}" if tty else f"{line}\n")
                sys.stderr.flush()
            stop.wait(0.25)
        if lockstep and not stop.is_set():
            # the run is over: netem grants the last window and the recorder, an observer,
            # finishes its file once it holds everything; both then exit by themselves
            for name in ("netem", "record"):
                try:
                    children[name].wait(timeout=END_GRACE_S)
                except subprocess.TimeoutExpired:
                    print(f"shoal up: {name} did not end within {END_GRACE_S:g} s; stopping it",
                          file=sys.stderr)
        # the viewer and the recorder before netem: they finish their files
        viewers = (["view"] if view else []) + (["foxglove"] if foxglove else []) + (["ros2"] if ros2 else [])
        for name in procs + viewers + ["record", "netem"]:
            p = children[name]
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=STOP_GRACE_S)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
                    failed = True
        # The last line is final: each process publishes its final Stats as it stops (the
        # ones of a second before lagged by up to a second x rtf: "delivered 1960" where the
        # run delivered 2000); the bus is still open to hear them.
        status.wait_final(["netem", *agents], FINAL_STATS_S)
        sys.stderr.write(("\r" if tty else "") + f"{status.line(duration)}\n")
    finally:
        for p in children.values():       # an exception above: nobody is left running
            if p.poll() is None:
                p.kill()
                p.wait()
        bus.close()
    wall = time.monotonic() - t_start
    codes = {n: p.returncode for n, p in children.items()}
    optional = ("view", "foxglove", "ros2")
    bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT, *LOUD) and n not in optional}
    for name, what in (("view", "viewer"), ("foxglove", "Foxglove server"), ("ros2", "ROS 2 bridge")):
        if name in codes and codes[name] not in (0, -signal.SIGINT):
            print(f"shoal up: the {what} failed (code {codes[name]}; port taken? see "
                  f"{logs / (name + '.log')}); the run itself is unaffected", file=sys.stderr)
    if bad:
        print(f"shoal up: children failed: {bad}; logs in {logs}/", file=sys.stderr)
        failed = True
    print(f"shoal up: recording {out} ({wall:.1f} s of wall time)", file=sys.stderr)
    # what the children said in their exit codes (docs/SECURITY.md), the worst first
    said = sorted({c for c in codes.values() if c in LOUD}, key=LOUD.index)
    verdict = said[0] if said else None
    if out.exists():
        from viz.analysis import analyze, format_report
        from viz.mcap_io import read_recording

        try:
            rep = analyze(read_recording(out)).report
            if not args.no_analyze:
                print(format_report(rep))
            done = rep["completeness"]
            if not done["complete"]:
                if verdict is None and interrupted:
                    verdict = EXIT_INTERRUPTED           # asked for: said, the usual Ctrl-C code
                elif verdict is None:
                    verdict = EXIT_LOST if done["messages_missing"] or rep["run"]["truncated"] else EXIT_SHORT
                print(f"shoal up: the run is incomplete: {'; '.join(done['missing'])} (exit {verdict})",
                      file=sys.stderr)
        except ValueError as exc:
            print(f"shoal up: cannot analyse {out}: {exc}", file=sys.stderr)
            failed = True
    if verdict is not None:
        return verdict
    return EXIT_RUNTIME if failed else EXIT_OK
