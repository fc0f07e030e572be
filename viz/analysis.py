"""Offline analysis of a run recording: the seed paper's metrics and more.

- Coordination errors gamma_i - gamma_j for every pair, on a common time grid,
  with settle times: the first time after which the error stays below 1 (0.1).
- Fleet speed: mean gamma-dot over the last fifth of the run, against v_L.
- Path error: distance from each CG to its path curve (the CG trails p_d(gamma)
  by d along body x, which is a shift in gamma, not a path error) and |e|.
- Channel: frames sent, fates delivered / dropped by reason, delay percentiles.

Works on any MCAP of the shoal layout (``viz.mcap_io``), including a truncated one.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from shoal import messages as m
from shoal import scenario as sc
from shoal.modems import tdma_slot_s
from shoal.paths import Path, build_path
from viz.mcap_io import Recording

SETTLE_THRESHOLDS = (1.0, 0.1)


@dataclass
class VehicleSeries:
    vid: str
    t_s: np.ndarray
    position_m: np.ndarray       # (N, 3)
    gamma: np.ndarray
    gamma_dot: np.ndarray
    e_norm_m: np.ndarray
    cg_path_m: np.ndarray = field(default_factory=lambda: np.empty(0))


@dataclass
class Analysis:
    scenario: sc.Scenario
    series: dict[str, VehicleSeries]
    t_s: np.ndarray                              # common grid
    pair_errors: dict[tuple[str, str], np.ndarray]
    report: dict


def settle_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First time after which |err| stays below ``threshold``; None if it never does."""
    above = np.flatnonzero(np.abs(err) >= threshold)
    if above.size == 0:
        return float(t[0]) if t.size else None
    last = above[-1]
    return float(t[last + 1]) if last + 1 < t.size else None


