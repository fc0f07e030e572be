"""The ``shoal`` command line.

    shoal up SCENARIO [--rtf X] [--duration-s S] [--out RUN.mcap]      the live fleet
    shoal netem | agent | record ...                                  one live role
    shoal channel set channel.KEY=VALUE...                            reconfigure netem
    shoal sim SCENARIO [--out RUN.mcap] [--duration-s S] [--seed N] [--set k=v]...
    shoal analyze RUN.mcap [--json] [--plots DIR] [--after-s S]
    shoal recover BROKEN.mcap -o FIXED.mcap

Exit codes: 0 success, 1 runtime failure, 2 bad input (one line on stderr that
says what was wrong; no traceback).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from fleet.common import (
    EXIT_INPUT,
    EXIT_OK,
    EXIT_RUNTIME,
    InputError,
    MissingExtra,
    Parser,
    add_scenario_args,
    cannot_write,
    float_arg,
    load_scenario,
    require_rerun,
    seed_arg,
)
from shoal import __version__
from shoal import scenario as sc


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="shoal",
        description="Coordinated path following for fleets of AUVs over an unreliable acoustic "
        "channel: a live fleet of OS processes over Zenoh (`shoal up`), a deterministic "
        "in-process simulation (`shoal sim`), MCAP recordings and their analysis.",
    )
    parser.add_argument("--version", action="version", version=f"shoal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    p = sub.add_parser(
        "sim", help="run a scenario in one process, deterministically, and record it to MCAP",
        description="Run SCENARIO in one process on a discrete clock (bit-for-bit reproducible: "
        "the same scenario and seed give the same recording), record every message to MCAP, and "
        "print a summary. Analyse the recording with `shoal analyze`.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML, e.g. scenarios/paper.toml")
    p.add_argument("--out", "-o", metavar="RUN.mcap",
                   help="recording to write (default: runs/<scenario name>.mcap)")
    p.add_argument("--duration-s", type=float_arg(strictly_positive=True), metavar="S",
                   help="simulated seconds (overrides clock.duration_s)")
    p.add_argument("--seed", type=seed_arg, metavar="N", help="random seed (overrides seed)")
    p.add_argument("--no-record", action="store_true", help="run without writing a recording")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_scenario_args(p)

    a = sub.add_parser(
        "analyze", help="metrics and the paper's figures from a recording",
        description="Read RUN.mcap (from `shoal sim`; truncated files are read as far as they "
        "go) and report coordination errors with settle times, fleet speed, path errors and "
        "channel statistics; optionally write the paper's figures as PNG.",
    )
    a.add_argument("recording", metavar="RUN.mcap")
    a.add_argument("--json", action="store_true", help="print the full report as JSON")
    a.add_argument("--quiet", "-q", action="store_true",
                   help="print no report (with --plots: just the files)")
    a.add_argument("--plots", metavar="DIR", help="write fig1/fig2/fig3 PNGs into DIR")
    a.add_argument("--after-s", type=float_arg(strictly_positive=False), default=300.0, metavar="S",
                   help="path errors are reported as maxima over t >= S (default 300)")

    rp = sub.add_parser(
        "replay", help="a recording through the Rerun bridge, saved as an .rrd file",
        description="Feed RUN.mcap (from `shoal sim` or `shoal record`) through the same bridge the "
        "live viewer uses and save it as RUN.rrd: 3-D trajectories, paths, targets, delivered and "
        "dropped frames, coordination errors, path errors, speeds, delivery ratio, on the sim_time "
        "timeline. Open it with the Rerun viewer (`rerun RUN.rrd`).",
    )
    rp.add_argument("recording", metavar="RUN.mcap")
    out = rp.add_mutually_exclusive_group(required=True)
    out.add_argument("--save", metavar="RUN.rrd", help="write a Rerun file")
    out.add_argument("--web-port", type=int, metavar="PORT",
                     help="serve it in the Rerun web viewer on 127.0.0.1:PORT until Ctrl-C")
    rp.add_argument("--grpc-port", type=int, default=9876, metavar="PORT",
                    help="the web viewer's data port (default 9876)")
    rp.set_defaults(func=cmd_replay)

    rc = sub.add_parser(
        "recover", help="rewrite a recording cut short (killed recorder) as a finished MCAP file",
        description="Read BROKEN.mcap as far as it goes and write everything in it (schemas, channels, "
        "messages, attachments, metadata) to a finished, indexed file.",
    )
    rc.add_argument("recording", metavar="BROKEN.mcap")
    rc.add_argument("--out", "-o", required=True, metavar="FIXED.mcap")
    rc.set_defaults(func=cmd_recover)

    from fleet import live

    live.register(sub)
    return parser


def cmd_sim(args) -> int:
    from fleet.progress import ProgressBar
    from fleet.runner import run

    scn, text = load_scenario(args)
    if args.print_config:
        print(json.dumps(sc.to_builtins(scn), indent=2, sort_keys=True))
        return EXIT_OK
    out = None
    if not args.no_record:
        out = Path(args.out) if args.out else Path("runs") / f"{Path(args.scenario).stem}.mcap"
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.touch()
        except OSError as exc:
            raise cannot_write(out, exc) from None
    progress = None if args.quiet else ProgressBar(f"sim {scn.fleet.name}")
    res = run(scn, out, scenario_toml=text, progress=progress)
    summary = {
        "recording": str(out) if out else None,
        "simulated_s": round(res.sim_s, 3),
        "wall_s": round(res.wall_s, 3),
        "speedup_vs_real_time": round(res.speedup, 1),
        "us_per_vehicle_step": round(res.us_per_vehicle_step, 1),
        "final_coordination_error": round(res.final_coordination_error, 5),
        "fleet_speed_last_fifth": round(res.mean_gamma_dot_last_fifth, 5),
        "v_L": res.v_L,
        "frames_sent": res.frames_sent,
        "delivered": res.delivered,
        "fates": res.fates,
        "in_flight": res.in_flight,
        "delivery_ratio": round(res.delivery_ratio, 4),
        "messages_recorded": res.messages if out else 0,
        "rejected": res.rejected,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return EXIT_OK
    rows = [
        ("simulated", f"{res.sim_s:.1f} s in {res.wall_s:.2f} s wall ({res.speedup:.0f}x real time, "
                      f"{res.us_per_vehicle_step:.0f} us per vehicle-step)"),
        ("final coordination error", f"{res.final_coordination_error:.5f}  (max - min gamma)"),
        ("fleet speed", f"{res.mean_gamma_dot_last_fifth:.5f}  vs v_L {res.v_L}  "
                        f"(mean gamma-dot, last fifth; ratio "
                        f"{res.mean_gamma_dot_last_fifth / res.v_L:.4f})"),
        ("delivery ratio", f"{res.delivery_ratio:.4f}  ({res.delivered} of {res.fates} fates; "
                           f"{res.frames_sent} frames sent"
                           + (f"; {res.in_flight} still in flight at the end)" if res.in_flight else ")")),
    ]
    if out:
        rows.append(("recording", f"{out}  ({res.messages} messages, "
                                  f"{out.stat().st_size / 1e6:.2f} MB)"))
    if res.rejected:
        rows.append(("rejected inputs", ", ".join(f"{k} {v}" for k, v in res.rejected.items())))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    if out:
        print(f"\nnext: shoal analyze {out} --plots {out.with_suffix('')}-plots")
    return EXIT_OK


def cmd_analyze(args) -> int:
    from viz.analysis import analyze, format_report
    from viz.mcap_io import read_recording

    path = Path(args.recording)
    if not path.is_file():
        raise InputError(f"recording {str(path)!r} not found")
    try:
        rec = read_recording(path)
        an = analyze(rec, after_s=args.after_s)
    except (ValueError, sc.ScenarioError) as exc:
        raise InputError(f"{path}: {exc}") from None
    if args.json:
        print(json.dumps(an.report, indent=2))
    elif not args.quiet:
        print(format_report(an.report))
    if args.plots:
        from viz.plots import write_figures

        files = write_figures(an, args.plots)
        print(("" if args.quiet else "\n") + "figures: " + ", ".join(str(f) for f in files),
              file=sys.stderr if args.json else sys.stdout)
    return EXIT_OK


def cmd_replay(args) -> int:
    require_rerun("shoal replay")
    from viz.mcap_io import read_recording
    from viz.rerun_bridge import replay_to_rrd

    src = Path(args.recording)
    if not src.is_file():
        raise InputError(f"recording {str(src)!r} not found")
    if args.save and not args.save.endswith(".rrd"):
        raise InputError(f"--save {args.save!r}: the file must end in .rrd")
    for port in (args.web_port, args.grpc_port):
        if port is not None and not 1 <= port <= 65535:
            raise InputError(f"port {port} must be in 1..65535")
    try:
        rec = read_recording(src)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    cut = " (the recording was cut short)" if rec.truncated else ""
    if args.save:
        dst = Path(args.save)
        dst.parent.mkdir(parents=True, exist_ok=True)
        rows = replay_to_rrd(rec, str(dst))
        print(f"{dst}: {sum(rows.values())} rows on {len(rows)} entities from {src}{cut}")
        return EXIT_OK
    import threading

    from viz.live_view import WebViewer

    web = WebViewer(args.web_port, args.grpc_port)
    try:
        if not web.wait_ready():
            print(f"shoal replay: the web viewer did not come up on port {args.web_port}", file=sys.stderr)
            return 1
        rows = replay_to_rrd(rec, None, connect=web.grpc_url)
        print(f"{sum(rows.values())} rows from {src}{cut}; open {web.page_url} (Ctrl-C to stop)", flush=True)
        stop = threading.Event()
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        stop.wait()
    finally:
        web.close()
    return EXIT_OK


def cmd_recover(args) -> int:
    from viz.mcap_io import recover

    src, dst = Path(args.recording), Path(args.out)
    if not src.is_file():
        raise InputError(f"recording {str(src)!r} not found")
    if src.resolve() == dst.resolve():
        raise InputError("--out must be another file than the recording")
    try:
        n, truncated = recover(src, dst)
    except (OSError, ValueError) as exc:
        raise InputError(f"{src}: {exc}") from None
    print(f"recovered {n} messages from {src}{' (it was cut short)' if truncated else ''} into {dst}")
    return EXIT_OK


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_INPUT
    # SIGTERM ends a run like Ctrl-C: the runner's finally closes the recording.
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        func = {"sim": cmd_sim, "analyze": cmd_analyze}.get(args.command) or args.func
        return func(args)
    except InputError as exc:
        print(f"shoal {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except MissingExtra as exc:
        print(f"shoal {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        print(f"shoal {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
