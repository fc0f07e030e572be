"""A small TOML writer for tests that turn a raw scenario table back into a file (tomllib
only reads). Handles what a scenario holds and what a fuzzer throws at it: nan and inf,
any string, nested tables, mixed arrays, keys that need quoting."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def key(k) -> str:
    k = str(k)
    return k if _BARE.match(k) else json.dumps(k)


def value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(value(x) for x in v) + "]"
    return repr(v)


def dumps(raw: dict) -> str:
    """Top-level values, then each table, then ``[[vehicle]]`` entries (a list of tables)."""
    lines = [f"{key(k)} = {value(v)}" for k, v in raw.items()
             if not isinstance(v, dict) and not (k == "vehicle" and isinstance(v, list)
                                                  and all(isinstance(x, dict) for x in v))]
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"[{key(k)}]")
            lines += [f"{key(a)} = {value(b)}" for a, b in v.items()]
        elif k == "vehicle" and isinstance(v, list) and all(isinstance(x, dict) for x in v):
            for item in v:
                lines.append("[[vehicle]]")
                lines += [f"{key(a)} = {value(b)}" for a, b in item.items()]
    return "\n".join(lines) + "\n"


def write(path: Path, raw: dict) -> Path:
    path.write_text(dumps(raw))
    return path
