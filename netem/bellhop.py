"""BELLHOP propagation tables (``channel.propagation = "bellhop"``), through ``pelagic``.

``pelagic`` (GPL-3.0-or-later, the ``bellhop`` extra) runs BELLHOP in-process. At load,
for the frequency of the modem's carrier (``shoal.ocean.frequency_khz``), one arrivals
run over a regular grid of (source depth, receiver depth, horizontal range) gives, in
every cell, every eigenray's amplitude and delay. Reduced per cell to:

- ``tl_db``: transmission loss of the arrivals' summed power (incoherent: a modem's
  band, kilohertz wide, averages the phase interference of the paths over frequency);
- ``delay_s``: the first arrival's travel time;
- ``spread_s``: the power-weighted RMS delay spread; ``arrivals``: how many paths come
  within 10 dB of the strongest;
- ``in_window``: the share of the power arriving within the modem's
  ``multipath_tolerance_ms`` from the first significant arrival (the one the receiver
  locks on).

The delay-spread model: what the receiver's equaliser (or FSK dwell) spans is signal;
what comes before or after is inter-symbol interference, counted as noise. With P the received
power, f its share in the window and N the noise::

    SNR = 10 log10( f P / (N + (1 - f) P) )

so a spread within the tolerance changes nothing (f = 1), and a channel whose late
arrivals carry as much power as the early ones cannot exceed 0 dB whatever the source
level (the floor an unequalised receiver meets in reverberant shallow water).

A cell no ray reaches (a shadow zone) has no arrivals: its loss is ``NO_SOUND_DB``
(every frame there is lost to bit errors) and its delay the straight line's at the
profile's mean speed. Per frame the channel interpolates the table trilinearly
(``Table.lookup``): closer than the first range cell it takes that cell's values, beyond
``max_range_m`` nothing arrives (``out_of_range``); depths are clamped to the grid.

Tables are cached on disk (``$SHOAL_CACHE_DIR/bellhop``, default
``~/.cache/shoal/bellhop``), keyed by the SHA-256 of everything they depend on: the
BELLHOP case (profile, floor, bottom, surface, frequency, grid, beams), the modem's
tolerance, pelagic's version and this module's ``TABLE_VERSION``. A table is the same
array, bit for bit, whether built or read back: ``shoal sim`` and a live ``shoal netem``
decide the same fates from it.

The table is a 2-D (range, depth) slice: with ``[ocean.bathymetry]`` it is the transect's,
from its origin; a link elsewhere uses it at the link's horizontal range (exact for a
source at the transect's start, an approximation elsewhere).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from netem import physics
from shoal.config import ScenarioError
from shoal.ocean import BELLHOP_EXTRA, OceanCfg, check_band, frequency_khz

TABLE_VERSION = 1
NO_SOUND_DB = 300.0            # the loss of a cell no ray reaches
SIGNIFICANT_DB = 10.0          # an arrival within this of the strongest is significant
QUANTITIES = ("tl_db", "delay_s", "spread_s", "arrivals", "in_window")


def cache_dir() -> Path:
    root = os.environ.get("SHOAL_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "shoal") / "bellhop"


def _pelagic():
    try:
        import pelagic
    except ImportError:
        raise ScenarioError("channel.propagation", f"'bellhop' {BELLHOP_EXTRA}") from None
    return pelagic


# -- the BELLHOP case ----------------------------------------------------------------------

def profile_points(ocean: OceanCfg) -> list[tuple[float, float]]:
    """(depth, c) from the surface to the deepest floor: the table's sound speeds, or the
    temperatures through Mackenzie / TEOS-10, cut (interpolated) at the floor, the last
    value held below the table's last depth."""
    p, floor = ocean.profile, ocean.max_depth_m
    if p.c_mps is not None:
        cs = list(p.c_mps)
    else:
        sal = p.salinity_psu if isinstance(p.salinity_psu, list) else [p.salinity_psu] * len(p.depth_m)
        speed = physics.mackenzie_mps if p.model == "mackenzie" else \
            (lambda t, s, d: physics.teos10_mps(t, s, d, p.latitude_deg))
        cs = [speed(t, s, d) for t, s, d in zip(p.temperature_c, sal, p.depth_m, strict=True)]
    pts = [(float(d), float(c)) for d, c in zip(p.depth_m, cs, strict=True) if d < floor]
    # the floor above the table's end: interpolate there
    c_floor = float(np.interp(floor, p.depth_m, cs)) if len(pts) < len(p.depth_m) else pts[-1][1]
    pts.append((floor, c_floor))
    return pts


