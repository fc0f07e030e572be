"""Offline analysis of a run recording: the seed paper's metrics and more.

- Presence: each vehicle's first and last nav sample, its gaps (lost, then back),
  whether it joined late or was lost before the end, and what netem said about it
  (``Membership`` joined / lost / diverged, ``Diverged``, changes of the hears-map).
- Coordination errors gamma_i - gamma_j for every pair, over the time both were
  present (the pair's own grid: the first vehicle's samples while the second is
  present too), with settle times: the first time after which the error stays below
  1 (0.1). Times are simulation time, as recorded.
- Fleet speed: each vehicle's gamma covered over the last fifth of the time it was
  present (gaps left out), against v_L; the fleet's is their mean.
- Path error: distance from each CG to its path curve (the CG trails p_d(gamma)
  by d along body x, which is a shift in gamma, not a path error) and |e|, over each
  vehicle's own samples. A vehicle that is not in the recording's scenario (added
  at run time with ``shoal agent``) is measured against the curve of its recorded
  path points p_d(gamma).
- Channel: frames sent, fates delivered / dropped by reason, delay percentiles.
- Navigation and the water (when vehicles published ``NavEstimate``): each vehicle's
  navigation error |estimate - truth| over time against its filter's 1-sigma, the
  coordination error of the true gamma (the path parameter of the point of its path nearest
  its true CG) beside that of the estimated gamma (nearest its estimate), and the current
  each vehicle met with its compensation's estimate of it. Surface nodes (``kind =
  "surface"``) are fix sources, not members of the formation: they are left out of the
  coordination, speed and path figures, and listed apart.

``after_s`` is absolute simulation time: maxima "after" are over each vehicle's (each
pair's) own samples at t >= after_s, none when it was gone by then.

Works on any MCAP of the shoal layout (``viz.mcap_io``), including a truncated one.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from shoal import messages as m
from shoal import scenario as sc
from shoal.modems import aloha_slot_s, tdma_slot_s
from shoal.paths import Path, build_path
from viz.mcap_io import Recording

SETTLE_THRESHOLDS = (1.0, 0.1)
GAP_MIN_S = 1.0          # a silence in a vehicle's nav longer than this (and 5 nav periods) is a gap
GAP_PERIODS = 5


@dataclass
class VehicleSeries:
    vid: str
    t_s: np.ndarray
    position_m: np.ndarray       # (N, 3)
    gamma: np.ndarray
    gamma_dot: np.ndarray
    e_norm_m: np.ndarray
    path_point_m: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))   # p_d(gamma)
    cg_path_m: np.ndarray = field(default_factory=lambda: np.empty(0))
    segments: list[tuple[int, int]] = field(default_factory=list)   # [i0, i1): present without a gap
    estimate: NavSeries | None = None         # NavEstimate beside the nav, when it published one

    @property
    def gap_s(self) -> float:
        """A silence longer than this is a gap: max(GAP_MIN_S, GAP_PERIODS nav periods)."""
        period = float(np.median(np.diff(self.t_s))) if self.t_s.size > 1 else 0.0
        return max(GAP_MIN_S, GAP_PERIODS * period)

    @property
    def gaps(self) -> list[tuple[float, float]]:
        """(last sample before, first sample after) of each gap."""
        return [(float(self.t_s[a[1] - 1]), float(self.t_s[b[0]]))
                for a, b in itertools.pairwise(self.segments)]

    def present(self, t: np.ndarray) -> np.ndarray:
        """Which of the times ``t`` fall within one of this vehicle's segments."""
        out = np.zeros(t.shape, dtype=bool)
        for i0, i1 in self.segments:
            out |= (t >= self.t_s[i0]) & (t <= self.t_s[i1 - 1])
        return out


@dataclass
class NavSeries:
    """A vehicle's ``NavEstimate`` samples, on the instants of its nav samples ``idx``."""

    idx: np.ndarray                  # which of the VehicleSeries' samples they stand beside
    position_m: np.ndarray           # (N, 3) the estimate
    sigma_m: np.ndarray
    current_mps: np.ndarray          # (N, 3), nan where still water
    current_estimate_mps: np.ndarray  # (N, 3), nan without a compensation
    error_m: np.ndarray = field(default_factory=lambda: np.empty(0))     # |estimate - truth|, horizontal
    gamma_true: np.ndarray = field(default_factory=lambda: np.empty(0))  # gamma nearest the true CG
    gamma_est: np.ndarray = field(default_factory=lambda: np.empty(0))   # gamma nearest the estimate
    last: m.NavEstimate | None = None


@dataclass
class Analysis:
    scenario: sc.Scenario
    series: dict[str, VehicleSeries]
    pair_t_s: dict[tuple[str, str], np.ndarray]       # each pair's own grid: both present
    pair_errors: dict[tuple[str, str], np.ndarray]    # gamma_a - gamma_b on it
    report: dict
    tx_t_s: dict[str, np.ndarray] = field(default_factory=dict)   # each vehicle's frames sent [s]
    surface: dict[str, VehicleSeries] = field(default_factory=dict)   # surface nodes, apart
    disagreement: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))   # (t_s, gamma^T L gamma)


def disagreement(series: dict[str, VehicleSeries], hears: dict[str, list[str]], order: list[str]):
    """gamma^T L gamma of the communication graph over time, on the first vehicle's nav grid:
    (1/2) sum_i sum_{j heard by i} (gamma_i - gamma_j)^2 over the links whose two ends are both
    present (equal to gamma^T L gamma, L = D - A, for an undirected graph such as the paper's;
    never negative for a directed one). The graph is the scenario's ``hears``."""
    if not order:
        return np.zeros(0), np.zeros(0)
    t = series[order[0]].t_s
    total = np.zeros(t.size)
    for i in order:
        for j in hears.get(i, ()):
            if j not in series:
                continue
            si, sj = series[i], series[j]
            both = si.present(t) & sj.present(t)
            d = np.interp(t, si.t_s, si.gamma) - np.interp(t, sj.t_s, sj.gamma)
            total += np.where(both, 0.5 * d * d, 0.0)
    return t, total


