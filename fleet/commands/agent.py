"""``shoal agent``: one vehicle as its own process; or a new vehicle added to a running fleet."""

from __future__ import annotations

import argparse
import os
import re
from collections import Counter
from pathlib import Path

from agents.vehicle import VehicleStopped
from fleet.clocks.process import run_live
from fleet.common import (
    DEFAULT_NETEM,
    EXIT_CLOCK,
    EXIT_OK,
    EXIT_RUNTIME,
    InputError,
    add_scenario_args,
    add_zenoh_args,
    float_arg,
    live_session,
    log,
    print_config,
    warn_before_run,
)
from fleet.compose import compose
from shoal import scenario as sc
from shoal.clock import s_to_ns
from shoal.config import WORKING_AREA_M
from shoal.keys import check_vehicle_id


def vec3_arg(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(abs(v) <= WORKING_AREA_M for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r} is not three numbers X,Y,Z within the working area "
                                         f"(+-{WORKING_AREA_M:g} m)")
    return vals  # type: ignore[return-value]


def gamma_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not abs(value) <= 1e9:                  # as vehicle.gamma0 (nan fails too)
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number within +-1e9")
    return value


def ids_arg(text: str) -> list[str]:
    ids = [t.strip() for t in text.split(",") if t.strip()]
    for i in ids:
        try:
            check_vehicle_id(i)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return ids


BEATS_PER_S = 100          # a host's vehicles' heartbeats (Stats and announce) a second, in all
MAX_HOSTED = 5000          # ids one --ids may name (a typo like v0..v99999 is said, not run)


def id_range(text: str) -> list[str]:
    """``--ids``: ids separated by commas, each an id or a range ``v0..v49`` (the same stem,
    numbers from the first to the last; a first number written with leading zeros keeps
    its width: ``v00..v09``)."""
    out: list[str] = []
    for part in (t.strip() for t in text.split(",")):
        if not part:
            continue
        if ".." in part:
            first, _, last = part.partition("..")
            a, b = re.fullmatch(r"(.*?)(\d+)", first), re.fullmatch(r"(.*?)(\d+)", last)
            if a is None or b is None or a.group(1) != b.group(1):
                raise argparse.ArgumentTypeError(
                    f"{part!r}: a range is STEM<first>..STEM<last> with the same stem, e.g. v0..v49")
            lo, hi = int(a.group(2)), int(b.group(2))
            if hi < lo:
                raise argparse.ArgumentTypeError(f"{part!r}: the range ends before it starts")
            if hi - lo + 1 + len(out) > MAX_HOSTED:
                raise argparse.ArgumentTypeError(f"{part!r}: more than {MAX_HOSTED} ids in one process")
            width = len(a.group(2)) if a.group(2).startswith("0") else 0
            out.extend(f"{a.group(1)}{k:0{width}d}" for k in range(lo, hi + 1))
        else:
            out.append(part)
    for i in out:
        try:
            check_vehicle_id(i)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    twice = sorted(i for i, n in Counter(out).items() if n > 1)
    if twice:
        raise argparse.ArgumentTypeError(f"named more than once: {', '.join(twice)}")
    if not out:
        raise argparse.ArgumentTypeError("no ids given")
    return out


