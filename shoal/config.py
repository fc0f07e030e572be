"""The base of every configuration section: frozen typed structs, strict validation, and
errors that name the key.

``shoal.scenario`` and ``shoal.modems`` both build on this module, which imports neither:
it is what keeps them free of an import cycle (the modem used to be an untyped dict read
by the scenario, with the presets imported back inside a function).
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any

import msgspec

PosFloat = Annotated[float, msgspec.Meta(gt=0)]
NonNegFloat = Annotated[float, msgspec.Meta(ge=0)]
Fraction = Annotated[float, msgspec.Meta(ge=0, le=1)]

# Ranges that mean something physically and fit the types the numbers become. Times end
# up as int64 nanoseconds (9.2e9 s): a run, a delay or a period is at most MAX_TIME_S
# (~116 days), leaving room for sums; a step is at least a microsecond. Places are in the
# working area, every coordinate within WORKING_AREA_M of the origin (100 km: an
# acoustic fleet's whole theatre); rates, gains and forces within a few orders of
# magnitude of any small AUV's. Out of range is a one-line error naming the key.
MAX_TIME_S = 1e7
WORKING_AREA_M = 1e5
MAX_RATE = 1e6                 # per-second rates, gains, bit rates' and frequencies' headroom
MIN_STEP_S = 1e-6

def between(lo: float, hi: float):
    """A float in [lo, hi], as a type msgspec checks."""
    return Annotated[float, msgspec.Meta(ge=lo, le=hi)]


def up_to(hi: float):
    """A float in (0, hi], as a type msgspec checks."""
    return Annotated[float, msgspec.Meta(gt=0, le=hi)]


Seconds = Annotated[float, msgspec.Meta(gt=0, le=MAX_TIME_S)]
NonNegSeconds = Annotated[float, msgspec.Meta(ge=0, le=MAX_TIME_S)]
SignedSeconds = Annotated[float, msgspec.Meta(ge=-MAX_TIME_S, le=MAX_TIME_S)]
StepSeconds = Annotated[float, msgspec.Meta(ge=MIN_STEP_S, le=10.0)]
Coordinate = Annotated[float, msgspec.Meta(ge=-WORKING_AREA_M, le=WORKING_AREA_M)]
Distance = Annotated[float, msgspec.Meta(gt=0, le=10 * WORKING_AREA_M)]
Rate = Annotated[float, msgspec.Meta(gt=0, le=MAX_RATE)]
NonNegRate = Annotated[float, msgspec.Meta(ge=0, le=MAX_RATE)]
Gain = Annotated[float, msgspec.Meta(ge=1e-6, le=1e3)]                  # 1/s (a law divides by it)
Length = Annotated[float, msgspec.Meta(ge=1e-3, le=1e3)]                # m, a controller's scale
Angle = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]                 # radians
Point = tuple[Coordinate, Coordinate, Coordinate]


class ScenarioError(ValueError):
    """Bad scenario input. ``str(err)`` is one line: ``<key>: <problem>``."""

    def __init__(self, key: str, problem: str) -> None:
        key, problem = _printable(key), _printable(problem)
        super().__init__(f"{key}: {problem}" if key else problem)
        self.key, self.problem = key, problem


def _printable(text: str) -> str:
    """Keys and values come from users: escape what would break the one line (a newline,
    a NEL, a control character) instead of printing it (fleet.common.one_line does the same
    for every message the command line prints)."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


class Cfg(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A configuration section: unknown keys are errors, every field is typed."""


_MSGSPEC_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$")


def translate(exc: msgspec.ValidationError, prefix: str = "", rename=None) -> ScenarioError:
    """msgspec's validation message as ``ScenarioError(key, problem)``, the key dotted from
    ``prefix``. ``rename(path) -> key`` may map msgspec's path to the key the user wrote."""
    m = _MSGSPEC_AT.match(str(exc))
    msg, path = (m["msg"], m["path"] or "") if m else (str(exc), "")
    path = path.lstrip(".")
    unknown = re.match(r"Object contains unknown field `(.+)`", msg)
    missing = re.match(r"Object missing required field `(.+)`", msg)
    if unknown or missing:
        path = ".".join(p for p in (path, (unknown or missing)[1]) if p)
    key = rename(path) if rename else ".".join(p for p in (prefix, path) if p)
    if unknown:
        return ScenarioError(key, "unknown key")
    if missing:
        return ScenarioError(key, "required key is missing")
    msg = (
        msg.replace("Expected `float`", "expected a number")
        .replace("Expected `int`", "expected an integer")
        .replace("Expected `str`", "expected a string")
        .replace("Expected `array`", "expected an array")
        .replace("Expected `object`", "expected a table")
        .replace("Invalid enum value", "invalid value")
    )
    return ScenarioError(key, msg[0].lower() + msg[1:] if msg else "invalid")


def check_finite(obj: Any, key: str) -> None:
    """Every float of a section is finite (msgspec accepts nan and inf for ``float``)."""
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ScenarioError(key, "must be finite (not nan or inf)")
    elif isinstance(obj, msgspec.Struct):
        for name in obj.__struct_fields__:
            check_finite(getattr(obj, name), f"{key}.{name}" if key else name)
    elif isinstance(obj, list | tuple):
        for i, x in enumerate(obj):
            check_finite(x, f"{key}[{i}]")
    elif isinstance(obj, dict):
        for k, x in obj.items():
            check_finite(x, f"{key}.{k}")
