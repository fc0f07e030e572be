"""What every command shares, written once: exit codes, argument types, scenario loading,
the Zenoh flags and the live session (signals, the bus), run metadata, output checks.

Each subcommand is a module of ``fleet.commands`` with its parser and its body.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from shoal import __version__
from shoal import messages as m
from shoal import scenario as sc
from shoal.config import MAX_TIME_S

NETEM_PORT = 7447
DEFAULT_NETEM = f"tcp/127.0.0.1:{NETEM_PORT}"

EXIT_OK, EXIT_RUNTIME, EXIT_INPUT = 0, 1, 2
# A run that did not do what it was asked says so in its exit code (docs/SECURITY.md):
EXIT_SHORT = 3      # the run ended short of its duration
EXIT_LOST = 4       # data lost and not recovered (gaps in a recording)
EXIT_WITHOUT = 5    # a lockstep run went on without a participant
EXIT_CLOCK = 6      # the fleet clock was refused (forged, implausible, answers that disagree)


class InputError(Exception):
    """Bad user input: reported in one line, exit code 2."""


def cannot_write(path, exc: OSError) -> InputError:
    """The error for an output that cannot be written; for a permission error, says who
    this process is (in a container the recorder runs as SHOAL_UID, default 1000)."""
    who = ""
    if isinstance(exc, PermissionError):
        who = (f" (this process runs as uid {os.getuid()}, gid {os.getgid()}: make the folder "
               "writable for it)")
    return InputError(f"cannot write {str(path)!r}: {exc.strerror}{who}")


class MissingExtra(Exception):
    """An optional package the command needs is not installed: reported in one line, exit 1."""


def have_rerun() -> bool:
    return importlib.util.find_spec("rerun") is not None


def require_rerun(command: str) -> None:
    if not have_rerun():
        raise MissingExtra(f"{command} draws with Rerun, and rerun-sdk is not installed here: "
                           "pip install 'shoal[view]' (in Docker, the view service's image has it)")


def have_foxglove() -> bool:
    """foxglove-sdk's server is importable (``foxglove`` alone may be another distribution's
    namespace, e.g. foxglove-client's)."""
    try:
        importlib.import_module("foxglove.websocket")
    except ImportError:
        return False
    return True


def require_foxglove(command: str) -> None:
    if not have_foxglove():
        raise MissingExtra(f"{command} serves Foxglove's WebSocket protocol with foxglove-sdk, which is not "
                           "installed here: pip install 'shoal[foxglove]'")


def one_line(text: str) -> str:
    """An error message as one printable line, whatever the user typed into it."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        self.exit(EXIT_INPUT, one_line(f"{self.prog}: error: {message} (see {self.prog} --help)") + "\n")


def float_arg(strictly_positive: bool, most: float = MAX_TIME_S):
    """argparse type: a finite number > 0 (or >= 0), at most ``most`` (default: the
    longest time a run can hold, ``shoal.config.MAX_TIME_S``)."""
    bound = "> 0" if strictly_positive else ">= 0"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or value < 0 or (strictly_positive and value == 0) or value > most:
            raise argparse.ArgumentTypeError(f"{text!r} must be a finite number {bound} and at most {most:g}")
        return value

    return parse


def int_arg(lo: int, hi: int, what: str):
    """An argparse type: a whole number from ``lo`` to ``hi`` (``what`` names it in the error)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = lo - 1
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} must be {what}, a whole number from {lo} to {hi}")
        return value

    return parse


# --cache N: more than this many puts kept per key is memory, not recovery (a nav at 10 Hz
# in 100 000: almost three hours)
MAX_RECOVERY = 100_000
# the default: off. 256 (a nav at 10 Hz: 25.6 s of the run, 1.3 s of wall time at rtf 20)
# recovers a recorder's dropped link whole (docs/SECURITY.md R1), but across a router restart
# or a vehicle's reconnection it recovered some runs and not others (a race, F7), it costs
# ~640 B a cached put (~0.3 MB a vehicle), and a paced fleet freezing on netem's progress a few
# seconds after a reconnection (seen once in CI before it, not explained) came in 2 of 6 such
# runs with it: opt-in until that is understood
SUGGESTED_RECOVERY = 256
DEFAULT_RECOVERY = 0