def distance_to_path(path: Path, p: np.ndarray, gamma: np.ndarray, window_m: float = 40.0,
                     coarse: int = 81, newton: int = 4) -> np.ndarray:
    """Distance from each point ``p[i]`` to the path curve near ``p_d(gamma[i])``.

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
        g = cand[np.arange(len(pb)), np.argmin(dist, axis=1)]
        for _ in range(newton):
            pd, pd1, pd2 = path.eval_array(g)
            diff = pd - pb
            phi = np.einsum("ij,ij->i", diff, pd1)
            dphi = np.einsum("ij,ij->i", pd1, pd1) + np.einsum("ij,ij->i", diff, pd2)
            step = np.where(dphi > 1e-12, phi / np.where(dphi > 1e-12, dphi, 1.0), 0.0)
            g = g - np.clip(step, -dg / 10, dg / 10)
        pd, _, _ = path.eval_array(g)
        out[lo:lo + block] = np.minimum(np.linalg.norm(pd - pb, axis=1), dist.min(axis=1))
    return out


def _series(rec: Recording) -> dict[str, VehicleSeries]:
    rows: dict[str, list[m.Nav]] = {}
    for _, nav in rec.of_type(m.Nav):
        rows.setdefault(nav.vehicle_id, []).append(nav)
    out = {}
    for vid, navs in rows.items():
        navs.sort(key=lambda n: n.t_ns)
        out[vid] = VehicleSeries(
            vid=vid,
            t_s=np.array([n.t_ns for n in navs], dtype=float) * 1e-9,
            position_m=np.array([n.position_m for n in navs]),
            gamma=np.array([n.gamma for n in navs]),
            gamma_dot=np.array([n.gamma_dot for n in navs]),
            e_norm_m=np.array([n.e_norm_m for n in navs]),
        )
    return out


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if x.size else None


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def analyze(rec: Recording, after_s: float = 300.0) -> Analysis:
    if rec.scenario is None:
        raise ValueError("recording has no scenario.json attachment: not a shoal run file")
    scn = sc.from_raw(rec.scenario)
    series = _series(rec)
    if not series:
        raise ValueError("recording holds no nav messages")
    order = [v.id for v in scn.vehicle if v.id in series] + sorted(
        set(series) - {v.id for v in scn.vehicle}
    )
    vcfg = {v.id: v for v in scn.vehicle}

    # Common time grid: the overlap of all vehicles, at the first vehicle's samples.
    t0 = max(s.t_s[0] for s in series.values())
    t1 = min(s.t_s[-1] for s in series.values())
    ref = series[order[0]].t_s
    grid = ref[(ref >= t0) & (ref <= t1)]
    gam = {vid: np.interp(grid, series[vid].t_s, series[vid].gamma) for vid in order}
    pairs = {(a, b): gam[a] - gam[b] for a, b in itertools.combinations(order, 2)}

    coord_pairs = {}
    for (a, b), err in pairs.items():
        coord_pairs[f"{a}-{b}"] = {
            "initial": _r(err[0]),
            "final": _r(err[-1], 6),
            **{f"settle_{thr:g}_s": _r(settle_time(grid, err, thr), 2) for thr in SETTLE_THRESHOLDS},
        }
    worst = np.max(np.abs(np.stack(list(pairs.values()))), axis=0) if pairs else np.zeros_like(grid)
    coordination = {
        "pairs": coord_pairs,
        "worst_final": _r(worst[-1]) if worst.size else None,
        **{f"worst_settle_{thr:g}_s": _r(settle_time(grid, worst, thr), 2)
           for thr in SETTLE_THRESHOLDS},
    }

    # Fleet speed over the last fifth: gamma covered over time taken, which is the
    # exact time average of the piecewise-constant gamma-dot (averaging the 10 Hz
    # samples of gamma-dot instead would alias with the broadcast hold).
    v_L = scn.fleet.speed
    speeds = {}
    for vid in order:
        s = series[vid]
        i0 = int(np.searchsorted(s.t_s, s.t_s[0] + 0.8 * (s.t_s[-1] - s.t_s[0])))
        i0 = min(i0, len(s.t_s) - 2) if len(s.t_s) > 1 else 0
        dt = s.t_s[-1] - s.t_s[i0]
        speeds[vid] = float((s.gamma[-1] - s.gamma[i0]) / dt) if dt > 0 else float(s.gamma_dot[-1])
    fleet_speed = float(np.mean(list(speeds.values())))

    # Path errors.
    path_report = {}
    for vid in order:
        s = series[vid]
        cfg = vcfg.get(vid)
        if cfg is None:
            continue
        path = build_path(scn.paths[cfg.path], cfg.path_offset_m)
        s.cg_path_m = distance_to_path(path, s.position_m, s.gamma)
        late = s.t_s >= after_s
        path_report[vid] = {
            "cg_distance_final_m": _r(s.cg_path_m[-1]),
            "cg_distance_max_after_m": _r(s.cg_path_m[late].max()) if late.any() else None,
            "e_norm_final_m": _r(s.e_norm_m[-1], 6),
            "e_norm_max_after_m": _r(s.e_norm_m[late].max(), 6) if late.any() else None,
        }

    # Channel.
    events = [ev for _, ev in rec.of_type(m.ChannelEvent)]
    delivered = [ev for ev in events if ev.fate == "delivered"]
    dropped: dict[str, int] = {}
    for ev in events:
        if ev.fate == "dropped":
            dropped[ev.reason or "unknown"] = dropped.get(ev.reason or "unknown", 0) + 1
    delays = np.array([(ev.t_rx_ns - ev.t_tx_ns) * 1e-9 for ev in delivered])
    frames_sent = sum(1 for _ in rec.of_type(m.AcommsTx))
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
    mac = scn.channel.mac
    channel["mac"] = {"kind": mac.kind, "modem": scn.channel.modem.preset}
    if mac.kind == "tdma":
        slot = tdma_slot_s(scn.channel)
        channel["mac"] |= {"slot_s": _r(slot), "cycle_s": _r(slot * len(scn.vehicle)),
                           "slot_computed": mac.slot_s is None}

    duration = float(grid[-1] - grid[0]) if grid.size else 0.0
    report = {
        "run": {
            "fleet": scn.fleet.name,
            "law": scn.coordination.law,
            "seed": scn.seed,
            "vehicles": order,
            "duration_s": _r(duration, 3),
            "truncated": rec.truncated,
            **{k: v for k, v in rec.metadata.get("shoal", {}).items()
               if k in ("version", "git_revision", "tool")},
        },
        "coordination": coordination,
        "speed": {
            "v_L": v_L,
            "fleet_mean_gamma_dot_last_fifth": _r(fleet_speed, 5),
            "ratio_to_v_L": _r(fleet_speed / v_L, 5),
            "per_vehicle": {k: _r(v, 5) for k, v in speeds.items()},
        },
        "path": {"after_s": after_s, "vehicles": path_report},
        "channel": channel,
        "live": _live(rec),
        "rejected_in_file": dict(rec.rejected),
    }
    return Analysis(scn, series, grid, pairs, report)


FIDELITY = {   # counter -> what it means; any of them above zero changed a result
    "frames_used_late": "frames used after their arrival time",
    "released_late": "deliveries released after their arrival time",
    "submitted_late": "fates decided before a frame that could change them had come",
}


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
    }
    if windows:
        out["windows"] = len(windows)
        out["window_max_s"] = _r(max(w.t1_ns - w.t0_ns for w in windows) * 1e-9, 3)
    return out


def _by_range(ranged: list[tuple[float, bool]], bins: int = 8) -> list[dict]:
    """Delivery ratio in range bins (equal width over the ranges seen)."""
    if not ranged:
        return []
    r = np.array([x for x, _ in ranged])
    ok = np.array([y for _, y in ranged], dtype=float)
    lo, hi = float(r.min()), float(r.max())
    if hi - lo < 1e-9:
        return [{"range_m": [_r(lo, 1), _r(hi, 1)], "fates": int(r.size), "delivery_ratio": _r(ok.mean())}]
    edges = np.linspace(lo, hi, bins + 1)
    idx = np.clip(np.searchsorted(edges, r, side="right") - 1, 0, bins - 1)
    out = []
    for b in range(bins):
        sel = idx == b
        if sel.any():
            out.append({"range_m": [_r(edges[b], 1), _r(edges[b + 1], 1)], "fates": int(sel.sum()),
                        "delivery_ratio": _r(ok[sel].mean())})
    return out


def format_report(rep: dict) -> str:
    """Human-readable summary of ``Analysis.report``."""
    run, co, sp, ch = rep["run"], rep["coordination"], rep["speed"], rep["channel"]
    lines = [
        f"run      fleet {run['fleet']}  law {run['law']}  seed {run['seed']}  "
        f"{len(run['vehicles'])} vehicles  {run['duration_s']} s"
        + ("  (TRUNCATED file: analysed what was recovered)" if run["truncated"] else ""),
        "",
        "coordination error   initial    final   settle<1 [s]  settle<0.1 [s]",
    ]
    for name, p in co["pairs"].items():
        lines.append(
            f"  {name:<17} {_fmt(p['initial'], 9)} {_fmt(p['final'], 8)} "
            f"{_fmt(p['settle_1_s'], 14)} {_fmt(p['settle_0.1_s'], 15)}"
        )
    lines.append(
        f"  {'worst pair':<17} {'':>9} {_fmt(co['worst_final'], 8)} "
        f"{_fmt(co['worst_settle_1_s'], 14)} {_fmt(co['worst_settle_0.1_s'], 15)}"
    )
    lines += [
        "",
        f"fleet speed          mean gamma-dot over the last fifth "
        f"{sp['fleet_mean_gamma_dot_last_fifth']} vs v_L {sp['v_L']} "
        f"(ratio {sp['ratio_to_v_L']})",
        "",
        f"path error (t >= {rep['path']['after_s']:g} s)   max CG-to-path [m]   max |e| [m]",
    ]
    for vid, p in rep["path"]["vehicles"].items():
        lines.append(
            f"  {vid:<21} {_fmt(p['cg_distance_max_after_m'], 18)} {_fmt(p['e_norm_max_after_m'], 13)}"
        )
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
    links = ch.get("per_link", {})
    if links:
        lines.append("  per link          fates  delivered  ratio  dropped")
        for name, lk in links.items():
            drops = ", ".join(f"{k} {v}" for k, v in sorted(lk["dropped"].items())) or "-"
            lines.append(f"  {name:<16} {lk['fates']:6d} {lk['delivered']:10d} "
                         f"{lk['delivery_ratio']:6} {drops}")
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
        if live["clock"] == "paced":
            lines.append(f"  pacing jitter: {live['pacing_late_steps']} of {live['steps']} steps started "
                         "late on the wall clock (harmless: each step runs at its own simulation time)")
    if rep["rejected_in_file"]:
        lines.append(f"rejected payloads kept raw in the file: {rep['rejected_in_file']}")
    return "\n".join(lines)


def _fmt(x, width: int) -> str:
    return f"{'-' if x is None else x:>{width}}"