@dataclass(frozen=True)
class Grid:
    source_depths: np.ndarray
    receiver_depths: np.ndarray
    ranges: np.ndarray


def grid(ocean: OceanCfg) -> Grid:
    """Depths from 0.5 m below the surface to 0.5 m above the deepest floor (a source on the
    pressure-release surface radiates nothing), every ``depth_step_m`` or less; ranges every
    ``range_step_m`` from one step out to ``max_range_m``."""
    t, floor = ocean.table, ocean.max_depth_m
    top, bottom = min(0.5, floor / 4), floor - min(0.5, floor / 4)
    nz = max(2, math.ceil((bottom - top) / t.depth_step_m) + 1)
    z = np.linspace(top, bottom, nz)
    nr = max(2, round(t.max_range_m / t.range_step_m))
    r = np.linspace(t.max_range_m / nr, t.max_range_m, nr)
    return Grid(z, z, r)


def case_document(ocean: OceanCfg, f_khz: float, g: Grid | None = None, run: str = "arrivals") -> dict:
    """The pelagic (BELLHOP JSON v2) case of ``ocean`` at ``f_khz`` over grid ``g``."""
    g = g or grid(ocean)
    b = ocean.bottom
    bottom = {"type": "halfspace", "cp": b.c_mps, "rho": b.density_gcc, "ap": b.attenuation_db_per_wavelength}
    if ocean.bathymetry is not None:
        pts = ocean.transect()
        if pts[0][0] > 0:
            pts.insert(0, (0.0, pts[0][1]))
        if pts[-1][0] < g.ranges[-1] * 1.02:
            pts.append((float(g.ranges[-1]) * 1.02 + 1.0, pts[-1][1]))
        bottom["shape"] = {"points": [[float(r), float(d)] for r, d in pts]}
    return {
        "pelagic": 2, "model": "bellhop", "title": "shoal", "frequency": f_khz * 1e3,
        "interpolation": "c_linear", "attenuation": {"volume": "thorp"},
        "media": [{"to": ocean.max_depth_m, "ssp": [[d, c] for d, c in profile_points(ocean)]}],
        "surface": ocean.surface, "bottom": bottom,
        "source": {"depth": [float(z) for z in g.source_depths]},
        "receivers": {"depth": [float(z) for z in g.receiver_depths],
                      "range": {"from": float(g.ranges[0]), "to": float(g.ranges[-1]),
                                "count": len(g.ranges)}},
        "bellhop": {"run": run, "beam": "geometric_hat_cartesian",
                    "angles": {"from": -89.0, "to": 89.0, "count": ocean.table.beams},
                    "box": {"depth": ocean.max_depth_m * 1.01 + 1.0, "range": float(g.ranges[-1]) * 1.05}},
    }


def run_case(doc: dict):
    """Run a pelagic case (its warnings, e.g. about beams leaving the box, are not ours)."""
    pelagic = _pelagic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pelagic.PelagicWarning)
        return pelagic.bellhop.Case.from_dict(doc).run()


# -- the table --------------------------------------------------------------------------

