"""The in-process runner: the same pure objects as the live fleet, on a MemoryBus.

One discrete clock steps every ``dt``. Each step, in a fixed order:

1. netem publishes the deliveries (``acomms/rx``) and fates due by ``t``;
2. each vehicle (in scenario order) takes its received frames, publishes nav
   (at ``nav_rate_hz``) and its coordination frame (every broadcast period), and
   integrates to ``t + dt``;
3. the recorder writes what was published.

Everything is deterministic: the same scenario and seed give the same MCAP bytes.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from agents.vehicle import Vehicle, VehicleNode
from netem.channel import AcousticChannel
from netem.node import NetemNode
from shoal import __version__
from shoal import scenario as sc
from shoal.bus import MemoryBus
from shoal.clock import DiscreteClock, s_to_ns
from shoal.keys import Keys
from viz.mcap_io import McapRunWriter
from viz.recorder import RecorderNode

Progress = Callable[[int, int], None]


@dataclass
class RunResult:
    steps: int
    sim_s: float
    wall_s: float
    vehicles: int
    messages: int
    rejected: dict[str, int] = field(default_factory=dict)
    final_gamma: dict[str, float] = field(default_factory=dict)
    mean_gamma_dot_last_fifth: float = float("nan")
    v_L: float = float("nan")
    frames_sent: int = 0
    fates: int = 0
    delivered: int = 0
    in_flight: int = 0                 # delivered after the end of the run: no fate yet

    @property
    def final_coordination_error(self) -> float:
        g = list(self.final_gamma.values())
        return max(g) - min(g) if g else float("nan")

    @property
    def delivery_ratio(self) -> float:
        return self.delivered / self.fates if self.fates else float("nan")

    @property
    def speedup(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")

    @property
    def us_per_vehicle_step(self) -> float:
        return self.wall_s / (self.steps * self.vehicles) * 1e6


def _fleet_speed(nodes, gamma_at_tail: dict[str, float], span_ns: int) -> float:
    if not gamma_at_tail or span_ns <= 0:
        return float("nan")
    covered = [n.vehicle.gamma - gamma_at_tail[n.vehicle.id] for n in nodes]
    return sum(covered) / len(covered) / (span_ns * 1e-9)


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


def run(
    scn: sc.Scenario, out: str | Path | None, *, scenario_toml: str = "",
    progress: Progress | None = None, progress_every: int = 200,
) -> RunResult:
    """Run ``scn`` to ``clock.duration_s``; record to ``out`` (MCAP) unless None."""
    keys = Keys(scn.fleet.name)
    bus = MemoryBus()
    hears = {v.id: list(v.hears) for v in scn.vehicle}
    channel = AcousticChannel(scn.channel, hears, scn.seed)
    netem = NetemNode(channel, bus, keys, hears)
    nodes = [VehicleNode(Vehicle(v, scn), bus, keys) for v in scn.vehicle]
    writer = recorder = None
    if out is not None:
        writer = McapRunWriter(
            out,
            scenario_toml=scenario_toml,
            scenario_resolved=sc.to_builtins(scn),
            metadata={
                "version": __version__,
                "git_revision": git_revision(),
                "seed": scn.seed,
                "fleet": scn.fleet.name,
                "law": scn.coordination.law,
                "tool": "shoal sim",
            },
        )
        recorder = RecorderNode(writer, bus, keys)

    dt_ns = s_to_ns(scn.clock.dt_s)
    n_steps = int(s_to_ns(scn.clock.duration_s) // dt_ns)
    # Fleet speed over the last fifth: the gamma each vehicle covered, over the time.
    # (An average of sampled gamma-dot would alias with the broadcast hold.)
    tail_from = n_steps - n_steps // 5
    gamma_at_tail: dict[str, float] = {}
    clock = DiscreteClock(dt_ns)
    t0 = time.perf_counter()
    try:
        for k in range(n_steps):
            t = clock.t_ns
            netem.tick(t)
            if k == tail_from:
                gamma_at_tail = {n.vehicle.id: n.vehicle.gamma for n in nodes}
            for node in nodes:
                node.tick(t)
            if recorder is not None:
                recorder.tick(t)
            if progress is not None and (k % progress_every == 0 or k == n_steps - 1):
                progress(k + 1, n_steps)
            clock.advance()
    finally:
        wall = time.perf_counter() - t0
        rejected: dict[str, int] = {}
        for name, counter in [("netem", netem.rejected)] + [
            (n.vehicle.id, n.vehicle.counters.rejected + n.rejected) for n in nodes
        ] + ([("recorder", recorder.rejected)] if recorder else []):
            for kind, count in counter.items():
                rejected[f"{name}.{kind}"] = count
        if writer is not None:
            writer.add_metadata(
                "shoal.run",
                {"steps": n_steps, "frames_sent": channel.stats.frames,
                 "delivered": channel.stats.delivered,
                 **{f"dropped.{r}": c for r, c in sorted(channel.stats.dropped.items())},
                 **{f"rejected.{k}": c for k, c in sorted(rejected.items())}},
            )
            writer.close()
    st = channel.stats
    return RunResult(
        steps=n_steps, sim_s=n_steps * dt_ns * 1e-9, wall_s=wall, vehicles=len(nodes),
        messages=writer.messages if writer else bus.published, rejected=rejected,
        final_gamma={n.vehicle.id: n.vehicle.gamma for n in nodes},
        mean_gamma_dot_last_fifth=_fleet_speed(nodes, gamma_at_tail, (n_steps - tail_from) * dt_ns),
        v_L=scn.fleet.speed, frames_sent=st.frames,
        fates=st.delivered + sum(st.dropped.values()), delivered=st.delivered,
        in_flight=channel.pending,
    )