def register(sub) -> None:
    a = sub.add_parser(
        "agent", help="one vehicle as its own process; or add a new vehicle to a running fleet",
        description="Run vehicle ID of SCENARIO on the fleet clock served by netem (paced or lockstep: "
        "it follows the fleet). To add a vehicle that is not in the scenario, give it on the command "
        "line: --path, --start and --hears at least, e.g. `shoal agent -s scenarios/paper.toml --id auv4 "
        "--path helix --path-offset 0,0,5 --start 5,-25,10 --gamma0 60 --hears auv3 --heard-by auv3`. "
        "With --ids, one process hosts several of the scenario's vehicles (`--ids v0..v49`): each is "
        "still its own participant on the bus (its own keys, liveliness token, announce and Stats); "
        "one that stops (diverged, a plugin raised) stops alone, the others go on.",
    )
    a.add_argument("--scenario", "-s", required=True, metavar="SCENARIO",
                   help="the scenario TOML the fleet runs, e.g. scenarios/paper.toml (the same file, and "
                   "--set, as every other process)")
    who = a.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", help="vehicle id (1-8 of A-Za-z0-9_-)")
    who.add_argument("--ids", type=id_range, metavar="IDS",
                     help="host several of the scenario's vehicles in this process: ids and ranges "
                     "separated by commas, e.g. v0..v49 or auv1,auv3 (as a peer, one Zenoh session for "
                     "all: a peer session costs ~9 MB and links to every peer; as a client, --mode client "
                     "through a router, one session each, with its own certificate under --tls)")
    a.add_argument("--model", help="model preset of a new vehicle (default remus100)")
    a.add_argument("--path", help="path template of a new vehicle (a [paths] name of the scenario)")
    a.add_argument("--path-offset", type=vec3_arg, metavar="X,Y,Z", help="translation of the path [m]")
    a.add_argument("--start", type=vec3_arg, metavar="X,Y,Z", help="start position, NED [m]")
    a.add_argument("--gamma0", type=gamma_arg, help="initial coordination state")
    a.add_argument("--hears", type=ids_arg, metavar="ID,ID", help="ids this vehicle receives from")
    a.add_argument("--heard-by", type=ids_arg, default=[], metavar="ID,ID",
                   help="ids that should receive this vehicle (netem routes them; they accept it)")
    a.add_argument("--duration-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="stop at this simulated time (default clock.duration_s)")
    a.add_argument("--clock-timeout-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="give up (exit 1) if no fleet clock answers within S seconds (default: wait)")
    add_scenario_args(a)
    add_zenoh_args(a, listen=["tcp/127.0.0.1:0"], connect=[DEFAULT_NETEM])
    a.set_defaults(func=run)


def agent_scenario(args) -> tuple[sc.Scenario, sc.VehicleCfg]:
    """The scenario with the agent's vehicle: from the file, or added from the flags."""
    if not Path(args.scenario).is_file():
        raise InputError(f"scenario file {args.scenario!r} not found")
    try:
        raw = sc.load_raw(args.scenario)
    except sc.ScenarioError as exc:
        raise InputError(str(exc)) from None
    given = {"model": args.model, "path": args.path, "path_offset_m": args.path_offset,
             "start_position_m": args.start, "gamma0": args.gamma0, "hears": args.hears}
    given = {k: list(v) if isinstance(v, tuple) else v for k, v in given.items() if v is not None}
    vehicles = raw.setdefault("vehicle", [])
    existing = [v for v in vehicles if isinstance(v, dict) and v.get("id") == args.id]
    external: tuple[str, ...] = ()
    if existing:
        existing[0].update(given)
    else:
        flag_keys = {"path": "path", "start": "start_position_m", "hears": "hears"}
        missing = [f"--{k}" for k, key in flag_keys.items() if key not in given]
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
    return scn, next(v for v in scn.vehicle if v.id == args.id)


NEW_VEHICLE_FLAGS = ("model", "path", "path_offset", "start", "gamma0", "hears")


def hosted_scenario(args) -> tuple[sc.Scenario, list[str]]:
    """``--ids``: the scenario as the file says (with --set) and the ids, all in it."""
    given = [f"--{f.replace('_', '-')}" for f in NEW_VEHICLE_FLAGS if getattr(args, f) is not None]
    if args.heard_by:
        given.append("--heard-by")
    if given:
        raise InputError(f"{' '.join(given)} add one new vehicle: use them with --id, not --ids "
                         "(--ids hosts vehicles the scenario has)")
    if args.mode == "client" and args.listen and len(args.ids) > 1:
        raise InputError("--listen with --ids as a client: each hosted vehicle has a session of its own, and "
                         "a client needs no listener; leave --listen out")
    if len(args.ids) == 1:
        args._tls_id = args.ids[0]          # the one vehicle's certificate under --tls
    if args.tls and len(args.ids) > 1 and args.mode != "client":
        raise InputError("under --tls each hosted vehicle presents its own certificate, on a session of its "
                         "own: run the host as a client of its router (--mode client -e tls/HOST:PORT)")
    if not Path(args.scenario).is_file():
        raise InputError(f"scenario file {args.scenario!r} not found")
    try:
        scn = sc.load(args.scenario, list(args.overrides))
    except sc.ScenarioError as exc:
        raise InputError(f"{args.scenario}: {exc}") from None
    missing = [i for i in args.ids if i not in scn.ids()]
    if missing:
        have = scn.ids()
        shown = ", ".join(have[:8]) + (f", ... ({len(have)} in all)" if len(have) > 8 else "")
        raise InputError(f"--ids: {', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''} not in "
                         f"{args.scenario} ({shown}); a new vehicle is added with --id and its flags")
    return scn, list(args.ids)


def run(args) -> int:
    if args.ids is not None:
        return run_hosted(args)
    scn, cfg = agent_scenario(args)
    if args.print_config:
        return print_config(scn)
    warn_before_run(scn, [cfg.id])
    duration = args.duration_s if args.duration_s is not None else scn.clock.duration_s
    with live_session(args, fleet=scn.fleet.name) as (bus, stop):
        comp = compose(scn, bus, vehicles=[cfg.id], heard_by={cfg.id: args.heard_by},
                       end_ns=s_to_ns(duration))
        try:
            out = run_live(comp, bus, scn, stop, log, clock_timeout_s=args.clock_timeout_s,
                           secure=bool(args.tls), where=args.netem_where)
        except VehicleStopped as exc:      # said on the bus already; netem records it
            log(str(exc))
            return EXIT_RUNTIME
        finally:
            comp.close()
        node = comp.vehicles[0]
        why = {"end": "reached the end of the run", "signal": "stopped by a signal",
               "no clock": "found no fleet clock", "refused": "refused the fleet clock"}.get(
                   out.why, "stopped")
        log(f"{cfg.id}: {why} ({out.driver or 'no'} clock) after {node.vehicle.counters.steps} steps; "
            f"{node.frames_used_late} frames used after their arrival time")
    if out.clock_refused:
        return EXIT_CLOCK
    return EXIT_RUNTIME if out.why == "no clock" else EXIT_OK


def run_hosted(args) -> int:
    """Several vehicles in this process, each its own participant; the exit code says the worst."""
    scn, ids = hosted_scenario(args)
    if args.print_config:
        return print_config(scn)
    warn_before_run(scn, ids)
    duration = args.duration_s if args.duration_s is not None else scn.clock.duration_s
    name = f"host {ids[0]}..{ids[-1]}" if len(ids) > 2 else f"host {','.join(ids)}"
    # a client (through a router) gives each vehicle a session of its own, cheaply; peers share one
    own = args.mode == "client" and len(ids) > 1
    with live_session(args, fleet=scn.fleet.name, hosted=ids if own else ()) as (bus, stop):
        comp = compose(scn, bus, vehicles=ids, end_ns=s_to_ns(duration), contain=True)
        # each vehicle's Stats and announce every second is 2n messages a second of wall time for
        # everyone to take (the recorder writes them all): a host says them at most ~BEATS_PER_S
        # times a second in all (a 500-vehicle host: every 5 s each)
        for node in comp.vehicles:
            node.heartbeat_s = max(1.0, len(ids) / BEATS_PER_S)
        log(f"{name}: {len(ids)} vehicles in this process (pid {os.getpid()}), each its own participant"
            f"{', each on its own session' if own else ', on one session'}")
        try:
            out = run_live(comp, bus, scn, stop, log, clock_timeout_s=args.clock_timeout_s,
                           secure=bool(args.tls), where=args.netem_where)
        finally:
            comp.close()
        stopped = [n for n in comp.vehicles if n.stopped is not None]
        for node in stopped:
            log(f"{node.id}: stopped alone: {node.stopped}")
        why = {"end": "reached the end of the run", "signal": "stopped by a signal",
               "no clock": "found no fleet clock", "refused": "refused the fleet clock"}.get(
                   out.why, "stopped")
        steps = [n.vehicle.counters.steps for n in comp.vehicles]
        late = sum(n.frames_used_late for n in comp.vehicles)
        log(f"{name}: {why} ({out.driver or 'no'} clock): {len(ids) - len(stopped)} of {len(ids)} vehicles "
            f"ran, {min(steps)}-{max(steps)} steps each; {late} frames used after their arrival time")
    if out.clock_refused:
        return EXIT_CLOCK
    if out.why == "no clock" or stopped:
        return EXIT_RUNTIME
    return EXIT_OK