class Table:
    """The reduced arrivals on the grid, and the per-frame lookup."""

    def __init__(self, key: str, f_khz: float, g: Grid, arrays: dict[str, np.ndarray],
                 build_s: float = 0.0, cached: bool = False) -> None:
        self.key, self.frequency_khz, self.grid = key, f_khz, g
        self.arrays = arrays
        self.build_s, self.cached = build_s, cached
        z, r = g.source_depths, g.ranges
        self._z0, self._dz, self._nz = float(z[0]), float(z[1] - z[0]), len(z)
        self._r0, self._dr, self._nr = float(r[0]), float(r[1] - r[0]), len(r)
        self.max_range_m = float(r[-1])
        # what a frame needs, per cell: loss of the in-window power, the late power as a gain
        # (linear), first arrival: one tuple per cell in a flat list (a list read beats a numpy
        # scalar 5x, and one tuple for the three beats three lists)
        tl, frac = arrays["tl_db"], arrays["in_window"]
        with np.errstate(divide="ignore"):
            tl_in = np.where(frac > 0, tl - 10 * np.log10(np.maximum(frac, 1e-300)), NO_SOUND_DB)
        isi = np.where(tl < NO_SOUND_DB, 10 ** (-tl / 10) * (1 - frac), 0.0)
        self._cells = list(zip(tl_in.ravel().tolist(), isi.ravel().tolist(),
                               arrays["delay_s"].ravel().tolist(), strict=True))

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def lookup(self, zs: float, zr: float, r: float) -> tuple[float, float, float] | None:
        """(in-window loss dB, late power gain (linear), first arrival s) at source depth
        ``zs``, receiver depth ``zr``, horizontal range ``r``: trilinear; None beyond the
        table's range."""
        if r > self.max_range_m:
            return None
        nz, nr = self._nz, self._nr
        fi = (zs - self._z0) / self._dz
        fi = 0.0 if fi < 0.0 else (nz - 1.0 if fi > nz - 1.0 else fi)
        fj = (zr - self._z0) / self._dz
        fj = 0.0 if fj < 0.0 else (nz - 1.0 if fj > nz - 1.0 else fj)
        fk = (r - self._r0) / self._dr
        fk = 0.0 if fk < 0.0 else fk
        i, j, k = int(fi), int(fj), int(fk)
        if i >= nz - 1:
            i = nz - 2
        if j >= nz - 1:
            j = nz - 2
        if k >= nr - 1:
            k = nr - 2
        a, b, c = fi - i, fj - j, fk - k
        w000 = (1 - a) * (1 - b)
        w010 = (1 - a) * b
        w100 = a * (1 - b)
        w110 = a * b
        base = (i * nz + j) * nr + k
        o01, o10 = nr, nz * nr
        o11 = o10 + o01
        cells = self._cells
        p, q = cells[base], cells[base + 1]                  # (in-window loss, late gain, delay)
        s_, t_ = cells[base + o01], cells[base + o01 + 1]
        u, v = cells[base + o10], cells[base + o10 + 1]
        x, y = cells[base + o11], cells[base + o11 + 1]
        d = 1.0 - c
        w000, w010, w100, w110 = w000 * d, w010 * d, w100 * d, w110 * d
        c000, c010, c100, c110 = (1 - a) * (1 - b) * c, (1 - a) * b * c, a * (1 - b) * c, a * b * c
        return (w000 * p[0] + c000 * q[0] + w010 * s_[0] + c010 * t_[0] + w100 * u[0] + c100 * v[0]
                + w110 * x[0] + c110 * y[0],
                w000 * p[1] + c000 * q[1] + w010 * s_[1] + c010 * t_[1] + w100 * u[1] + c100 * v[1]
                + w110 * x[1] + c110 * y[1],
                w000 * p[2] + c000 * q[2] + w010 * s_[2] + c010 * t_[2] + w100 * u[2] + c100 * v[2]
                + w110 * x[2] + c110 * y[2])


def reduce_arrivals(arrivals, g: Grid, f_khz: float, tolerance_s: float | None,
                    c_mean: float) -> dict[str, np.ndarray]:
    """Per cell: loss, first arrival, RMS spread, significant arrivals, in-window share."""
    ns, nz, nr = len(g.source_depths), len(g.receiver_depths), len(g.ranges)
    a = arrivals
    n_rx = len(a.ranges_m)
    per_source = np.diff(a.receiver_offset).astype(np.intp)
    src = np.repeat(np.arange(ns), per_source)
    zi = np.clip(np.searchsorted(g.receiver_depths, a.depths_m - 1e-6), 0, nz - 1)
    ri = np.clip(np.searchsorted(g.ranges, a.ranges_m - 1e-6), 0, nr - 1)
    cell = (src * nz + zi) * nr + ri                           # receiver -> flat cell index
    counts = np.diff(a.arrival_offset).astype(np.intp)
    rx = np.repeat(np.arange(n_rx), counts)
    w = 2 * math.pi * f_khz * 1e3
    amp = a.amplitude.astype(np.float64) * np.exp(w * a.attenuation_time_s.astype(np.float64))
    power = amp * amp
    tt = a.travel_time_s.astype(np.float64)
    total = np.bincount(rx, power, minlength=n_rx)
    first = np.full(n_rx, np.inf)
    np.minimum.at(first, rx, tt)
    strongest = np.zeros(n_rx)
    np.maximum.at(strongest, rx, power)
    rel = tt - first[rx]
    # the receiver locks on the first significant arrival: its window starts there
    sig_mask = power >= strongest[rx] * 10 ** (-SIGNIFICANT_DB / 10)
    lock = np.full(n_rx, np.inf)
    np.minimum.at(lock, rx[sig_mask], tt[sig_mask])
    after_lock = tt - lock[rx]
    heard = total > 0
    safe = np.where(heard, total, 1.0)
    mean = np.bincount(rx, power * rel, minlength=n_rx) / safe
    var = np.bincount(rx, power * rel * rel, minlength=n_rx) / safe - mean * mean
    sig = np.bincount(rx, sig_mask, minlength=n_rx)
    inwin = np.ones(n_rx) if tolerance_s is None else \
        np.bincount(rx, power * ((after_lock >= 0) & (after_lock <= tolerance_s)), minlength=n_rx) / safe

    out = {k: np.zeros(ns * nz * nr) for k in QUANTITIES}
    with np.errstate(divide="ignore"):
        out["tl_db"][cell] = np.where(heard, -10 * np.log10(safe), NO_SOUND_DB)
    zs = g.source_depths[src]
    straight = np.hypot(a.ranges_m, a.depths_m - zs) / c_mean
    out["delay_s"][cell] = np.where(heard & np.isfinite(first), first, straight)
    out["spread_s"][cell] = np.where(heard, np.sqrt(np.maximum(var, 0.0)), 0.0)
    out["arrivals"][cell] = np.where(heard, sig, 0)
    out["in_window"][cell] = np.where(heard, inwin, 0.0)
    return {k: v.reshape(ns, nz, nr) for k, v in out.items()}


