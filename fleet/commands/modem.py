"""``shoal modem``: one vehicle's virtual WHOI Micromodem on a running fleet.

The user's modem stack talks to it over TCP (and UDP) as it would to the hardware, in the
Micromodem's NMEA sentences (docs/MODEM.md); on the fleet it is that vehicle (liveliness,
announce, nav), its frames go through netem with their fates, and the frames netem
delivers to it come out as the modem reports them, at their arrival times.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fleet.clocks.live import ClockRefused, Outcome, await_clock
from fleet.clocks.paced import PacedDriver
from fleet.commands.agent import gamma_arg, ids_arg, vec3_arg
from fleet.common import (
    DEFAULT_NETEM,
    EXIT_CLOCK,
    EXIT_OK,
    EXIT_RUNTIME,
    InputError,
    add_scenario_args,
    add_zenoh_args,
    float_arg,
    int_arg,
    live_session,
    log,
    print_config,
)
from fleet.compose import ModemPlan, compose
from shoal import scenario as sc
from shoal.clock import s_to_ns
from shoal.keys import check_vehicle_id
from shoal.pacing import PacedClock
from shoal.paths import build_path
from umodem import micromodem as mm
from umodem.node import ModemSpec, default_address
from umodem.server import MAX_CLIENTS, NmeaServer


def port_or_any(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port {value} must be in 0..65535 (0: any free port)")
    return value


def address_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an address (0..127)") from None
    if not 0 <= value <= 127:
        raise argparse.ArgumentTypeError(f"address {value} must be in 0..127")
    return value


def addresses_arg(text: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        vid, sep, num = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"{item!r} is not ID=N")
        try:
            check_vehicle_id(vid.strip())
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        out[vid.strip()] = address_arg(num.strip())
    return out


def rate_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value not in mm.RATES:
        raise argparse.ArgumentTypeError(f"{text!r} is not a Micromodem rate (0..6)")
    return value


clients_arg = int_arg(1, 10000, "a number of clients")


def id_arg(text: str) -> str:
    try:
        return check_vehicle_id(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub) -> None:
    a = sub.add_parser(
        "modem", help="a vehicle's virtual WHOI Micromodem: your modem stack talks NMEA to it on TCP/UDP",
        description="Run vehicle ID's acoustic modem on the fleet as a virtual WHOI Micromodem: your own "
        "modem stack (pyacomms, Goby, ros_acomms...) connects to its NMEA port as to the hardware "
        "($CCCFG, $CCCYC, $CCTXD...; docs/MODEM.md lists every sentence), the frames it sends go "
        "through netem with their fates, and the frames netem delivers to ID come back as $CARXD and "
        "$CACST at their arrival times on the fleet clock. On the fleet the modem is vehicle ID "
        "(liveliness, announce, nav). The fleet must run a paced clock (netem --rtf X). E.g. "
        "`shoal modem -s scenarios/paper.toml --id auv4 --path helix --path-offset 0,0,5 "
        "--gamma0 60 --hears auv3 --heard-by auv3 --port 4001`.",
    )
    a.add_argument("--scenario", "-s", required=True, metavar="SCENARIO",
                   help="the fleet's scenario (its channel's modem sets the rate; its paths the position)")
    a.add_argument("--id", required=True, type=id_arg,
                   help="the vehicle whose modem this is: one of the scenario's (its path, gamma0 and "
                   "hears are used) or a new one (give --hears, and --path or --position nmea)")
    a.add_argument("--port", type=port_or_any, default=0, metavar="P",
                   help="TCP port of the NMEA interface (default 0: any free port; the port is logged)")
    a.add_argument("--udp-port", type=port_or_any, metavar="Q",
                   help="also serve NMEA over UDP on this port, as ros_acomms' UDP connection talks "
                   "(answers go to the sender's address and port; 0: any free port); default: no UDP")
    a.add_argument("--bind", default="127.0.0.1", metavar="HOST",
                   help="address the NMEA ports bind to (default 127.0.0.1: this machine only)")
    a.add_argument("--address", type=address_arg, metavar="N",
                   help="this modem's Micromodem address, its SRC, 0..127 (default: the number the id "
                   "ends with, auv4 -> 4)")
    a.add_argument("--addresses", type=addresses_arg, default={}, metavar="ID=N,...",
                   help="other vehicles' addresses, as $CARXD and $CACST report senders (default: the "
                   "number each id ends with; a sender with neither is reported as 0 and counted)")
    a.add_argument("--position", choices=("path", "nmea"), default="path",
                   help="where the vehicle is, for its nav: 'path' (default) follows its path at the "
                   "fleet speed from --gamma0; 'nmea': the positions your stack sends as $PSHLN,x,y,z "
                   "(NED metres) on the same port")
    a.add_argument("--path", help="path of a new vehicle (a [paths] name of the scenario)")
    a.add_argument("--path-offset", type=vec3_arg, metavar="X,Y,Z", help="translation of the path [m]")
    a.add_argument("--gamma0", type=gamma_arg, help="the path parameter at the start (default: the "
                   "scenario vehicle's, else 0)")
    a.add_argument("--start", type=vec3_arg, metavar="X,Y,Z",
                   help="--position nmea: where the vehicle is until the first $PSHLN (default: its path "
                   "point at --gamma0, or the scenario vehicle's start)")
    a.add_argument("--hears", type=ids_arg, metavar="ID,ID", help="ids this modem receives from")
    a.add_argument("--heard-by", type=ids_arg, default=[], metavar="ID,ID",
                   help="ids that should receive this modem (netem routes them; they accept it)")
    a.add_argument("--rate", type=rate_arg, metavar="R",
                   help="the Micromodem rate, when the scenario's modem is not a Micromodem preset "
                   "(default 1); with micromodem-fsk / -psk1 / -psk5 the rate is 0 / 1 / 5 and "
                   "$CCCYC asking another gets $CAERR")
    a.add_argument("--max-clients", type=clients_arg, default=MAX_CLIENTS, metavar="N",
                   help=f"clients served at once, TCP and UDP (default {MAX_CLIENTS}); one more is "
                   "answered $CAERR and disconnected")
    a.add_argument("--duration-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="stop at this simulated time (default clock.duration_s)")
    a.add_argument("--clock-timeout-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="give up (exit 1) if no fleet clock answers within S seconds (default: wait)")
    add_scenario_args(a)
    add_zenoh_args(a, listen=["tcp/127.0.0.1:0"], connect=[DEFAULT_NETEM])
    a.set_defaults(func=run)


def modem_spec(args) -> tuple[sc.Scenario, ModemSpec]:
    """The scenario and the modem's spec: from the scenario's vehicle, or from the flags."""
    if not Path(args.scenario).is_file():
        raise InputError(f"scenario file {args.scenario!r} not found")
    try:
        scn = sc.load(args.scenario, list(args.overrides), plugins=False)   # its host runs no shoal law
    except sc.ScenarioError as exc:
        raise InputError(f"{args.scenario}: {exc}") from None
    known = {v.id: v for v in scn.vehicle}
    mine = known.get(args.id)
    path_name = args.path or (mine.path if mine else None)
    if path_name is not None and path_name not in scn.paths:
        raise InputError(f"--path {path_name!r} is not a path of {args.scenario} "
                         f"({', '.join(sorted(scn.paths)) or 'none'})")
    hears = args.hears if args.hears is not None else (list(mine.hears) if mine else None)
    if hears is None:
        raise InputError(f"vehicle {args.id!r} is not in {args.scenario} ({', '.join(known)}): give --hears "
                         "(whom its modem receives from)")
    if args.id in hears:
        raise InputError("--hears: a modem cannot hear itself")
    offset = args.path_offset or (mine.path_offset_m if mine else (0.0, 0.0, 0.0))
    gamma0 = args.gamma0 if args.gamma0 is not None else (mine.gamma0 if mine else 0.0)
    path = build_path(scn.paths[path_name], offset) if path_name is not None else None
    if args.position == "path" and path is None:
        raise InputError(f"vehicle {args.id!r} is not in {args.scenario}: give --path (the modem follows it) "
                         "or --position nmea (your stack sends $PSHLN positions)")
    if args.start is not None:
        start = args.start
    elif path is not None:
        start = path.eval(gamma0)[0]
    elif mine is not None:
        start = mine.start_position_m
    else:
        raise InputError("--position nmea: give --start X,Y,Z (where the vehicle is until the first $PSHLN)")
    address = args.address if args.address is not None else default_address(args.id)
    if address is None:
        raise InputError(f"{args.id!r} does not end with a number: give --address N (its Micromodem SRC)")
    preset = scn.channel.modem.preset
    if preset in mm.PRESET_RATE:
        rate = mm.PRESET_RATE[preset]
        if args.rate is not None and args.rate != rate:
            raise InputError(f"--rate {args.rate}: the scenario's channel models {preset}, rate {rate}")
    else:
        rate = args.rate if args.rate is not None else 1
    spec = ModemSpec(id=args.id, address=address, rate=rate, hears=tuple(hears),
                     heard_by=tuple(args.heard_by), path=path if args.position == "path" else None,
                     gamma0=float(gamma0), start_m=tuple(float(x) for x in start),
                     addresses=dict(args.addresses))
    return scn, spec


def run(args) -> int:
    scn, spec = modem_spec(args)
    if args.print_config:
        return print_config(scn)
    duration = args.duration_s if args.duration_s is not None else scn.clock.duration_s
    try:
        server = NmeaServer(args.bind, args.port, args.udp_port, max_clients=args.max_clients)
    except OSError as exc:
        what = f"{args.bind}:{args.port}" + (f" / udp {args.udp_port}" if args.udp_port is not None else "")
        log(f"{spec.id}: cannot open the NMEA ports on {what}: {exc.strerror or exc}")
        return EXIT_RUNTIME
    host, port = server.tcp_address
    udp = f", udp {server.udp_address[0]}:{server.udp_address[1]}" if server.udp_address else ""
    rate = mm.RATES[spec.rate]
    log(f"{spec.id}: virtual Micromodem (SRC {spec.address}, rate {rate.number}: {rate.frames} x "
        f"{rate.frame_bytes} B; channel modem {scn.channel.modem.preset}) "
        f"listening on tcp {host}:{port}{udp}")
    try:
        with live_session(args, fleet=scn.fleet.name) as (bus, stop):
            plan = ModemPlan(spec, server.inbox, server.send)
            comp = compose(scn, bus, modem=plan, end_ns=s_to_ns(duration))
            try:
                out = _follow(comp, bus, stop, server, args.clock_timeout_s, bool(args.tls), args.netem_where)
            finally:
                server.close()
                comp.close()
    finally:
        server.close()
    node = comp.modem
    why = {"end": "reached the end of the run", "signal": "stopped by a signal",
           "no clock": "found no fleet clock"}.get(out.why, out.detail or "stopped")
    c = node.counters()
    log(f"{spec.id}: modem {why} after {c['steps']} steps; {c.get('frames_sent', 0)} frames sent, "
        f"{c.get('frames_received', 0)} received, {c.get('clients_total', 0)} clients; rejected "
        f"{sum(node.rejected().values())} inputs")
    if out.clock_refused:
        return EXIT_CLOCK
    return EXIT_OK if out.why in ("end", "signal") else EXIT_RUNTIME


def _follow(comp, bus, stop, server: NmeaServer, clock_timeout_s, secure: bool = False,
            where: str = "") -> Outcome:
    """The fleet's paced clock, then the NMEA server and the modem on it. A lockstep fleet is
    refused: the modem serves software on the wall clock, which a lockstep clock outruns."""
    try:
        info = await_clock(bus, comp.keys, comp.roles, stop, log, timeout_s=clock_timeout_s, secure=secure,
                           end_ns=comp.modem.end_ns, where=where)
    except ClockRefused as exc:
        log(str(exc))
        return Outcome(why="refused", detail=str(exc), clock_refused=True)
    if info is None:
        return Outcome(why="signal" if stop.is_set() else "no clock")
    if info.kind != "paced":
        msg = (f"{comp.modem.id}: the fleet runs a lockstep clock; a modem serves software that keeps "
               "wall-clock time: run the fleet paced (netem --rtf X)")
        log(msg)
        return Outcome(why="refused", detail=msg)
    comp.modem.clock_base_ns = info.epoch_wall_ns
    server.start()
    log(f"{comp.modem.id}: on the fleet clock (rtf {info.rtf:g}); serving NMEA")
    return PacedDriver(comp.roles, bus, comp.keys, PacedClock(info), log=log,
                       end_ns=comp.modem.end_ns).run(stop)
