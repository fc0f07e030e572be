"""Shared pieces of the command line: exit codes, argument types, scenario loading."""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
from pathlib import Path

from shoal import scenario as sc

EXIT_OK, EXIT_RUNTIME, EXIT_INPUT = 0, 1, 2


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


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def float_arg(strictly_positive: bool):
    """argparse type: a finite number > 0 (or >= 0)."""
    bound = "> 0" if strictly_positive else ">= 0"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or value < 0 or (strictly_positive and value == 0):
            raise argparse.ArgumentTypeError(f"{text!r} must be a finite number {bound}")
        return value

    return parse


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


def load_scenario(args) -> tuple[sc.Scenario, str]:
    path = Path(args.scenario)
    if not path.is_file():
        raise InputError(f"scenario file {str(path)!r} not found")
    overrides = list(args.overrides)
    if getattr(args, "duration_s", None) is not None:
        overrides.append(f"clock.duration_s={args.duration_s!r}")
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    try:
        scn = sc.load(path, overrides)
    except sc.ScenarioError as exc:
        raise InputError(f"{path}: {exc}") from None
    return scn, path.read_text(encoding="utf-8")


