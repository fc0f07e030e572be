"""The live commands: ``shoal netem``, ``shoal agent``, ``shoal record``.

Each is one OS process on Zenoh (flags as in zenoh-python's examples:
``--connect/-e``, ``--listen/-l``, ``--mode/-m``, ``--config/-c``). SIGINT and
SIGTERM stop it cleanly: the loop ends, the MCAP file is finished, the Zenoh
session is closed (its threads would otherwise keep the process alive).
"""

from __future__ import annotations

import argparse
import contextlib
import re
import signal
import sys
import threading
import time
from pathlib import Path

from fleet.common import (
    EXIT_OK,
    InputError,
    add_scenario_args,
    cannot_write,
    float_arg,
    load_scenario,
    require_rerun,
    seed_arg,
)
from shoal import scenario as sc
from shoal.clock import s_to_ns
from shoal.keys import Keys

NETEM_PORT = 7447
DEFAULT_NETEM = f"tcp/127.0.0.1:{NETEM_PORT}"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def add_zenoh_args(p: argparse.ArgumentParser, *, listen: list[str], connect: list[str]) -> None:
    g = p.add_argument_group("zenoh (as in zenoh-python's examples)")
    g.add_argument("--mode", "-m", default="peer", choices=("peer", "client"),
                   help="session mode (default peer)")
    g.add_argument("--connect", "-e", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to (repeatable; default {', '.join(connect) or 'none'})")
    g.add_argument("--listen", "-l", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {', '.join(listen)})")
    g.add_argument("--config", "-c", metavar="FILE", help="a zenoh JSON5 config file to start from")
    p.set_defaults(_listen_default=listen, _connect_default=connect)


def zenoh_settings(args):
    from shoal.zbus import ZenohSettings

    return ZenohSettings(mode=args.mode, connect=args.connect or list(args._connect_default),
                         listen=args.listen or list(args._listen_default), config_file=args.config)


@contextlib.contextmanager
def live_session(args):
    """Open the bus, turn SIGINT/SIGTERM into a stop event, close everything on exit."""
    from shoal.zbus import BusConfigError, ZenohBus

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        bus = ZenohBus(zenoh_settings(args))
    except BusConfigError as exc:
        raise InputError(str(exc)) from None
    try:
        yield bus, stop
    finally:
        bus.close()


def register(sub) -> None:
    n = sub.add_parser(
        "netem", help="the acoustic medium between live vehicles, and the fleet clock",
        description="Relay every vehicle's frames through the scenario's channel (delay, outages, "
        "loss) and publish each fate; own the fleet clock (t_sim = (wall - epoch) x rtf). A "
        "restarted netem joins the clock the fleet is already running.",
    )
    n.add_argument("--scenario", "-s", required=True, metavar="SCENARIO")
    n.add_argument("--rtf", type=float_arg(strictly_positive=True), default=1.0, metavar="X",
                   help="real-time factor: simulated seconds per wall second (default 1)")
    n.add_argument("--ready-timeout-s", type=float_arg(strictly_positive=False), default=30.0,
                   metavar="S", help="wait this long for the scenario's vehicles before starting "
                   "the clock (default 30)")
    n.add_argument("--lookahead-ms", type=float_arg(strictly_positive=False), default=20.0, metavar="MS",
                   help="release deliveries this much wall time before their arrival time; receivers "
                   "hold them until then, which absorbs transport jitter (default 20)")
    n.add_argument("--wait-for", action="append", default=[], choices=("recorder", "viewer"),
                   help="also wait for this process before starting the clock")
    n.add_argument("--exit-at-end", action="store_true",
                   help="exit once the clock reaches clock.duration_s (default: run until stopped, "
                   "for vehicles added later)")
    add_scenario_args(n)
    add_zenoh_args(n, listen=[DEFAULT_NETEM], connect=[])
    n.set_defaults(func=cmd_netem)

    a = sub.add_parser(
        "agent", help="one vehicle as its own process; or add a new vehicle to a running fleet",
        description="Run vehicle ID of SCENARIO, paced by the fleet clock served by netem. To add a "
        "vehicle that is not in the scenario, give it on the command line: --path, --start and "
        "--hears at least, e.g. `shoal agent -s scenarios/paper.toml --id auv4 --path helix "
        "--path-offset 0,0,5 --start 5,-25,10 --gamma0 60 --hears auv3 --heard-by auv3`.",
    )
    a.add_argument("--scenario", "-s", required=True, metavar="SCENARIO")
    a.add_argument("--id", required=True, help="vehicle id (1-8 of A-Za-z0-9_-)")
    a.add_argument("--model", help="model preset of a new vehicle (default remus100)")
    a.add_argument("--path", help="path template of a new vehicle (a [paths] name of the scenario)")
    a.add_argument("--path-offset", type=_vec3, metavar="X,Y,Z", help="translation of the path [m]")
    a.add_argument("--start", type=_vec3, metavar="X,Y,Z", help="start position, NED [m]")
    a.add_argument("--gamma0", type=float, help="initial coordination state")
    a.add_argument("--hears", type=_ids, metavar="ID,ID", help="ids this vehicle receives from")
    a.add_argument("--heard-by", type=_ids, default=[], metavar="ID,ID",
                   help="ids that should receive this vehicle (netem routes them; they accept it)")
    a.add_argument("--duration-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="stop at this simulated time (default clock.duration_s)")
    add_scenario_args(a)
    add_zenoh_args(a, listen=["tcp/127.0.0.1:0"], connect=[DEFAULT_NETEM])
    a.set_defaults(func=cmd_agent)

    u = sub.add_parser(
        "up", help="the live fleet on this machine: netem, recorder and every vehicle as processes",
        description="Start netem, the recorder and one agent per vehicle of SCENARIO as OS processes on "
        "loopback (free ports, multicast off), show a status line, stop everything at the end or on "
        "Ctrl-C, then print the `shoal analyze` summary of the recording.",
    )
    u.add_argument("scenario", metavar="SCENARIO")
    u.add_argument("--rtf", type=float_arg(strictly_positive=True), default=20.0, metavar="X",
                   help="real-time factor (default 20: the paper's 1000 s in 50 s)")
    u.add_argument("--duration-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="simulated seconds (overrides clock.duration_s)")
    u.add_argument("--seed", type=seed_arg, metavar="N", help="random seed (overrides seed)")
    u.add_argument("--out", "-o", metavar="RUN.mcap", help="recording (default runs/<name>-live.mcap)")
    u.add_argument("--no-analyze", action="store_true", help="do not print the analysis at the end")
    u.add_argument("--no-view", action="store_true", help="do not start the Rerun web viewer")
    u.add_argument("--web-port", type=int, default=9090, metavar="PORT",
                   help="web viewer port (default 9090)")
    u.add_argument("--grpc-port", type=int, default=9876, metavar="PORT",
                   help="viewer data port (default 9876)")
    add_scenario_args(u)
    u.set_defaults(func=_cmd_up)

    c = sub.add_parser(
        "channel", help="change the running channel: shoal channel set channel.bernoulli.p=0.3",
        description="Reconfigure a running netem: each KEY=VALUE is a channel.* key of the scenario "
        "format, validated as at load. netem records the change on the events key; this command "
        "prints netem's answer (exit 0 applied, 2 refused, 1 no netem answered).",
    )
    c.add_argument("action", choices=("set",))
    c.add_argument("assignments", nargs="+", metavar="KEY=VALUE")
    who = c.add_mutually_exclusive_group()
    who.add_argument("--scenario", "-s", metavar="SCENARIO", help="take the fleet name from this scenario")
    who.add_argument("--fleet", default=None, help="fleet name (default: 'fleet', the scenario default)")
    c.add_argument("--timeout-s", type=float_arg(strictly_positive=True), default=5.0, metavar="S")
    add_zenoh_args(c, listen=["tcp/127.0.0.1:0"], connect=[DEFAULT_NETEM])
    c.set_defaults(func=cmd_channel)

    v = sub.add_parser(
        "view", help="watch a live fleet in Rerun: web viewer (default), native viewer, or a file",
        description="Subscribe to the fleet and draw it with the Rerun bridge: 3-D paths, bodies, "
        "trails, targets, frames delivered and dropped, and the time series. By default serves the "
        "Rerun web viewer on 127.0.0.1 (--web-port) and prints the URL to open; --viewer URL sends to "
        "a running native viewer; --save writes an .rrd file. If drawing falls behind, the oldest "
        "telemetry is dropped (counted), never the fleet's own traffic.",
    )
    v.add_argument("--scenario", "-s", required=True, metavar="SCENARIO")
    v.add_argument("--web-port", type=int, default=9090, metavar="PORT",
                   help="web viewer port (default 9090)")
    v.add_argument("--grpc-port", type=int, default=9876, metavar="PORT",
                   help="the viewer's data port (default 9876)")
    v.add_argument("--bind", default="127.0.0.1",
                   help="address the web viewer listens on (default 127.0.0.1; 0.0.0.0 only in a container)")
    out = v.add_mutually_exclusive_group()
    out.add_argument("--viewer", metavar="URL", help="a native viewer's gRPC URL instead of the web viewer")
    out.add_argument("--save", metavar="RUN.rrd", help="write an .rrd file instead of serving a viewer")
    add_scenario_args(v)
    add_zenoh_args(v, listen=["tcp/127.0.0.1:0"], connect=[DEFAULT_NETEM])
    v.set_defaults(func=cmd_view)

    r = sub.add_parser(
        "record", help="record every message of a live fleet to MCAP",
        description="Subscribe to shoal/<fleet>/** and write the same MCAP layout as `shoal sim` "
        "(so `shoal analyze` reads both). The file is flushed at least every second of wall time; "
        "SIGINT/SIGTERM finish it.",
    )
    r.add_argument("--scenario", "-s", required=True, metavar="SCENARIO")
    r.add_argument("--out", "-o", required=True, metavar="RUN.mcap")
    r.add_argument("--flush-every-s", type=float_arg(strictly_positive=True), default=1.0, metavar="S")
    r.add_argument("--exit-at-end", action="store_true",
                   help="finish the file and exit once the fleet clock is past clock.duration_s "
                   "(plus 2 s of wall time for the final stats); default: record until stopped")
    add_scenario_args(r)
    add_zenoh_args(r, listen=["tcp/127.0.0.1:0"], connect=[DEFAULT_NETEM])
    r.set_defaults(func=cmd_record)


def _cmd_up(args) -> int:
    from fleet.launcher import cmd_up

    if args.print_config:
        return _print_config(load_scenario(args)[0])
    return cmd_up(args)


def _vec3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(map(lambda v: abs(v) < 1e12, vals)):
        raise argparse.ArgumentTypeError(f"{text!r} is not three numbers X,Y,Z")
    return vals  # type: ignore[return-value]


def _ids(text: str) -> list[str]:
    ids = [t.strip() for t in text.split(",") if t.strip()]
    for i in ids:
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,8}", i):
            raise argparse.ArgumentTypeError(f"{i!r} is not a vehicle id (1-8 of A-Za-z0-9_-)")
    return ids


def _print_config(scn) -> int:
    import json

    print(json.dumps(sc.to_builtins(scn), indent=2, sort_keys=True))
    return EXIT_OK


def cmd_netem(args) -> int:
    from netem.live import LiveNetem

    scn, _ = load_scenario(args)
    if args.print_config:
        return _print_config(scn)
    with live_session(args) as (bus, stop):
        netem = LiveNetem(scn, bus, Keys(scn.fleet.name), rtf=args.rtf, log=log,
                          ready_timeout_s=args.ready_timeout_s, lookahead_s=args.lookahead_ms * 1e-3,
                          wait_for=tuple(args.wait_for),
                          end_ns=s_to_ns(scn.clock.duration_s) if args.exit_at_end else None)
        log(f"netem: fleet {scn.fleet.name}, listening on {', '.join(zenoh_settings(args).listen)}")
        try:
            netem.run(stop)
        finally:
            netem.close()
        log(f"netem: stopped; {netem.channel.stats.frames} frames, "
            f"{netem.channel.stats.delivered} delivered, dropped {dict(netem.channel.stats.dropped)}")
    return EXIT_OK


def agent_scenario(args) -> tuple[sc.Scenario, sc.VehicleCfg]:
    """The scenario with the agent's vehicle: from the file, or added from the flags."""
    raw = sc.load_raw(args.scenario) if Path(args.scenario).is_file() else None
    if raw is None:
        raise InputError(f"scenario file {args.scenario!r} not found")
    given = {"model": args.model, "path": args.path, "path_offset_m": args.path_offset,
             "start_position_m": args.start, "gamma0": args.gamma0, "hears": args.hears}
    given = {k: list(v) if isinstance(v, tuple) else v for k, v in given.items() if v is not None}
    vehicles = raw.setdefault("vehicle", [])
    existing = [v for v in vehicles if isinstance(v, dict) and v.get("id") == args.id]
    external: tuple[str, ...] = ()
    if existing:
        existing[0].update(given)
    else:
        missing = [f"--{k}" for k in ("path", "start", "hears")
                   if {"path": "path", "start": "start_position_m", "hears": "hears"}[k] not in given]
        if missing:
            known = ", ".join(v.get("id", "?") for v in vehicles if isinstance(v, dict))
            raise InputError(f"vehicle {args.id!r} is not in {args.scenario} ({known}); to add it, "
                             f"give {' '.join(missing)}")
        vehicles.append({"id": args.id, **given})
        external = (args.id,)
    try:
        scn = sc.from_raw(raw, list(args.overrides), external_neighbours=external)
    except sc.ScenarioError as exc:
        raise InputError(f"{args.scenario}: {exc}") from None
    cfg = next(v for v in scn.vehicle if v.id == args.id)
    return scn, cfg


def cmd_agent(args) -> int:
    from agents.live import LiveAgent
    from agents.vehicle import Vehicle

    scn, cfg = agent_scenario(args)
    if args.print_config:
        return _print_config(scn)
    duration = args.duration_s if args.duration_s is not None else scn.clock.duration_s
    with live_session(args) as (bus, stop):
        agent = LiveAgent(Vehicle(cfg, scn), bus, Keys(scn.fleet.name), duration_ns=s_to_ns(duration),
                          heard_by=args.heard_by, log=log)
        try:
            res = agent.run(stop)
        finally:
            agent.close()
        why = {"duration": "reached the end of the run", "signal": "stopped by a signal"}.get(
            res.stopped_by, "stopped")
        log(f"{cfg.id}: {why} after {res.steps} steps, {res.late_steps} late "
            f"(worst lag {res.max_lag_s * 1e3:.1f} ms)")
    return EXIT_OK


def cmd_channel(args) -> int:
    from shoal import messages as m
    from shoal.pacing import fetch_clock

    for a in args.assignments:
        if "=" not in a or not a.strip().startswith("channel."):
            raise InputError(f"{a!r}: expected channel.<key>=<value>, e.g. channel.bernoulli.p=0.3")
    fleet = args.fleet or "fleet"
    if args.scenario:
        try:
            fleet = sc.load(args.scenario).fleet.name
        except sc.ScenarioError as exc:
            raise InputError(f"{args.scenario}: {exc}") from None
    keys = Keys(fleet)
    with live_session(args) as (bus, stop):
        answers: list[m.ChannelChange] = []
        got = threading.Event()

        def on_event(key: str, payload: bytes) -> None:
            try:
                ev = m.decode(payload, m.EventMessage)
            except m.DecodeError:
                return
            if isinstance(ev, m.ChannelChange) and ev.assignments == list(args.assignments):
                answers.append(ev)
                got.set()

        bus.subscribe(keys.events, on_event)
        clock = None
        deadline = time.monotonic() + args.timeout_s
        while clock is None and time.monotonic() < deadline and not stop.is_set():
            clock = fetch_clock(bus, keys.clock, 0.5)
        if clock is None:
            log(f"no netem of fleet {fleet!r} answered within {args.timeout_s:g} s")
            return 1
        bus.publish(keys.netem_control, m.encode(m.ChannelSet(
            t_ns=max(0, clock.now_ns()), assignments=list(args.assignments), requested_by="shoal channel")))
        if not got.wait(max(0.1, deadline - time.monotonic())):
            log("netem did not confirm the change in time")
            return 1
        ans = answers[0]
        if not ans.applied:
            raise InputError(f"netem refused the change: {ans.error}")
        print(f"applied at t = {ans.t_ns * 1e-9:.2f} s: {', '.join(ans.assignments)}")
    return EXIT_OK


def cmd_view(args) -> int:
    require_rerun("shoal view")
    from viz.live_view import LiveViewer, WebViewer, open_stream

    scn, _ = load_scenario(args)
    if args.print_config:
        return _print_config(scn)
    for port in (args.web_port, args.grpc_port):
        if not 1 <= port <= 65535:
            raise InputError(f"port {port} must be in 1..65535")
    if args.save and not args.save.endswith(".rrd"):
        raise InputError(f"--save {args.save!r}: the file must end in .rrd")
    web = None
    if not (args.save or args.viewer):
        web = WebViewer(args.web_port, args.grpc_port, args.bind)
        if not web.wait_ready():
            web.close()
            log(f"view: the Rerun web viewer did not come up on {args.bind}:{args.web_port} "
                "(port taken?); try --web-port/--grpc-port")
            return 1
        print(f"open {web.page_url}", flush=True)
    try:
        with live_session(args) as (bus, stop):
            stream = open_stream(args.save, args.viewer, web)
            viewer = LiveViewer(bus, Keys(scn.fleet.name), stream, scn, log=log)
            log(f"view: fleet {scn.fleet.name}" + (f" -> {args.save}" if args.save else ""))
            try:
                viewer.run(stop)
            finally:
                viewer.close()
            log(f"view: drew {viewer.drawn} messages, dropped {viewer.dropped} (behind), "
                f"{viewer.rejected} rejected (malformed)")
    finally:
        if web is not None:
            web.close()
    return EXIT_OK


def cmd_record(args) -> int:
    from fleet.runner import git_revision
    from shoal import __version__
    from viz.live import LiveRecorder
    from viz.mcap_io import McapRunWriter

    scn, text = load_scenario(args)
    if args.print_config:
        return _print_config(scn)
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fh = open(out, "wb")  # noqa: SIM115 - closed by the writer
    except OSError as exc:
        raise cannot_write(out, exc) from None
    with live_session(args) as (bus, stop):
        writer = McapRunWriter(fh, scenario_toml=text, scenario_resolved=sc.to_builtins(scn), metadata={
            "version": __version__, "git_revision": git_revision(), "seed": scn.seed,
            "fleet": scn.fleet.name, "law": scn.coordination.law, "tool": "shoal record"})
        rec = LiveRecorder(writer, bus, Keys(scn.fleet.name), flush_every_s=args.flush_every_s, log=log,
                           end_ns=s_to_ns(scn.clock.duration_s) if args.exit_at_end else None)
        log(f"record: fleet {scn.fleet.name} -> {out}")
        try:
            rec.run(stop)
        finally:
            rec.close()
            fh.close()
        log(f"record: finished {out} ({writer.messages} messages)")
    return EXIT_OK
