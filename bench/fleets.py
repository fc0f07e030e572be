"""The benchmarks' fleet: n vehicles on the paper's helix, stacked 5 m apart, each hearing its
neighbours in a line; as a raw scenario table (in process) or a TOML file (for processes)."""

from __future__ import annotations

import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"


def fleet_vehicles(n: int) -> list[dict]:
    phi, T = -3 * math.pi / 4, 400.0
    out = []
    for i in range(n):
        x, y = 5.0, -10.0 - 5.0 * (i % 3)
        out.append({
            "id": f"v{i}", "model": "remus100", "path": "helix",
            "path_offset_m": [0.0, 0.0, -5.0 * i], "start_position_m": [x, y, -5.0 * i + 5.0],
            "gamma0": (math.atan2(y, x) - phi) * T / (2 * math.pi),
            "hears": [f"v{j}" for j in (i - 1, i + 1) if 0 <= j < n],
        })
    return out


def write_fleet_toml(n: int, path: Path) -> Path:
    """The paper's scenario with the n-vehicle fleet in place of its three."""
    text = PAPER.read_text().split("[[vehicle]]")[0]
    for v in fleet_vehicles(n):
        text += "[[vehicle]]\n" + "".join(f"{k} = {json.dumps(x)}\n" for k, x in v.items()) + "\n"
    path.write_text(text)
    return path