def table_key(ocean: OceanCfg, modem) -> tuple[str, dict, float]:
    f = frequency_khz(ocean, modem)
    doc = case_document(ocean, f)
    pelagic = _pelagic()
    blob = json.dumps({"case": doc, "tolerance_ms": modem.multipath_tolerance_ms,
                       "pelagic": pelagic.__version__, "table": TABLE_VERSION},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest(), doc, f


_MEMO: dict[str, Table] = {}


def channel_table(cfg, ocean: OceanCfg | None, log=None) -> Table:
    """The table a ``ChannelCfg`` with ``propagation = "bellhop"`` asks for; ``ScenarioError``
    naming the key when it cannot have one (no ocean, no SNR chain, a carrier outside the
    band the table is built for: e.g. ``shoal channel set channel.modem=...`` live)."""
    if ocean is None:
        raise ScenarioError("channel.propagation", "'bellhop' needs an [ocean] section in the scenario")
    if cfg.snr is None:
        raise ScenarioError("channel.propagation", "'bellhop' needs the [channel.snr] chain")
    check_band(ocean, cfg.modem, key="channel.modem.center_khz" if ocean.table.frequency_khz is not None
               else "ocean.table.frequency_khz")
    return table_for(ocean, cfg.modem, log=log)


def table_for(ocean: OceanCfg, modem, *, use_cache: bool = True, log=None) -> Table:
    """The table of ``ocean`` for ``modem``: from this process's memo, the disk cache, or
    built (then cached). ``log(text)``: progress for a build."""
    key, doc, f = table_key(ocean, modem)
    if use_cache and key in _MEMO:
        return _MEMO[key]
    g = grid(ocean)
    path = cache_dir() / f"{key[:32]}.npz"
    t0 = time.perf_counter()
    if use_cache and path.exists():
        try:
            with np.load(path) as z:
                arrays = {k: np.array(z[k]) for k in QUANTITIES}
            table = Table(key, f, g, arrays, time.perf_counter() - t0, cached=True)
            _MEMO[key] = table
            return table
        except (OSError, ValueError, KeyError):
            pass                        # a damaged file: build again
    if log is not None:
        log(f"netem: building the BELLHOP table ({len(g.source_depths)} x {len(g.receiver_depths)} depths, "
            f"{len(g.ranges)} ranges to {g.ranges[-1]:g} m, {f:g} kHz)")
    result = run_case(doc)
    pts = profile_points(ocean)
    c_mean = float(np.mean([c for _, c in pts]))
    tol = None if modem.multipath_tolerance_ms is None else modem.multipath_tolerance_ms / 1e3
    arrays = reduce_arrivals(result.arrivals, g, f, tol, c_mean)
    table = Table(key, f, g, arrays, time.perf_counter() - t0, cached=False)
    if use_cache:
        _store(path, arrays)
    _MEMO[key] = table
    return table


def _store(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write atomically: a live netem and a sim may build the same table at once."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except OSError:
        Path(tmp).unlink(missing_ok=True)