def seed_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 2^63)")
    return value


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario value before validation, e.g. --set coordination.law=stamped, "
        "--set channel.bernoulli.p=0.2, --set vehicle.auv2.gamma0=70 (repeatable)",
    )
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved scenario as JSON and exit")


def load_scenario(args, *, plugins: bool = True) -> tuple[sc.Scenario, str]:
    """The scenario a command was given (after ``--set``, ``--duration-s``, ``--seed``), or
    ``InputError``. ``plugins`` False: a role that runs no vehicle (netem, the recorder, the
    viewer...) does not build the vehicles' plugins, so it needs none of them installed."""
    path = Path(args.scenario)
    if not path.is_file():
        raise InputError(f"scenario file {str(path)!r} not found")
    overrides = list(args.overrides)
    if getattr(args, "duration_s", None) is not None:
        overrides.append(f"clock.duration_s={args.duration_s!r}")
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    try:
        scn = sc.load(path, overrides, plugins=plugins)
    except sc.ScenarioError as exc:
        raise InputError(f"{path}: {exc}") from None
    return scn, path.read_text(encoding="utf-8")


def warn_before_run(scn: sc.Scenario, ids=None) -> None:
    """Say on stderr, before a run, what its vehicles (those of ``ids``) cannot do
    (``sc.current_warnings``)."""
    for text in sc.current_warnings(scn, ids):
        print(f"warning: {text}", file=sys.stderr, flush=True)




def port_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port {value} must be in 1..65535")
    return value


def rtf_arg(text: str) -> float | None:
    """``--rtf``: a real-time factor in the paced clock's range, or ``max`` (lockstep: as
    fast as the slowest process; returned as None)."""
    if text.strip().lower() == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither a number nor 'max'") from None
    if not (m.RTF_MIN <= value <= m.RTF_MAX):
        raise argparse.ArgumentTypeError(
            f"{text!r} must be from {m.RTF_MIN:g} to {m.RTF_MAX:g} (simulated seconds per wall second), "
            "or 'max' for lockstep")
    return value


def rtf_text(rtf: float | None) -> str:
    return "max" if rtf is None else f"{rtf:g}"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def git_revision() -> str:
    """The source's git revision; in an image (no .git), the one it was built from."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True,
            cwd=Path(__file__).resolve().parent, timeout=5, check=False,
        )
        if out.stdout.strip():
            return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return os.environ.get("SHOAL_GIT_REVISION") or "unknown"


def open_recording(out, scn: sc.Scenario, scenario_toml: str, tool: str, **extra):
    """An MCAP writer of the shoal layout, with the run's metadata (written once for all)."""
    from viz.mcap_io import McapRunWriter

    return McapRunWriter(out, scenario_toml=scenario_toml, scenario_resolved=sc.to_builtins(scn), metadata={
        "version": __version__, "git_revision": git_revision(), "seed": scn.seed,
        "fleet": scn.fleet.name, "law": scn.coordination.law, "tool": tool, **extra})


UNPRIVILEGED = (1000, 1000)     # the image's own user (Dockerfile: useradd --uid 1000 shoal)


def become_folder_owner(folder: Path, files=(), log=None) -> None:
    """Started as root (``--as-folder-owner``, a container): give ``files`` (open file
    objects) to the owner of ``folder`` and go on as that user, or as the image's
    unprivileged user when root owns the folder (the open files stay writable).

    So ``docker compose up`` writes ``./runs/RUN.mcap`` as whoever owns ``./runs``: root on a
    fresh clone made by root, the user otherwise, and no process keeps root."""
    if os.geteuid() != 0:
        return
    st = folder.stat()
    for fh in files:
        os.fchown(fh.fileno(), st.st_uid, st.st_gid)
    uid, gid = (st.st_uid, st.st_gid) if st.st_uid != 0 else UNPRIVILEGED
    os.setgroups([])
    os.setgid(gid)
    os.setuid(uid)
    if log:
        log(f"{', '.join(str(Path(f.name)) for f in files) or str(folder)}: owned by uid {st.st_uid} "
            f"(the owner of {folder}); running as uid {uid}, gid {gid}")


