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


class ScenarioError(ValueError):
    """Bad scenario input. ``str(err)`` is one line: ``<key>: <problem>``."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}" if key else problem)
        self.key, self.problem = key, problem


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
