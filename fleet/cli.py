"""The ``shoal`` command line (each subcommand: ``fleet.commands.<name>``).

    shoal up SCENARIO [--rtf X|max] [--duration-s S] [--out RUN.mcap]  the live fleet
    shoal netem | agent | record | view ...                           one live role
    shoal channel set channel.KEY=VALUE...                            reconfigure netem
    shoal sim SCENARIO [--out RUN.mcap] [--duration-s S] [--seed N] [--set k=v]...
    shoal analyze RUN.mcap [--json] [--plots DIR] [--after-s S]
    shoal recover BROKEN.mcap -o FIXED.mcap

Exit codes: 0 success, 1 runtime failure, 2 bad input (one line on stderr that
says what was wrong; no traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import signal
import sys

from fleet.commands import ALL
from fleet.common import EXIT_INPUT, EXIT_OK, EXIT_RUNTIME, InputError, MissingExtra, Parser, one_line
from shoal import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="shoal",
        description="Coordinated path following for fleets of AUVs over an unreliable acoustic "
        "channel: a live fleet of OS processes over Zenoh (`shoal up`), paced by the wall clock or "
        "in lockstep, a deterministic in-process simulation (`shoal sim`), MCAP recordings and "
        "their analysis.",
    )
    parser.add_argument("--version", action="version", version=f"shoal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in ALL:
        command.register(sub)
    return parser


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
    # `kill -USR1 <pid>` prints every thread's stack to stderr (a stuck process explains itself)
    with contextlib.suppress(OSError, ValueError, AttributeError):   # no real stderr (captured)
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        return args.func(args)
    except InputError as exc:
        print(one_line(f"shoal {args.command}: error: {exc}"), file=sys.stderr)
        return EXIT_INPUT
    except MissingExtra as exc:
        print(one_line(f"shoal {args.command}: error: {exc}"), file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        print(f"shoal {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