def give_to_folder_owner(folder: Path, paths) -> None:
    """Started as root: give files already written to the owner of ``folder``."""
    if os.geteuid() != 0:
        return
    st = folder.stat()
    for path in paths:
        os.chown(path, st.st_uid, st.st_gid)


def writable_file(path: Path):
    """Create ``path`` (and its folder) for writing, or an ``InputError`` that says why not."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return open(path, "wb")  # noqa: SIM115 - the caller closes it
    except OSError as exc:
        raise cannot_write(path, exc) from None


# -- the live commands ------------------------------------------------------------------

def add_zenoh_args(p: argparse.ArgumentParser, *, listen: list[str], connect: list[str],
                   tls_id: str | None = None, modes=("peer", "client")) -> None:
    """``tls_id``: the certificate this process presents with ``--tls`` (None: its ``--id``)."""
    g = p.add_argument_group("zenoh (as in zenoh-python's examples)")
    g.add_argument("--mode", "-m", default=modes[0], choices=modes,
                   help=f"session mode (default {modes[0]}; 'client' through a router: shoal router)")
    g.add_argument("--connect", "-e", action="append", metavar="ENDPOINT",
                   help=f"endpoint to connect to (repeatable; default {', '.join(connect) or 'none'})")
    g.add_argument("--listen", "-l", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {', '.join(listen)})")
    g.add_argument("--config", "-c", metavar="FILE", help="a zenoh JSON5 config file to start from")
    g.add_argument("--tls", metavar="DIR",
                   help="the fleet's certificate folder (shoal certs): connect and listen only over TLS "
                   f"with mutual authentication, presenting {tls_id or 'the --id'}'s certificate; "
                   "endpoints are then tls/<host>:<port>")
    g.add_argument("--cache", type=int_arg(0, MAX_RECOVERY, "a number of messages"),
                   default=DEFAULT_RECOVERY, metavar="N",
                   help="keep each key's last N messages for a subscriber that missed them (Zenoh's "
                   "advanced publisher); the recorder asks for what it missed, so a session that "
                   f"dropped and came back within its lease loses nothing (e.g. {SUGGESTED_RECOVERY}; "
                   f"default {DEFAULT_RECOVERY}: off, every loss a recorded gap; give every process of "
                   "a fleet the same)")
    p.set_defaults(_listen_default=listen, _connect_default=connect, _tls_id=tls_id)


def netem_connect(args, fleet: str | None) -> tuple[list[str], str]:
    """Where a follower connects, and how that was chosen (said in its log and in its
    "waiting for the fleet clock" line): ``--connect`` as given; else the netem of ``fleet``
    running on this machine, from its runtime file (``fleet.runtime``); else the default.
    Two of them running: an ``InputError`` that lists both (say which with ``--connect``)."""
    from fleet import runtime

    if args.connect:
        return list(args.connect), f"at {', '.join(args.connect)} (--connect)"
    default = list(args._connect_default)
    if default != [DEFAULT_NETEM] or fleet is None:
        return default, f"at {', '.join(default)}"
    found = runtime.running(fleet)
    if len(found) > 1:
        each = "; ".join(f"pid {e.pid} on {', '.join(e.endpoints)} ({e.scenario})" for e in found)
        raise InputError(f"{len(found)} fleets named {fleet!r} run on this machine ({each}): say which with "
                         "--connect ENDPOINT")
    if found:
        e = found[0]
        return list(e.endpoints), (f"at {', '.join(e.endpoints)} (the netem of fleet {fleet!r} running here, "
                                   f"pid {e.pid}: {e.path})")
    return default, (f"at {DEFAULT_NETEM} (no netem of fleet {fleet!r} runs on this machine: none in "
                     f"{runtime.runtime_dir()}; start one with `shoal up`, or give --connect ENDPOINT)")


def zenoh_settings(args, access_control: dict | None = None, connect: list[str] | None = None):
    """``connect``: the endpoints ``netem_connect`` chose (default: ``--connect`` or the default)."""
    from fleet.secure import CertError, TlsFiles
    from shoal.zbus import ZenohSettings

    tls = None
    listen = args.listen or ([] if args.mode == "client" else list(args._listen_default))
    connect = list(connect) if connect is not None else args.connect or list(args._connect_default)
    if getattr(args, "tls", None):
        try:
            tls = TlsFiles.in_dir(args.tls, args._tls_id or args.id).zenoh_settings()
        except CertError as exc:
            raise InputError(str(exc)) from None
        # the defaults, over TLS (endpoints the user gave are taken as given, and checked)
        if not args.listen:
            listen = [ep.replace("tcp/", "tls/", 1) for ep in listen]
        if not args.connect:
            connect = [ep.replace("tcp/", "tls/", 1) for ep in connect]
    return ZenohSettings(mode=args.mode, connect=connect, listen=listen, config_file=args.config, tls=tls,
                         access_control=access_control, recovery=getattr(args, "cache", 0))


def _open_bus(settings):
    from shoal.zbus import BusConfigError, ZenohBus

    try:
        return ZenohBus(settings)
    except BusConfigError as exc:
        if "Address already in use" in str(exc):
            raise InputError(f"cannot listen on {', '.join(settings.listen)}: the port is taken (another "
                             "fleet's netem, or a router?); choose another with --listen "
                             "tcp/127.0.0.1:PORT (`shoal up` takes a free one by itself)") from None
        if settings.mode == "client" or settings.tls:
            raise InputError(f"{exc} (is the router there, and does it take this fleet's certificates? "
                             "a client needs its router up first)") from None
        raise InputError(str(exc)) from None


@contextlib.contextmanager
def live_session(args, access_control: dict | None = None, fleet: str | None = None, hosted=()):
    """Open the bus (counting and waking: ``shoal.bus.TrackedBus``), turn SIGINT/SIGTERM
    into a stop event, close everything on exit (Zenoh's threads would otherwise keep
    the process alive). ``fleet``: a follower's fleet, to find its netem on this machine
    when no ``--connect`` is given (``netem_connect``). ``hosted``: the vehicle ids of a host
    in client mode, each given its own session (``shoal.bus.RoutedBus``)."""
    from shoal.bus import TrackedBus

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    connect, args.netem_where = netem_connect(args, fleet)
    if "running here" in args.netem_where:
        log(f"netem {args.netem_where}")
    if hosted:
        # one client session a vehicle (each its own certificate under --tls): ~0.3 MB each
        # through a router, where a peer session costs ~9 MB and a link to every peer
        from shoal.bus import RoutedBus

        buses: dict = {}
        try:
            for vid in hosted:
                buses[vid] = _open_bus(zenoh_settings(
                    argparse.Namespace(**{**vars(args), "_tls_id": vid}), access_control, connect))
        except InputError:
            for b in buses.values():
                b.close()
            raise
        bus = TrackedBus(RoutedBus(buses, buses[hosted[0]], fleet))
    else:
        bus = TrackedBus(_open_bus(zenoh_settings(args, access_control, connect)))
    stop_wakes = threading.Thread(target=lambda: (stop.wait(), bus.wake.set()), daemon=True)
    stop_wakes.start()
    try:
        yield bus, stop
    finally:
        bus.close()


def print_config(scn: sc.Scenario) -> int:
    import json

    print(json.dumps(sc.to_builtins(scn), indent=2, sort_keys=True))
    return EXIT_OK