def settle_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First time after which |err| stays below ``threshold``; None if it never does."""
    above = np.flatnonzero(np.abs(err) >= threshold)
    if above.size == 0:
        return float(t[0]) if t.size else None
    last = above[-1]
    return float(t[last + 1]) if last + 1 < t.size else None


def newton_steps(path: Path, pb: np.ndarray, g: np.ndarray, dg: np.ndarray, n: int) -> np.ndarray:
    """``n`` Newton steps on (p_d(g) - p) . p_d'(g) = 0 from ``g``, each clipped to a tenth of
    ``dg`` (the coarse search's half-window in gamma): the path parameters nearest ``pb``."""
    for _ in range(n):
        pd, pd1, pd2 = path.eval_array(g)
        diff = pd - pb
        phi = np.einsum("ij,ij->i", diff, pd1)
        dphi = np.einsum("ij,ij->i", pd1, pd1) + np.einsum("ij,ij->i", diff, pd2)
        step = np.where(dphi > 1e-12, phi / np.where(dphi > 1e-12, dphi, 1.0), 0.0)
        g = g - np.clip(step, -dg / 10, dg / 10)
    return g


def distance_to_path(path: Path, p: np.ndarray, gamma: np.ndarray, window_m: float = 40.0,
                     coarse: int = 81, newton: int = 4, nearest: np.ndarray | None = None) -> np.ndarray:
    """Distance from each point ``p[i]`` to the path curve near ``p_d(gamma[i])``; with
    ``nearest`` (an array like ``gamma``), also the path parameter of that nearest point.

    A coarse search over +-``window_m`` of arc around gamma, then Newton on
    (p_d(g) - p) . p_d'(g) = 0. Vectorised over the samples, in blocks.
    """
    out = np.empty(len(p))
    block = 2000
    for lo in range(0, len(p), block):
        pb, gb = p[lo:lo + block], gamma[lo:lo + block]
        _, d1, _ = path.eval_array(gb)
        dg = window_m / np.maximum(np.linalg.norm(d1, axis=1), 1e-9)
        cand = gb[:, None] + dg[:, None] * np.linspace(-1.0, 1.0, coarse)[None, :]
        pc, _, _ = path.eval_array(cand)
        dist = np.linalg.norm(pc - pb[:, None, :], axis=2)
        g = newton_steps(path, pb, cand[np.arange(len(pb)), np.argmin(dist, axis=1)], dg, newton)
        pd, _, _ = path.eval_array(g)
        newton_d, coarse_d = np.linalg.norm(pd - pb, axis=1), dist.min(axis=1)
        out[lo:lo + block] = np.minimum(newton_d, coarse_d)
        if nearest is not None:
            best = cand[np.arange(len(pb)), np.argmin(dist, axis=1)]
            nearest[lo:lo + block] = np.where(newton_d <= coarse_d, g, best)
    return out


class RecordedPath:
    """The path curve of a vehicle the scenario does not describe (one added at run time),
    from its nav: the points p_d(gamma) it chased, ordered by gamma, linear in between.
    Over the gamma it covered only. The chords' error is their sagitta, chord^2 / 8R: at
    10 Hz on the paper's helix (R 20 m, 0.31 m per unit gamma) 2e-6 m at v_L 0.5, 5e-4 m
    while a newcomer catches up at a gamma-dot of 9."""

    def __init__(self, gamma: np.ndarray, points: np.ndarray) -> None:
        order = np.argsort(gamma, kind="stable")
        g, p = gamma[order], points[order]
        keep = np.concatenate(([True], np.diff(g) > 1e-9))
        self.g, self.p = g[keep], p[keep]
        if self.g.size < 2:
            raise ValueError("fewer than two distinct gamma: no curve")

    def eval_array(self, gamma: np.ndarray):
        g = np.asarray(gamma, dtype=float)
        flat = g.ravel()
        pd = np.stack([np.interp(flat, self.g, self.p[:, k]) for k in range(3)], axis=-1)
        j = np.clip(np.searchsorted(self.g, flat, side="right") - 1, 0, self.g.size - 2)
        d1 = (self.p[j + 1] - self.p[j]) / (self.g[j + 1] - self.g[j])[:, None]
        shape = (*g.shape, 3)
        return pd.reshape(shape), d1.reshape(shape), np.zeros(shape)


def _series(rec: Recording) -> dict[str, VehicleSeries]:
    rows: dict[str, list[m.Nav]] = {}
    for _, nav in rec.of_type(m.Nav):
        rows.setdefault(nav.vehicle_id, []).append(nav)
    out = {}
    for vid, navs in rows.items():
        navs.sort(key=lambda n: n.t_ns)
        s = out[vid] = VehicleSeries(
            vid=vid,
            t_s=np.array([n.t_ns for n in navs], dtype=float) * 1e-9,
            position_m=np.array([n.position_m for n in navs]),
            gamma=np.array([n.gamma for n in navs]),
            gamma_dot=np.array([n.gamma_dot for n in navs]),
            e_norm_m=np.array([n.e_norm_m for n in navs]),
            path_point_m=np.array([n.path_point_m for n in navs]),
        )
        cuts = np.flatnonzero(np.diff(s.t_s) > s.gap_s) + 1
        bounds = [0, *cuts.tolist(), s.t_s.size]
        s.segments = list(itertools.pairwise(bounds))
    return out


def _presence(rec: Recording, series: dict[str, VehicleSeries], order: list[str],
              scn: sc.Scenario, t0: float, t1: float) -> dict:
    """Who was there when: from the nav, and from what netem recorded (if it did)."""
    events: dict[str, list[dict]] = {}
    for _, ev in rec.of_type(m.Membership):
        if ev.role == "agent":
            events.setdefault(ev.vehicle_id, []).append({"t_s": _r(ev.t_ns * 1e-9, 3), "change": ev.change})
    for _, d in rec.of_type(m.Diverged):
        seen = events.setdefault(d.vehicle_id, [])
        entry = {"t_s": _r(d.t_ns * 1e-9, 3), "change": "diverged", "quantity": d.quantity,
                 "value": d.value, "limit": d.limit}
        same = [e for e in seen if e["change"] == "diverged" and e["t_s"] == entry["t_s"]]
        if same:
            same[0].update(entry)
        else:
            seen.append(entry)
    in_scenario = {v.id for v in scn.vehicle}
    vehicles = {}
    for vid in order:
        s = series[vid]
        first, last, slack = float(s.t_s[0]), float(s.t_s[-1]), s.gap_s
        vehicles[vid] = {
            "first_s": _r(first, 3),
            "last_s": _r(last, 3),
            "present_s": _r(sum(float(s.t_s[i1 - 1] - s.t_s[i0]) for i0, i1 in s.segments), 3),
            "joined_late": first - t0 > slack,
            "lost": t1 - last > slack,
            "gaps_s": [[_r(a, 3), _r(b, 3)] for a, b in s.gaps],
            "in_scenario": vid in in_scenario,
            "netem": sorted(events.get(vid, []), key=lambda e: e["t_s"]),
        }
    topology, prev = [], None
    for _, tp in sorted(rec.of_type(m.Topology), key=lambda kv: kv[1].t_ns):
        hears = {k: sorted(v) for k, v in sorted(tp.hears.items())}
        if hears != prev:
            topology.append({"t_s": _r(tp.t_ns * 1e-9, 3), "hears": hears})
            prev = hears
    return {
        "vehicles": vehicles,
        "never_seen": [v.id for v in scn.vehicle if v.id not in series and v.coordinates],
        "topology_changes": topology,
    }


TRAFFIC = ("frames_sent", "tx_per_vehicle", "tx_interval_min_s", "tx_interval_mean_s", "traffic_ratio")


def periodic_frames(scn: sc.Scenario, vid: str, start_ns: int, end_ns: int) -> int:
    """The frames a periodic broadcast (every ``coordination.broadcast_period_s`` from the
    vehicle's ``broadcast_offset_s``) sends in [start_ns, end_ns): traffic's reference."""
    cfg = next((v for v in scn.vehicle if v.id == vid), None)
    period = round(scn.coordination.broadcast_period_s * 1e9)
    off = round(cfg.broadcast_offset_s * 1e9) if cfg is not None else 0
    first = off + max(0, -(-(start_ns - off) // period)) * period
    return max(0, -(-(end_ns - first) // period))


def traffic(scn: sc.Scenario, tx_t_ns: dict[str, list[int]], spans: dict[str, tuple[int, int]] | float,
            per_vehicle: bool = False) -> dict:
    """What the broadcast trigger sent (``TRAFFIC``): frames by the fleet and per vehicle, the
    shortest and the mean time between two frames of one vehicle, and the ratio to what a
    periodic broadcast would have sent over each vehicle's ``spans`` [start, end) ns (a float:
    every vehicle from 0 to that many seconds). ``per_vehicle``: each vehicle's own too."""
    if not isinstance(spans, dict):
        spans = dict.fromkeys(tx_t_ns, (0, round(spans * 1e9)))
    gaps = [np.diff(np.asarray(t, dtype=np.int64)) for t in tx_t_ns.values()]
    every = np.concatenate(gaps) if gaps else np.zeros(0, np.int64)
    sent = sum(len(t) for t in tx_t_ns.values())
    ref = sum(periodic_frames(scn, vid, *spans[vid]) for vid in tx_t_ns if vid in spans)
    out: dict = {
        "frames_sent": sent,
        "tx_per_vehicle": _r(sent / len(tx_t_ns), 3) if tx_t_ns else None,
        "tx_interval_min_s": _r(float(every.min()) * 1e-9, 4) if every.size else None,
        "tx_interval_mean_s": _r(float(every.mean()) * 1e-9, 4) if every.size else None,
        "traffic_ratio": _r(sent / ref, 4) if ref else None,
    }
    if per_vehicle:
        out["per_vehicle"] = {
            vid: {"frames": len(t), "interval_min_s": _r(float(g.min()) * 1e-9, 4) if g.size else None,
                  "interval_mean_s": _r(float(g.mean()) * 1e-9, 4) if g.size else None,
                  "periodic_frames": periodic_frames(scn, vid, *spans[vid]) if vid in spans else None}
            for (vid, t), g in zip(tx_t_ns.items(), gaps, strict=True)}
    return out


def speed_last_fifth(s: VehicleSeries) -> tuple[float, float]:
    """gamma covered over the last fifth of the time ``s`` was present, over that time
    (gaps left out: a vehicle that came back may have started again); and where that
    window starts. Sample-aligned: each piece starts at its first sample in the window."""
    t, g = s.t_s, s.gamma
    if t.size < 2:
        return float(s.gamma_dot[-1]), float(t[0])
    need = 0.2 * sum(float(t[i1 - 1] - t[i0]) for i0, i1 in s.segments)
    covered = took = 0.0
    start = float(t[-1])
    for i0, i1 in reversed(s.segments):
        if i1 - i0 < 2:
            continue
        rest = need - took                  # this segment holds the rest of the window: its
        last = i1 - 1                       # first sample in it on; else the whole segment
        j = min(int(np.searchsorted(t[i0:i1], t[last] - rest)) + i0, last - 1)
        covered += float(g[last] - g[j])
        took += float(t[last] - t[j])
        start = float(t[j])
        if t[last] - t[i0] >= rest:
            break
    return (covered / took if took > 0 else float(s.gamma_dot[-1])), start


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if x.size else None


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def analyze(rec: Recording, after_s: float = 300.0) -> Analysis:
    if rec.scenario is None:
        raise ValueError("recording has no scenario.json attachment: not a shoal run file")
    scn = sc.from_raw(rec.scenario, reading=True)     # read, not run: no bellhop extra needed
    series = _series(rec)
    if not series:
        raise ValueError("recording holds no nav messages")
    surface_ids = {v.id for v in scn.vehicle if not v.coordinates}
    surface = {vid: series.pop(vid) for vid in list(series) if vid in surface_ids}
    if not series:
        raise ValueError("recording holds no nav messages of a vehicle of the formation")
    # The scenario's order (the recording's own, from its scenario attachment), then those
    # added at run time by id: never the order messages reached the recorder in, which
    # differs between a live run and `shoal sim` (and made a live run's fig 2 (b) draw
    # gamma_2 - gamma_3 where the paper draws gamma_1 - gamma_2 and gamma_1 - gamma_3).
    order = [v.id for v in scn.vehicle if v.id in series] + sorted(
        set(series) - {v.id for v in scn.vehicle}
    )
    series = {vid: series[vid] for vid in order}
    vcfg = {v.id: v for v in scn.vehicle}
    t_start = min(float(s.t_s[0]) for s in series.values())
    t_end = max(float(s.t_s[-1]) for s in series.values())
    presence = _presence(rec, series, order, scn, t_start, t_end)

    # Each pair over the time both were present: the first one's samples while the other
    # is there too (within one of its segments), the other's gamma interpolated to them.
    pair_t: dict[tuple[str, str], np.ndarray] = {}
    pairs: dict[tuple[str, str], np.ndarray] = {}
    coord_pairs = {}
    for a, b in itertools.combinations(order, 2):
        sa, sb = series[a], series[b]
        grid = sa.t_s[sb.present(sa.t_s)]
        gb = np.interp(grid, sb.t_s, sb.gamma)
        err = sa.gamma[sb.present(sa.t_s)] - gb
        pair_t[(a, b)], pairs[(a, b)] = grid, err
        late = grid >= after_s
        coord_pairs[f"{a}-{b}"] = {
            "from_s": _r(grid[0], 3) if grid.size else None,
            "to_s": _r(grid[-1], 3) if grid.size else None,
            "initial": _r(err[0]) if err.size else None,
            "final": _r(err[-1], 6) if err.size else None,
            **{f"settle_{thr:g}_s": _r(settle_time(grid, err, thr), 2) if grid.size else None
               for thr in SETTLE_THRESHOLDS},
            "max_after": _r(float(np.abs(err[late]).max()), 6) if late.any() else None,
        }
    # The worst pair: the largest final error (each pair at the end of its own interval)
    # and the latest settle time (none if some pair never settled while both were there).
    # With one grid for all this is the final error and settle time of max |error|.
    met = [p for p in coord_pairs.values() if p["initial"] is not None]
    worst_settle = {}
    for thr in SETTLE_THRESHOLDS:
        times = [p[f"settle_{thr:g}_s"] for p in met]
        worst_settle[f"worst_settle_{thr:g}_s"] = (max(times) if times and None not in times else None)
    coordination = {
        "pairs": coord_pairs,
        "worst_final": _r(max(abs(p["final"]) for p in met)) if met else None,
        **worst_settle,
        "after_s": after_s,
        "worst_max_after": max((p["max_after"] for p in met if p["max_after"] is not None), default=None),
    }

    # Fleet speed, per vehicle over the last fifth of its own time present: gamma covered
    # over time taken, which is the exact time average of the piecewise-constant gamma-dot
    # (averaging the 10 Hz samples of gamma-dot instead would alias with the broadcast hold).
    v_L = scn.fleet.speed
    speeds, windows = {}, {}
    for vid in order:
        speeds[vid], start = speed_last_fifth(series[vid])
        windows[vid] = [_r(start, 3), _r(float(series[vid].t_s[-1]), 3)]
    fleet_speed = float(np.mean(list(speeds.values())))

    # Path errors, each vehicle over its own samples.
    path_report = {}
    for vid in order:
        s = series[vid]
        cfg = vcfg.get(vid)
        late = s.t_s >= after_s
        if cfg is not None:
            path, source = build_path(scn.paths[cfg.path], cfg.path_offset_m), "scenario"
        else:
            try:
                path, source = RecordedPath(s.gamma, s.path_point_m), "recorded path points"
            except ValueError:
                path, source = None, None
        if path is not None:
            s.cg_path_m = distance_to_path(path, s.position_m, s.gamma)
        cg = s.cg_path_m
        path_report[vid] = {
            "path": source,
            "from_s": _r(float(s.t_s[late][0]), 3) if late.any() else None,
            "cg_distance_final_m": _r(cg[-1]) if cg.size else None,
            "cg_distance_max_after_m": _r(cg[late].max()) if cg.size and late.any() else None,
            "e_norm_final_m": _r(s.e_norm_m[-1], 6),
            "e_norm_max_after_m": _r(s.e_norm_m[late].max(), 6) if late.any() else None,
        }

    # Channel: the fates of data frames (an ARQ ack's fate is counted apart, below).
    all_events = [ev for _, ev in rec.of_type(m.ChannelEvent)]
    events = [ev for ev in all_events if not ev.ack]
    delivered = [ev for ev in events if ev.fate == "delivered"]
    dropped: dict[str, int] = {}
    for ev in events:
        if ev.fate == "dropped":
            dropped[ev.reason or "unknown"] = dropped.get(ev.reason or "unknown", 0) + 1
    delays = np.array([(ev.t_rx_ns - ev.t_tx_ns) * 1e-9 for ev in delivered])
    tx_t: dict[str, list[int]] = {}
    for _, tx in rec.of_type(m.AcommsTx):
        tx_t.setdefault(tx.vehicle_id, []).append(tx.t_ns)
    frames_sent = sum(len(t) for t in tx_t.values())
    nav_ns = round(1e9 / scn.clock.nav_rate_hz)
    spans = {vid: (round(float(series[vid].t_s[0]) * 1e9), round(float(series[vid].t_s[-1]) * 1e9) + nav_ns)
             for vid in order}
    broadcasts = {"trigger": scn.coordination.trigger,
                  **traffic(scn, {vid: sorted(tx_t.get(vid, [])) for vid in order}, spans, per_vehicle=True)}
    channel = {
        "frames_sent": frames_sent,
        "fates": len(events),
        "delivered": len(delivered),
        "dropped": dict(sorted(dropped.items())),
        "delivery_ratio": _r(len(delivered) / len(events)) if events else None,
        "delay_s": {f"p{q}": _r(_pct(delays, q)) for q in (50, 90, 99)}
        | {"max": _r(float(delays.max())) if delays.size else None},
    }

    per_link: dict[str, dict] = {}
    for ev in events:
        link = per_link.setdefault(f"{ev.src}->{ev.dst}", {"fates": 0, "delivered": 0, "dropped": {}})
        link["fates"] += 1
        if ev.fate == "delivered":
            link["delivered"] += 1
        else:
            link["dropped"][ev.reason or "unknown"] = link["dropped"].get(ev.reason or "unknown", 0) + 1
    for link in per_link.values():
        link["delivery_ratio"] = _r(link["delivered"] / link["fates"])
    channel["per_link"] = dict(sorted(per_link.items()))
    if delays.size:
        span = float(delays.max() - delays.min())
        counts, edges = np.histogram(delays, bins=20 if span > 1e-6 else 1)
        channel["delay_histogram_s"] = {"edges": [_r(e) for e in edges], "counts": counts.tolist()}
    ranged = [(ev.range_m, ev.fate == "delivered") for ev in events
              if ev.range_m is not None and ev.reason not in ("too_long", "modem_busy", "superseded")]
    channel["by_range"] = _by_range(ranged)
    link_layer = _link_layer(rec, all_events)
    if link_layer:
        channel["link_layer"] = link_layer
    energy = _energy(rec, scn)
    if energy:
        channel["energy_j"] = energy
    mac = scn.channel.mac
    channel["mac"] = {"kind": mac.kind, "modem": scn.channel.modem.preset}
    if mac.kind == "tdma":
        slot = tdma_slot_s(scn.channel)
        channel["mac"] |= {"slot_s": _r(slot), "cycle_s": _r(slot * len(scn.vehicle)),
                           "slot_computed": mac.slot_s is None}
    elif mac.kind == "slotted-aloha":
        channel["mac"] |= {"slot_s": _r(aloha_slot_s(scn.channel)), "slot_computed": mac.slot_s is None}

    report = {
        "run": {
            "fleet": scn.fleet.name,
            "law": scn.coordination.law,
            "seed": scn.seed,
            "vehicles": order,
            "t_start_s": _r(t_start, 3),
            "t_end_s": _r(t_end, 3),
            "duration_s": _r(t_end - t_start, 3),
            "truncated": rec.truncated,
            **{k: v for k, v in rec.metadata.get("shoal", {}).items()
               if k in ("version", "git_revision", "tool")},
        },
        "presence": presence,
        "coordination": coordination,
        "speed": {
            "v_L": v_L,
            "fleet_mean_gamma_dot_last_fifth": _r(fleet_speed, 5),
            "ratio_to_v_L": _r(fleet_speed / v_L, 5),
            "per_vehicle": {k: _r(v, 5) for k, v in speeds.items()},
            "window_s": windows,
        },
        "path": {"after_s": after_s, "vehicles": path_report},
        "channel": channel,
        "broadcasts": broadcasts,
        "live": _live(rec),
        **({"surface_nodes": {vid: {"first_s": _r(float(ss.t_s[0]), 3), "last_s": _r(float(ss.t_s[-1]), 3),
                                    "position_m": [_r(float(c), 3) for c in ss.position_m[0]]}
                              for vid, ss in surface.items()}} if surface else {}),
        "rejected_in_file": dict(rec.rejected),
    }
    navigation = _navigation(rec, scn, series, order, after_s)
    if navigation:
        report["navigation"] = navigation
    report["completeness"] = _completeness(rec, scn, report)
    return Analysis(scn, series, pair_t, pairs, report,
                    tx_t_s={vid: np.asarray(sorted(tx_t.get(vid, [])), dtype=np.float64) * 1e-9
                            for vid in order},
                    disagreement=disagreement(series, scn.hears(), order), surface=surface)


def _vec(v) -> tuple[float, float, float]:
    return (math.nan, math.nan, math.nan) if v is None else tuple(v)


def _navigation(rec: Recording, scn: sc.Scenario, series: dict[str, VehicleSeries], order: list[str],
                after_s: float) -> dict:
    """Navigation error, true and estimated coordination, and the current met (module docstring)."""
    rows: dict[str, list[m.NavEstimate]] = {}
    for _, est in rec.of_type(m.NavEstimate):
        rows.setdefault(est.vehicle_id, []).append(est)
    if not rows:
        return {}
    vcfg = {v.id: v for v in scn.vehicle}
    vehicles, currents = {}, {}
    for vid in order:
        s, ests = series[vid], rows.get(vid)
        if not ests:
            continue
        ests.sort(key=lambda e: e.t_ns)
        t_ns = np.rint(s.t_s * 1e9).astype(np.int64)
        at = {int(t): i for i, t in enumerate(t_ns)}
        pairs = [(at[e.t_ns], e) for e in ests if e.t_ns in at]
        if not pairs:
            continue
        idx = np.array([i for i, _ in pairs])
        ns = s.estimate = NavSeries(
            idx=idx, position_m=np.array([e.position_m for _, e in pairs]),
            sigma_m=np.array([e.sigma_m for _, e in pairs]),
            current_mps=np.array([_vec(e.current_mps) for _, e in pairs]),
            current_estimate_mps=np.array([_vec(e.current_estimate_mps) for _, e in pairs]),
            last=pairs[-1][1])
        truth = s.position_m[idx]
        ns.error_m = np.hypot(*(ns.position_m[:, :2] - truth[:, :2]).T)
        cfg = vcfg.get(vid)
        if cfg is not None and cfg.path is not None:
            path = build_path(scn.paths[cfg.path], cfg.path_offset_m)
            ns.gamma_true, ns.gamma_est = np.empty(idx.size), np.empty(idx.size)
            distance_to_path(path, truth, s.gamma[idx], nearest=ns.gamma_true)
            distance_to_path(path, ns.position_m, s.gamma[idx], nearest=ns.gamma_est)
        late = s.t_s[idx] >= after_s
        e, last = ns.error_m, ns.last
        vehicles[vid] = {
            "navigation": last.navigation,
            "error_rms_after_m": _r(float(np.sqrt((e[late] ** 2).mean()))) if late.any() else None,
            "error_max_after_m": _r(float(e[late].max())) if late.any() else None,
            "error_final_m": _r(float(e[-1])),
            "sigma_mean_after_m": _r(float(ns.sigma_m[late].mean())) if late.any() else None,
            "fixes_used": last.fixes_used, "ranges_used": last.ranges_used,
            "ranges_rejected": last.ranges_rejected,
        }
        vc, ve = ns.current_mps, ns.current_estimate_mps
        if np.isfinite(vc).all(axis=1).any() or np.isfinite(ve).all(axis=1).any():
            ok = np.isfinite(vc).all(axis=1)
            speed = np.hypot(vc[ok, 0], vc[ok, 1]) if ok.any() else np.zeros(0)
            mean = vc[ok].mean(axis=0) if ok.any() else None
            fin = np.isfinite(ve[-1]).all() and np.isfinite(vc[-1]).all()
            currents[vid] = {
                "speed_mean_mps": _r(float(speed.mean())) if speed.size else None,
                "speed_max_mps": _r(float(speed.max())) if speed.size else None,
                "direction_mean_deg": _r(math.degrees(math.atan2(mean[1], mean[0])) % 360, 2)
                if mean is not None else None,
                "estimate_final_mps": [_r(float(c)) for c in ve[-1]] if np.isfinite(ve[-1]).all() else None,
                "estimate_error_final_mps": _r(float(np.linalg.norm(ve[-1] - vc[-1]))) if fin else None,
            }
    coordination = {}
    have = [vid for vid in order if series[vid].estimate is not None and series[vid].estimate.gamma_true.size]
    for a, b in itertools.combinations(have, 2):
        na, nb = series[a].estimate, series[b].estimate
        ta, tb = series[a].t_s[na.idx], series[b].t_s[nb.idx]
        inside = (ta >= tb[0]) & (ta <= tb[-1])
        if not inside.any():
            continue
        t = ta[inside]
        true = na.gamma_true[inside] - np.interp(t, tb, nb.gamma_true)
        est = na.gamma_est[inside] - np.interp(t, tb, nb.gamma_est)
        late = t >= after_s
        coordination[f"{a}-{b}"] = {
            "true_final": _r(float(true[-1]), 6), "estimated_final": _r(float(est[-1]), 6),
            "true_max_after": _r(float(np.abs(true[late]).max()), 6) if late.any() else None,
            "estimated_max_after": _r(float(np.abs(est[late]).max()), 6) if late.any() else None,
        }
    out: dict = {"after_s": after_s, "vehicles": vehicles}
    if coordination:
        out["coordination"] = coordination
    if currents:
        out["current"] = currents
    return out


FIDELITY = {   # counter -> what it means; any of them above zero changed a result
    "frames_used_late": "frames used after their arrival time",
    "released_late": "deliveries released after their arrival time",
    "submitted_late": "fates decided before a frame that could change them had come",
    "positions_late": "fates decided without a receiver's nav at the frame's time (it stopped publishing)",
}


def _completeness(rec: Recording, scn, report: dict) -> dict:
    """What the recording lacks, each item one line (``missing``); ``complete`` when none.

    - ``gap`` events: messages a publisher numbered that never reached the recorder;
    - a truncated file (a recorder killed before it finished it);
    - a run that ended short of the scenario's duration (its last nav before the last step);
    - a live run without a process's final ``Stats`` (netem's, the recorder's, a vehicle's);
    - a lockstep run that went on without a participant (netem's ``members_lost`` and
      ``members_dropped``)."""
    missing: list[str] = []
    gaps = [g for _, g in rec.of_type(m.Gap)]
    by_key: dict[str, int] = {}
    for g in gaps:
        by_key[g.key] = by_key.get(g.key, 0) + g.missing
    if gaps:
        worst = ", ".join(f"{k} {n}" for k, n in sorted(by_key.items(), key=lambda kv: -kv[1])[:5])
        missing.append(f"{sum(by_key.values())} messages never reached the recorder "
                       f"({len(gaps)} gaps: {worst})")
    if rec.truncated:
        missing.append("the file is truncated (its recorder did not finish it)")
    dt_s, end_s = scn.clock.dt_s, scn.clock.duration_s
    nav_period_s = 1.0 / scn.clock.nav_rate_hz
    last_due_s = end_s - nav_period_s - dt_s - 1e-9        # the last nav a full run publishes
    diverged = {ev.vehicle_id for _, ev in rec.of_type(m.Membership) if ev.change == "diverged"}
    short = {vid: v["last_s"] for vid, v in report["presence"]["vehicles"].items()
             if v["in_scenario"] and v["last_s"] is not None and v["last_s"] < last_due_s
             and vid not in diverged}          # a diverged vehicle's run is a result, not a loss
    if short:
        missing.append("the run ended short of its " f"{end_s:g} s: last nav " + ", ".join(
            f"{vid} {t:g} s" for vid, t in sorted(short.items())))
    for vid in report["presence"]["never_seen"]:
        missing.append(f"{vid} never in the recording")
    for vid, v in report["presence"]["vehicles"].items():
        if not v["in_scenario"] or v["first_s"] is None:
            continue
        if v["first_s"] > nav_period_s + dt_s + 1e-9:     # a scenario vehicle's nav starts at t = 0
            missing.append(f"the recording of {vid} begins at {v['first_s']:g} s")
        for a, b in v["gaps_s"]:
            missing.append(f"{vid} absent from the recording {a:g}-{b:g} s")
    finals = {st.id: st for _, st in rec.of_type(m.Stats) if st.final}
    lockstep = any(True for _ in rec.of_type(m.Window))
    # a vehicle says how it ended; so does a lockstep netem (before its last window: the
    # recorder holds it). A paced netem outlives the recorder (shoal up stops it last).
    seen = {st.id for _, st in rec.of_type(m.Stats)
            if st.role == "agent" or (lockstep and st.role == "netem")}
    if seen:
        lacking = sorted(seen - set(finals))
        if lacking:
            missing.append(f"no final Stats from {', '.join(lacking)} (ended without saying how)")
        netem = finals.get("netem")
        if netem is not None:
            without = netem.counters.get("members_lost", 0) + netem.counters.get("members_dropped", 0)
            if without:
                missing.append(f"the lockstep run went on without {without} participant(s)")
            if netem.counters.get("messages_written_off", 0):
                missing.append(f"the lockstep run went on without {netem.counters['messages_written_off']} "
                               "messages a participant announced")
    return {"complete": not missing, "missing": missing, "frames_touched": _frames_touched(rec, scn, gaps),
            "gaps": [
        {"key": g.key, "publisher": g.publisher, "first_seq": g.first_seq, "last_seq": g.last_seq,
         "t_s": _r(g.t_ns * 1e-9, 3)} for g in gaps[:1000]], "messages_missing": sum(by_key.values())}


def _ranges(seqs: list[int]) -> list[list[int]]:
    """[3, 4, 5, 9] -> [[3, 5], [9, 9]]."""
    out: list[list[int]] = []
    for q in sorted(set(seqs)):
        if out and q == out[-1][1] + 1:
            out[-1][1] = q
        else:
            out.append([q, q])
    return out


def _frames_touched(rec: Recording, scn, gaps) -> dict:
    """Which frames a fault touched, per sender, by the frames' own numbers (``AcommsTx.seq``):

    - ``no_fate``: frames in the file that no fate names although their sender's other frames
      have fates (netem never had them, or decided them after the recorder went), sent before
      the last ``latency_s`` + 1 s of the run (later ones may still be in flight at its end);
    - ``lost_to_recorder``: frames between the last one before and the first one after a gap
      on the sender's ``acomms/tx`` key (the recorder never had them; netem may have).

    Information for the reader: a run can be complete and still show frames here (a channel
    that drops nothing at the sender records no fate for a frame nobody hears)."""
    sent: dict[str, list[tuple[int, int]]] = {}
    for _, tx in rec.of_type(m.AcommsTx):
        sent.setdefault(tx.vehicle_id, []).append((tx.t_ns, tx.seq))
    decided: dict[str, set[int]] = {}
    for _, ev in rec.of_type(m.ChannelEvent):
        if not ev.ack:
            decided.setdefault(ev.src, set()).add(ev.seq)
    horizon_ns = int((scn.clock.duration_s - scn.channel.latency_s - 1.0) * 1e9)
    out: dict[str, dict] = {}
    for vid, frames in sent.items():
        seen = decided.get(vid, set())
        no_fate = [q for t, q in frames if seen and q not in seen and t < horizon_ns]
        if no_fate:
            out.setdefault(vid, {})["no_fate"] = _ranges(no_fate)
    for g in gaps:
        parts = g.key.split("/")
        if len(parts) == 5 and parts[3:] == ["acomms", "tx"]:
            vid = parts[2]
            frames = sorted(sent.get(vid, []))
            before = [q for t, q in frames if t <= g.t_ns]
            after = [q for t, q in frames if t > g.t_ns]
            if before and after and after[0] > before[-1] + 1:
                lost = out.setdefault(vid, {}).setdefault("lost_to_recorder", [])
                lost.append([before[-1] + 1, after[0] - 1])
    return out


def _live(rec: Recording) -> dict | None:
    """A live run's clock and health from its processes' last ``Stats`` (None: in process).

    Pacing jitter (steps that started late on the wall clock) is kept apart from fidelity
    defects: a late step still runs at its own simulation time and changes nothing; a
    defect (see ``FIDELITY``) means the live run may differ from ``shoal sim``."""
    last: dict[str, m.Stats] = {}
    for _, st in rec.of_type(m.Stats):
        if st.id not in last or st.final or not last[st.id].final:
            last[st.id] = st
    if not last:
        return None
    windows = [w for _, w in rec.of_type(m.Window) if not w.final]
    total = lambda name: sum(st.counters.get(name, 0) for st in last.values())  # noqa: E731
    out = {
        "clock": "lockstep" if windows else "paced",
        "processes": sorted(last),
        "steps": total("steps"),
        "pacing_late_steps": total("pacing_late_steps"),
        "fidelity_defects": {k: total(k) for k in FIDELITY},
        # fates recorded without a range (paced, a channel no position changes: a receiver's
        # nav came after the frame's deadline), from the file itself: netem's last Stats of a
        # paced run are after the recorder's end
        "ranges_unknown": sum(1 for _, ev in rec.of_type(m.ChannelEvent) if ev.range_m is None),
    }
    if windows:
        out["windows"] = len(windows)
        out["window_max_s"] = _r(max(w.t1_ns - w.t0_ns for w in windows) * 1e-9, 3)
    return out


def range_bins(r: np.ndarray, bins: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The edges of ``bins`` equal bins over the ranges ``r`` and each range's bin (the
    delivery-ratio-against-range bins: ``channel.by_range``)."""
    lo, hi = float(r.min()), float(r.max())
    if hi - lo < 1e-9:
        return np.array([lo, hi]), np.zeros(r.size, dtype=np.intp)
    edges = np.linspace(lo, hi, bins + 1)
    return edges, np.clip(np.searchsorted(edges, r, side="right") - 1, 0, bins - 1)
def _link_layer(rec: Recording, events: list[m.ChannelEvent]) -> dict:
    """ARQ and fragmentation (netem.link), when the run used them: acks, outcomes, messages."""
    acks = [ev for ev in events if ev.ack]
    outcomes = [o for _, o in rec.of_type(m.ArqOutcome)]
    fragmented = [ev for ev in events if ev.fragments is not None and not ev.ack]
    if not (acks or outcomes or fragmented):
        return {}
    out: dict = {}
    if acks or outcomes:
        by = {k: sum(1 for o in outcomes if o.outcome == k) for k in ("acked", "failed", "abandoned")}
        acked = [o.attempts for o in outcomes if o.outcome == "acked"]
        out["arq"] = {"acks": len(acks), "acks_delivered": sum(1 for ev in acks if ev.fate == "delivered"),
                      "outcomes": by, "acked_ratio": _r(by["acked"] / len(outcomes)) if outcomes else None,
                      "mean_attempts_acked": _r(float(np.mean(acked))) if acked else None,
                      "repetitions": sum(1 for ev in events if not ev.ack and (ev.attempt or 0) > 0)}
    rx = [r for _, r in rec.of_type(m.AcommsRx)]
    if fragmented:
        out["fragmentation"] = {"fragment_fates": len(fragmented), "messages_received": len(rx)}
    return out


def _energy(rec: Recording, scn) -> dict[str, float]:
    """Joules per vehicle's modem: netem's last ``Stats`` (a live run) or the run's metadata
    (``shoal sim``); empty when the modem has no power figures."""
    md = scn.channel.modem
    if not (md.tx_w or md.rx_w or md.idle_w):
        return {}
    last = None
    for _, st in rec.of_type(m.Stats):
        if st.role == "netem" and (last is None or st.final or not last.final):
            last = st
    if last is not None:
        vals = {k.split(".", 1)[1]: v for k, v in last.values.items() if k.startswith("energy_j.")}
    else:
        vals = {k.split(".", 1)[1]: float(v) for k, v in rec.metadata.get("shoal.run", {}).items()
                if k.startswith("energy_j.")}
    return {k: _r(v, 3) for k, v in sorted(vals.items())}


def _by_range(ranged: list[tuple[float, bool]], bins: int = 8) -> list[dict]:
    """Delivery ratio in range bins (equal width over the ranges seen)."""
    if not ranged:
        return []
    r = np.array([x for x, _ in ranged])
    ok = np.array([y for _, y in ranged], dtype=float)
    edges, idx = range_bins(r, bins)
    out = []
    for b in range(len(edges) - 1):
        sel = idx == b
        if sel.any():
            out.append({"range_m": [_r(edges[b], 1), _r(edges[b + 1], 1)], "fates": int(sel.sum()),
                        "delivery_ratio": _r(ok[sel].mean())})
    return out


def format_report(rep: dict) -> str:
    """Human-readable summary of ``Analysis.report``."""
    run, co, sp, ch = rep["run"], rep["coordination"], rep["speed"], rep["channel"]
    pres = rep["presence"]["vehicles"]
    lines = [
        f"run      fleet {run['fleet']}  law {run['law']}  seed {run['seed']}  {_coverage(rep)}"
        + ("  (TRUNCATED file: analysed what was recovered)" if run["truncated"] else ""),
        "",
        "vehicles             first [s]   last [s]   present [s]  netem",
    ]
    for vid, v in pres.items():
        said = ", ".join(f"{e['change']} {e['t_s']:g}" for e in v["netem"]) or "-"
        notes = [f"absent {a:g}-{b:g} s" for a, b in v["gaps_s"]]
        if not v["in_scenario"]:
            notes.append("not in the scenario")
        lines.append(f"  {vid:<18} {_fmt(v['first_s'], 10)} {_fmt(v['last_s'], 10)} "
                     f"{_fmt(v['present_s'], 13)}  {said}" + (f"  ({'; '.join(notes)})" if notes else ""))
    for vid in rep["presence"]["never_seen"]:
        lines.append(f"  {vid:<18} {'-':>10} {'-':>10} {'-':>13}  in the scenario, never in the recording")
    for ch_t in rep["presence"]["topology_changes"][1:]:
        lines.append(f"  topology at {ch_t['t_s']:g} s: "
                     + "; ".join(f"{k} hears {', '.join(v) or 'nobody'}" for k, v in ch_t["hears"].items()))
    after = co["after_s"]
    lines += [
        "",
        "coordination error   over [s]        initial      final   settle<1 [s]  settle<0.1 [s]"
        f"  max t>={after:g}",
    ]
    for name, p in co["pairs"].items():
        if p["from_s"] is None:
            lines.append(f"  {name:<17}  never present together")
            continue
        span = f"{p['from_s']:g}-{p['to_s']:g}"
        lines.append(
            f"  {name:<17}  {span:<13} {_fmt(p['initial'], 9)} {_fmt(p['final'], 10)} "
            f"{_fmt(p['settle_1_s'], 14)} {_fmt(p['settle_0.1_s'], 15)} {_fmt(p['max_after'], 11)}"
        )
    lines.append(
        f"  {'worst pair':<17}  {'':<13} {'':>9} {_fmt(co['worst_final'], 10)} "
        f"{_fmt(co['worst_settle_1_s'], 14)} {_fmt(co['worst_settle_0.1_s'], 15)} "
        f"{_fmt(co['worst_max_after'], 11)}"
    )
    changed = any(v["joined_late"] or v["lost"] or v["gaps_s"] for v in pres.values())
    lines += [
        "",
        "fleet speed          mean gamma-dot over the last fifth "
        + ("of each vehicle's own time " if changed else "")
        + f"{sp['fleet_mean_gamma_dot_last_fifth']} vs v_L {sp['v_L']} "
        f"(ratio {sp['ratio_to_v_L']})",
    ]
    if changed:
        for vid, v in sp["per_vehicle"].items():
            w = sp["window_s"][vid]
            lines.append(f"  {vid:<18} {_fmt(v, 10)}  over {w[0]:g}-{w[1]:g} s")
    lines += [
        "",
        f"path error (t >= {rep['path']['after_s']:g} s)   max CG-to-path [m]   max |e| [m]",
    ]
    for vid, p in rep["path"]["vehicles"].items():
        notes = []
        if p["from_s"] is None:
            notes.append(f"gone at {pres[vid]['last_s']:g} s")
        elif p["from_s"] > after + 1e-9:
            notes.append(f"from {p['from_s']:g} s")
        if p["path"] == "recorded path points":
            notes.append("path: its recorded path points")
        elif p["path"] is None:
            notes.append("path unknown")
        lines.append(
            f"  {vid:<21} {_fmt(p['cg_distance_max_after_m'], 18)} {_fmt(p['e_norm_max_after_m'], 13)}"
            + (f"  ({'; '.join(notes)})" if notes else "")
        )
    lines += _format_navigation(rep)
    d = ch["delay_s"]
    drops = ", ".join(f"{k} {v}" for k, v in ch["dropped"].items()) or "none"
    lines += [
        "",
        f"channel              {ch['frames_sent']} frames sent, {ch['fates']} fates: "
        f"{ch['delivered']} delivered, dropped: {drops}",
        f"                     delivery ratio {ch['delivery_ratio']}, delay p50 {d['p50']} s, "
        f"p99 {d['p99']} s, max {d['max']} s",
    ]
    mac = ch.get("mac", {})
    if mac.get("kind") == "tdma":
        lines.append(f"  mac tdma: slot {mac['slot_s']} s ({'computed' if mac['slot_computed'] else 'set'}), "
                     f"cycle {mac['cycle_s']} s, modem {mac['modem']}")
    elif mac.get("kind") == "slotted-aloha":
        lines.append(f"  mac slotted-aloha: slot {mac['slot_s']} s "
                     f"({'computed' if mac['slot_computed'] else 'set'}), modem {mac['modem']}")
    arq = ch.get("link_layer", {}).get("arq")
    if arq:
        o = arq["outcomes"]
        lines.append(f"  arq: {o['acked']} acked (mean {arq['mean_attempts_acked']} transmissions), "
                     f"{o['failed']} failed, {o['abandoned']} abandoned; "
                     f"{arq['repetitions']} fates of repetitions, {arq['acks']} acks "
                     f"({arq['acks_delivered']} delivered)")
    frag = ch.get("link_layer", {}).get("fragmentation")
    if frag:
        lines.append(f"  fragmentation: {frag['fragment_fates']} fragment fates, "
                     f"{frag['messages_received']} messages received whole")
    if ch.get("energy_j"):
        lines.append("  energy [J]: " + ", ".join(f"{k} {v}" for k, v in ch["energy_j"].items()))
    links = ch.get("per_link", {})
    if links:
        lines.append("  per link          fates  delivered  ratio  dropped")
        for name, lk in links.items():
            drops = ", ".join(f"{k} {v}" for k, v in sorted(lk["dropped"].items())) or "-"
            lines.append(f"  {name:<16} {lk['fates']:6d} {lk['delivered']:10d} "
                         f"{lk['delivery_ratio']:6} {drops}")
    bc = rep.get("broadcasts")
    if bc:
        ratio = f", {bc['traffic_ratio']:g} of periodic" if bc["traffic_ratio"] is not None else ""
        lo, mean = _fmt(bc["tx_interval_min_s"], 0).strip(), _fmt(bc["tx_interval_mean_s"], 0).strip()
        lines += ["", f"broadcasts           trigger {bc['trigger']}: {bc['frames_sent']} frames"
                  f" ({bc['tx_per_vehicle']:g} per vehicle{ratio}), inter-event min {lo} s, mean {mean} s"]
        lines.append("  vehicle             frames  periodic  min [s]   mean [s]")
        for vid, v in bc["per_vehicle"].items():
            lines.append(f"  {vid:<18} {v['frames']:7d} {_fmt(v['periodic_frames'], 9)} "
                         f"{_fmt(v['interval_min_s'], 8)} {_fmt(v['interval_mean_s'], 10)}")
    live = rep.get("live")
    if live:
        defects = live["fidelity_defects"]
        head = f"live run ({live['clock']}"
        if live["clock"] == "lockstep":
            head += f", {live['windows']} windows of up to {live['window_max_s']} s"
        head += ")"
        bad = ", ".join(f"{n} {FIDELITY[k]}" for k, n in defects.items() if n)
        lines += ["", f"{head}: fidelity defects: " + (bad + " (the run may differ from `shoal sim`)" if bad
                                                         else "none (every frame used at its arrival time)")]
        if live.get("ranges_unknown"):
            lines.append(f"  {live['ranges_unknown']} fates recorded without a range (netem had no nav of "
                         "the receiver or sender at the frame's time when it decided)")
        if live["clock"] == "paced":
            lines.append(f"  pacing jitter: {live['pacing_late_steps']} of {live['steps']} steps started "
                         "late on the wall clock (harmless: each step runs at its own simulation time)")
    if rep["rejected_in_file"]:
        lines.append(f"rejected payloads kept raw in the file: {rep['rejected_in_file']}")
    done = rep.get("completeness")
    if done and not done["complete"]:
        lines += ["", "INCOMPLETE: " + done["missing"][0], *(f"  also: {x}" for x in done["missing"][1:])]
    for vid, what in (done or {}).get("frames_touched", {}).items():
        for kind, label in (("no_fate", "no fate recorded"),
                            ("lost_to_recorder", "never reached the recorder")):
            if what.get(kind):
                ranges = ", ".join(f"#{a}" if a == b else f"#{a}-#{b}" for a, b in what[kind][:10])
                lines.append(f"  frames of {vid}, {label}: {ranges}")
    return "\n".join(lines)


def _format_navigation(rep: dict) -> list[str]:
    nav = rep.get("navigation")
    out: list[str] = []
    if not nav:
        return out
    after = nav["after_s"]
    navigating = {vid: v for vid, v in nav["vehicles"].items() if v["navigation"] != "truth"}
    if navigating:
        out += ["", f"navigation (t >= {after:g} s)    kind            RMS error [m]  max [m]  1-sigma [m]  "
                "fixes  ranges used/refused"]
    else:
        out.append("")
    for vid, v in navigating.items():
        out.append(f"  {vid:<18} {v['navigation']:<15} {_fmt(v['error_rms_after_m'], 13)} "
                   f"{_fmt(v['error_max_after_m'], 8)} {_fmt(v['sigma_mean_after_m'], 12)} "
                   f"{v['fixes_used']:6d}  {v['ranges_used']}/{v['ranges_rejected']}")
    if nav.get("coordination") and navigating:
        out.append(f"  coordination, true gamma beside estimated (max t >= {after:g} s, final):")
        for pair, c in nav["coordination"].items():
            out.append(f"    {pair:<16} true {_fmt(c['true_max_after'], 10)} {_fmt(c['true_final'], 10)}   "
                       f"estimated {_fmt(c['estimated_max_after'], 10)} {_fmt(c['estimated_final'], 10)}")
    for vid, c in nav.get("current", {}).items():
        est = c["estimate_final_mps"]
        out.append(f"  current met by {vid:<8} mean {_fmt(c['speed_mean_mps'], 6)} m/s towards "
                   f"{_fmt(c['direction_mean_deg'], 6)} deg (max {c['speed_max_mps']} m/s)"
                   + (f"; its estimate at the end {est} m/s, off by {c['estimate_error_final_mps']}"
                      if est is not None else ""))
    return out


def _coverage(rep: dict) -> str:
    """What the recording covers: "4 vehicles, 0-400 s; auv4 joined at 143 s; auv1 lost at 250 s"."""
    run, pres = rep["run"], rep["presence"]["vehicles"]
    changes = []
    for vid, v in pres.items():
        if v["joined_late"]:
            changes.append((v["first_s"], f"{vid} joined at {v['first_s']:g} s"))
        for a, b in v["gaps_s"]:
            changes.append((a, f"{vid} lost at {a:g} s, back at {b:g} s"))
        if v["lost"]:
            changes.append((v["last_s"], f"{vid} lost at {v['last_s']:g} s"))
    head = f"{len(run['vehicles'])} vehicles, {run['t_start_s']:g}-{run['t_end_s']:g} s"
    return "; ".join([head, *(text for _, text in sorted(changes))])


def _fmt(x, width: int) -> str:
    return f"{'-' if x is None else x:>{width}}"
