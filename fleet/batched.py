"""The batched engine: the vehicles of many runs stepped at once, numpy across runs.

A sweep runs one scenario many times with different parameters. The scalar engine
(``fleet.trace.collect``) steps one vehicle at a time in Python, ~27 us a vehicle-step;
here every vehicle of every run is a *lane* of a few numpy arrays, and one step of the
whole batch is a few hundred array operations whatever the number of lanes.

Bit-faithful by construction where it can be: the vehicle's arithmetic is the scalar
engine's own code run on arrays. ``agents.dynamics.rhs`` / ``rk4_step`` and
``agents.control.path_following`` / ``Helix.eval`` / ``dynamics.normalise`` are called
(the last three as copies of the same bytecode whose ``math`` is numpy's: ``np.sqrt``,
``np.cos`` and ``np.sin`` give the same doubles as libm's here, measured), so every
lane does the same floating-point operations in the same order as its scalar vehicle.
What is loop- or branch-shaped in the scalar code is written again here, term by term:
the neighbour bookkeeping (``Coordinator``: the latest frame of each neighbour, who is
active), the nav grid and its quantisation, and the channel (``netem.channel``/
``netem.loss``: the same counter-based draws, the same order of fates). The coordination law
and the broadcast trigger are the vehicle's plugins' own vectorised forms (their ``batch``
classmethod, ``shoal.plugins``; the built-ins' sum over the active neighbours in the order
they were first heard, the broadcast grid and its jitter, the event trigger's estimator).
tests/sim/test_batched.py holds every run equal to its scalar run: gamma and positions
within 1e-9 over 1000 s of the paper, every fate identical.

Supported: every law and trigger with a vectorised form (the built-ins have one), the
paper's path-following controller, helix and line paths, any fleet and hears-map, broadcast
offsets and jitter, any model parameters and gains, and of the channel (all but the link
layer, ARQ and fragmentation): a fixed latency, propagation off, at a constant sound speed,
at a sound speed of depth (Mackenzie, TEOS-10: memoised to 0.1 m as the channel does) or
through a BELLHOP table (delay, in-window loss and late arrivals per link,
``netem.bellhop.Table.lookup``), ``max_range_m``, periodic and windowed outages (fleet-wide
or per link), Bernoulli and Gilbert-Elliott burst losses, any modem: its time on air (a
frame arrives at latency + travel + airtime; a modem still on air refuses the next frame,
``modem_busy``; a frame longer than the modem's is ``too_long``), and the SNR chain
(``channel.snr``: level, noise, SNR -> BER -> PER by the formula or the modem's measured
curve; ``bit_errors``, the level and PER computed per link by the scalar engine's own float
code, ``netem.loss.LinkBudget``), the MAC (``netem.mac``: ALOHA, slotted ALOHA, TDMA; a
frame waiting for its slot ``superseded`` by a newer one), half-duplex modems and collisions
(``netem.interference``: ``drop``, or ``sinr``, the interferers' power summed into the noise
of the bit-error draw in the order they arrived; within ``interference_range_m``). Fates
decided at arrival (``half_duplex``, ``superseded``, ``collision``, SINR ``bit_errors``)
wait, as in netem, for the tick that releases them (``AcousticChannel.final_horizon_ns``):
each reception is released, and its fate decided, at the first step whose tick is at or past
its arrival less the channel's finality lag; a reception released after the run's last tick
has no fate, as in the scalar run. Per link and per reception the channel's few branchy
parts run as Python loops over the frames of the step (BELLHOP lookups, PERs, burst chains,
collisions), the rest as array operations. ``unsupported`` names what is not (the scalar
engine runs it).

A run that diverges (a state beyond ``agents.vehicle.LIMITS``) stops alone: its trace
carries ``error`` (the line ``DivergedError`` says) and what it recorded until then.
"""

from __future__ import annotations

import math
import time
import types
from bisect import bisect_left
from dataclasses import dataclass

import numpy as np

from agents import control, dynamics
from agents import navigation as navigation_mod
from agents.vehicle import LIMITS, DivergedError, Vehicle
from fleet.trace import Fate, Trace, nav_times
from netem.channel import sound_speed_mps
from netem.loss import LinkBudget
from shoal import paths as shoal_paths
from shoal import scenario as sc
from shoal.clock import s_to_ns
from shoal.frame import FRAME_BYTES
from shoal.modems import aloha_slot_s, tdma_slot_s
from shoal.plugins import label, vectorised
from shoal.rng import name_key, stream_base, uniform2_at, uniform_at
from shoal.rng import uniform2_at_array as _uniform2_at
from shoal.rng import uniform_at_array as _uniform_at


# -- the scalar code, run on arrays -----------------------------------------------------
def _libm(fn, nin: int = 1):
    """``fn`` of ``math`` (libm) elementwise, as a float64 array: where numpy's own ufunc is not
    libm's. numpy 2's log, arctan2 and arcsin take SIMD paths on AVX-512 machines (measured on
    this one: log differs from libm's in the last bit at 36 of 100 000 points, arctan2 at 7.8 %,
    arcsin at 8.3 %; sqrt, sin and cos at none), and a lane must do what its scalar vehicle does."""
    ufunc = np.frompyfunc(fn, nin, 1)

    def call(*args):
        out = ufunc(*args)
        return np.asarray(out, dtype=np.float64) if isinstance(out, np.ndarray) else float(out)

    return call


_log, _atan2, _asin = _libm(math.log), _libm(math.atan2, 2), _libm(math.asin)
_np_math = types.SimpleNamespace(sqrt=np.sqrt, cos=np.cos, sin=np.sin, log=_log, pi=np.pi)


def _on_arrays(fn, **names):
    """``fn``'s own bytecode with ``math`` bound to numpy: the same operations, elementwise
    (``names``: other globals it calls, bound to their array forms)."""
    return types.FunctionType(fn.__code__, {**fn.__globals__, "math": _np_math, **names}, fn.__name__,
                              fn.__defaults__, fn.__closure__)


_path_following = _on_arrays(control.path_following)
_normalise = _on_arrays(dynamics.normalise)
# in moving water (a constant current): dynamics.step_current, its normalise on arrays
_step_current = _on_arrays(dynamics.step_current, normalise=_normalise)
# dead reckoning (agents.navigation): the DVL's velocity rotated to NED, the estimate's attitude
_horizontal_velocity = _on_arrays(navigation_mod.horizontal_velocity)
_quat_from_rpy = _on_arrays(dynamics.quat_from_rpy)


def _normal_pair(base: np.ndarray, k: np.ndarray):
    """``agents.navigation.normal_pair`` elementwise: Box-Muller on the same 64-bit draws."""
    u1, u2 = _uniform2_at(base, k)
    r = np.sqrt(-2.0 * _log(1.0 - u1))
    return r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)


def _rpy_from_quat(qw, qx, qy, qz):
    """``dynamics.rpy_from_quat`` elementwise (its clamp of asin's argument as numpy's clip)."""
    roll = _atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = _asin(np.clip(2 * (qw * qy - qz * qx), -1.0, 1.0))
    yaw = _atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw
_helix_eval = _on_arrays(shoal_paths.Helix.eval)
_line_eval = shoal_paths.Line.eval
_rhs, _rk4_step = dynamics.rhs, dynamics.rk4_step


@dataclass(slots=True)
class BatchHeard:
    """What a vectorised law is given of the lanes it decides (``shoal.plugins``; arrays of
    shape (slots, lanes), slot j of a lane its j-th neighbour in the scenario's ``hears``):
    whether that neighbour is active now, the latest frame's gamma, stamp and arrival time,
    and ``order[i]``, the slot of each lane's i-th neighbour in the order first heard (the
    order in which the scalar law sums them)."""

    active: np.ndarray
    gamma: np.ndarray
    t_stamp_ns: np.ndarray
    t_rx_ns: np.ndarray
    order: np.ndarray

    def take(self, sel) -> BatchHeard:
        return BatchHeard(self.active[:, sel], self.gamma[:, sel], self.t_stamp_ns[:, sel],
                          self.t_rx_ns[:, sel], self.order[:, sel])


class _Groups:
    """The lanes' plugins of one kind, grouped by class: each group is its class's ``batch``
    of the instances (lane i of the group is its i-th instance), called on the lanes there are."""

    def __init__(self, objs: list) -> None:
        by_cls: dict[type, list[int]] = {}
        for gid, obj in enumerate(objs):
            by_cls.setdefault(type(obj), []).append(gid)
        self.groups = []
        for cls, gids in by_cls.items():
            local = np.full(len(objs), -1, np.int64)
            local[gids] = np.arange(len(gids))
            self.groups.append((cls.batch([objs[g] for g in gids]), local))
        self._gid = self._loc = None

    def split(self, gid: np.ndarray):
        """(batch, its local indices, the lanes' selector or None for all lanes) per group
        (the same index arrays while ``gid`` is the same array: the lanes did not change)."""
        if len(self.groups) == 1:
            if gid is not self._gid:
                self._gid, self._loc = gid, self.groups[0][1][gid]
            yield self.groups[0][0], self._loc, None
            return
        for b, local in self.groups:
            loc = local[gid]
            sel = loc >= 0
            if sel.any():
                yield b, loc[sel], sel


# the fates of a (frame, receiver), as codes: 0 delivered, else the reason of its drop
REASONS = (None, "out_of_range", "outage", "bernoulli", "burst", "bit_errors", "modem_busy", "too_long",
           "half_duplex", "superseded", "collision")
BIT_ERRORS, MODEM_BUSY, TOO_LONG, HALF_DUPLEX, SUPERSEDED, COLLISION = (REASONS.index(r) for r in (
    "bit_errors", "modem_busy", "too_long", "half_duplex", "superseded", "collision"))
ALOHA, SLOTTED, TDMA = 0, 1, 2          # channel.mac.kind


# -- what is supported -------------------------------------------------------------------
def unsupported(scn: sc.Scenario) -> str | None:
    """None if ``run_batch`` runs ``scn`` exactly as the scalar engine does, else one line
    naming the key and why (the scalar engine runs it)."""
    for v in scn.vehicle:
        if v.kind == "surface":
            return f"vehicle.{v.id}.kind: surface nodes are scalar-only"
        why = _ocean_unsupported(scn, v)
        if why is not None:
            return why
        law, trigger, controller = scn.plugins(v)
        for key, obj in (("coordination.law", law), ("coordination.trigger", trigger)):
            if not vectorised(obj):
                return (f"{key}: {label(obj)} has no vectorised form (a batch classmethod, "
                        "docs/EXTENDING.md): scalar-only")
        if not isinstance(controller, control.PaperPathFollower):
            where = f"vehicle.{v.id}.path_following" if v.path_following is not None else "path_following"
            return (f"{where}.controller: {label(controller)}: the batched engine compiles only the "
                    "paper's controller; scalar-only")
    for name, p in scn.paths.items():
        if not isinstance(p, sc.HelixPathCfg | sc.LinePathCfg):
            kind = p.__class__.__name__.removesuffix("PathCfg").lower()
            return f"paths.{name}: {kind} paths are scalar-only"
    ch = scn.channel
    if ch.arq is not None:
        return "channel.arq: the link layer's acks and repetitions are scalar-only"
    if ch.fragment:
        return "channel.fragment: the link layer (fragmentation) is scalar-only"
    return None


def _ocean_unsupported(scn: sc.Scenario, v) -> str | None:
    """The water and the navigation the batched engine runs: a constant current without a
    profile, and dead reckoning without fixes, ranges or position broadcasts."""
    from shoal.current import ConstantCurrentCfg

    cur = v.current if v.current is not None else (scn.ocean.current if scn.ocean is not None else None)
    where = f"vehicle.{v.id}.current" if v.current is not None else "ocean.current"
    if cur is not None:
        if not isinstance(cur, ConstantCurrentCfg):
            return f"{where}.kind: a {cur.__struct_config__.tag} current is scalar-only"
        if cur.profile is not None:
            return f"{where}.profile: a current profile is scalar-only (a constant current is batched)"
    pf = scn.gains(v)
    if pf.current_compensation != "none":
        where = f"vehicle.{v.id}.path_following" if v.path_following is not None else "path_following"
        return f"{where}.current_compensation: {pf.current_compensation!r} is scalar-only"
    nav = scn.nav(v)
    where = f"vehicle.{v.id}.navigation" if v.navigation is not None else "navigation"
    for name in ("fixes", "owtt"):
        if getattr(nav, name) is not None:
            return f"{where}.{name}: the EKF's updates are scalar-only (dead reckoning alone is batched)"
    if nav.broadcast_position:
        return f"{where}.broadcast_position: frames with a position are scalar-only"
    return None


# -- the lanes ---------------------------------------------------------------------------
class _Lanes:
    """Per-lane arrays (the last axis is the lane); ``keep`` compacts all of them at once."""

    def keep(self, mask: np.ndarray) -> None:
        for name, value in list(vars(self).items()):
            if isinstance(value, np.ndarray):
                setattr(self, name, value[..., mask])


def _col(values, dtype=np.float64) -> np.ndarray:
    return np.asarray(values, dtype=dtype)


@dataclass
class _Run:
    scn: sc.Scenario
    ids: tuple[str, ...]
    first: int                 # its first lane's global id
    n_steps: int
    dt_ns: int
    nav_ns: int
    rows: int
    base: int                  # where its nav rows start in the batch's flat buffers
    steps: int = 0
    error: str | None = None
    final_gamma: dict | None = None


def numba_kernel():
    """The compiled kernel module (``shoal[fast]``), or None when numba is not installed."""
    try:
        from fleet import _batched_numba
    except ImportError:
        return None
    return _batched_numba


KERNELS = ("auto", "numba", "numpy")


class _Batch:
    def __init__(self, scns: list[sc.Scenario], kernel: str = "auto") -> None:
        if kernel not in KERNELS:
            raise ValueError(f"kernel: expected one of {', '.join(KERNELS)}, got {kernel!r}")
        self.nb = numba_kernel() if kernel != "numpy" else None
        if kernel == "numba" and self.nb is None:
            raise ValueError("kernel: 'numba' needs the numba package (pip install 'shoal[fast]')")
        self.kernel = "numba" if self.nb is not None else "numpy"
        self.runs: list[_Run] = []
        vehicles: list[Vehicle] = []
        lane_run, lane_col, lane_slots = [], [], []
        base = 0
        for r, scn in enumerate(scns):
            ids = tuple(scn.ids())
            dt_ns = s_to_ns(scn.clock.dt_s)
            nav_ns = s_to_ns(1.0 / scn.clock.nav_rate_hz)
            end_ns = s_to_ns(scn.clock.duration_s) // dt_ns * dt_ns
            rows = nav_times(dt_ns, nav_ns, end_ns).size
            V = len(ids)
            self.runs.append(_Run(scn, ids, len(vehicles), -(-end_ns // dt_ns), dt_ns, nav_ns, rows,
                                  base))
            base += rows * V
            for j, cfg in enumerate(scn.vehicle):
                vehicles.append(Vehicle(cfg, scn))
                lane_run.append(r)
                lane_col.append(j)
                lane_slots.append([ids.index(h) for h in cfg.hears])
        self.vehicles = vehicles
        G = len(vehicles)
        self.G = G
        D = max((len(s) for s in lane_slots), default=0)
        self.D = D
        L = _Lanes()
        self.L = L
        L.gid = np.arange(G)
        L.run = _col(lane_run, np.int64)
        L.col = _col(lane_col, np.int64)
        self.L_run0, self.L_col0 = L.run.copy(), L.col.copy()     # by gid (lanes compact, these do not)
        L.x = _col([v.x for v in vehicles]).T.copy()                  # (13, G)
        L.gamma = _col([v.gamma for v in vehicles])
        L.C = _col([v.model.fast for v in vehicles]).T.copy()         # (31, G)
        L.P = _col([v.model.packed for v in vehicles]).T.copy()       # (23, G)
        L.lim = _col([(v.model.tau_u_min, v.model.tau_u_max, v.model.tau_q_max, v.model.tau_r_max)
                      for v in vehicles]).T.copy()
        gains = [v.controller.gains for v in vehicles]     # the paper controller's (unsupported: others)
        L.gains = _col([(g.d, g.ell, g.k, *g.k2) for g in gains]).T.copy()
        L.vL = _col([v.v_L for v in vehicles])
        L.vLd = _col([v.v_L_dot for v in vehicles])
        never = np.iinfo(np.int64).max
        L.stale_ns = _col([never if v.coord.stale_after_ns is None else v.coord.stale_after_ns
                           for v in vehicles], np.int64)
        self.laws = _Groups([v.law for v in vehicles])
        self.triggers = _Groups([v.trigger for v in vehicles])
        L.dt_ns = _col([v.dt_ns for v in vehicles], np.int64)
        self.L_dt0 = L.dt_ns.copy()                                   # by gid
        L.dt_s = _col([v.dt_s for v in vehicles])
        L.nav_ns = _col([v.nav_ns for v in vehicles], np.int64)
        L.next_nav = _col([v._next_nav_ns for v in vehicles], np.int64)
        L.seq = np.zeros(G, np.int64)
        # what the trace keeps, flat: lane at row i is at obase + i * ostride
        L.obase = _col([self.runs[r].base + c for r, c in zip(lane_run, lane_col, strict=True)], np.int64)
        L.ostride = _col([len(self.runs[r].ids) for r in lane_run], np.int64)
        self.o_gamma = np.full(base, np.nan)
        self.o_pos = np.full((base, 3), np.nan)
        self.o_enorm = np.full(base, np.nan)
        L.navpos = np.full((3, G), np.nan)                            # netem's view: the latest nav
        # paths: helix (r, w, phi, c2, o) or line (o, d)
        kinds, prm = [], []
        for v in vehicles:
            p = v.path
            if isinstance(p, shoal_paths.Helix):
                kinds.append(0)
                prm.append((p.r, p.w, p.phi, p.c2, *p.o, 0.0, 0.0, 0.0))
            else:
                kinds.append(1)
                prm.append((0.0, 0.0, 0.0, 0.0, *p.o, *p.d))
        L.line = _col(kinds, bool)
        L.path = _col(prm).T.copy()                                   # (10, G)
        # neighbours: slot j of a lane is its j-th entry of hears
        L.nb_has = np.zeros((D, G), bool)
        L.nb_g = np.zeros((D, G))
        L.nb_stamp = np.zeros((D, G), np.int64)
        L.nb_rx = np.zeros((D, G), np.int64)
        L.nb_rank = np.full((D, G), np.iinfo(np.int64).max)           # first heard: insertion order
        L.nb_order = np.tile(np.arange(D)[:, None], (1, G))
        self._rank = 0
        self.pos_of = np.arange(G)                                     # gid -> lane now (-1: gone)
        self._ocean_lanes(vehicles)
        self._links(scns, lane_slots)
        self.schedule: dict[int, list[tuple]] = {}
        self.fates: list[tuple] = []
        self.tx_log: list[tuple[np.ndarray, np.ndarray]] = []     # (gids, t_ns) of each step's frames
        self._refresh()

    def _ocean_lanes(self, vehicles) -> None:
        """The water and the navigation of each lane (``_ocean_unsupported`` says which): a
        constant current's local linearisation (``Current.at``, the same at every t and z),
        and a dead-reckoning navigator's state (``agents.navigation.DeadReckoning``, whose
        filter makes no update here: b^ and s^ stay at their priors, 0)."""
        L = self.L
        curs = [v.current.at(0, 0.0) if v.current is not None else None for v in vehicles]
        L.has_cur = _col([c is not None for c in curs], bool)
        L.cur = _col([c if c is not None else (0.0,) * 9 for c in curs]).T.copy()      # (9, G)
        navs = [v.nav if v.navigates else None for v in vehicles]
        L.dr = _col([n is not None for n in navs], bool)
        L.dr_base = np.array([n._step if n is not None else 0 for n in navs], dtype=np.uint64)
        L.dr_coef = _col([(n.scale, n.bias_rad, n.sig_v, n.sig_psi, n.sig_z) if n is not None else (0.0,) * 5
                          for n in navs]).T.copy()                                      # (5, G)
        L.dr_x = _col([n.x if n is not None else (0.0,) * 4 for n in navs]).T.copy()    # (4, G) p_N p_E b^ s^
        L.dr_rd = np.zeros((6, len(vehicles)))            # the last reading: v_m (3), roll, pitch, psi_m
        L.dr_k = np.full(len(vehicles), -1, np.int64)      # its step (-1: none yet)
        L.xh = L.x.copy()                                  # the state each lane steers by
        self.any_cur, self.any_dr = bool(L.has_cur.any()), bool(L.dr.any())
        if self.any_cur or self.any_dr:
            self.nb, self.kernel = None, "numpy"          # the numba kernel has neither

    def _navigate(self, t) -> None:
        """``DeadReckoning.observe`` of every dead-reckoning lane at step ``t``: read the sensors,
        propagate from the last step by the trapezoid, and the estimate the lane steers by."""
        L = self.L
        L.xh = L.x.copy()
        idx = np.flatnonzero(L.dr)
        if not idx.size:
            return
        x = L.x[:, idx]
        k = t[idx] // L.dt_ns[idx]
        base = L.dr_base[idx]
        scale, bias, sv, spsi, sz = L.dr_coef[:, idx]
        n1, n2 = _normal_pair(base, 3 * k)
        n3, n4 = _normal_pair(base, 3 * k + 1)
        n5, _ = _normal_pair(base, 3 * k + 2)
        g = 1.0 + scale
        roll, pitch, psi = _rpy_from_quat(x[3], x[4], x[5], x[6])
        rd = types.SimpleNamespace(v_m=(g * x[7] + sv * n1, g * x[8] + sv * n2, g * x[9] + sv * n3),
                                   roll=roll, pitch=pitch, psi_m=psi + bias + spsi * n4)
        z_m = x[2] + sz * n5
        p = L.dr_x[:, idx]
        b_hat, s_hat = p[2], p[3]
        started = L.dr_k[idx] >= 0
        if started.any():
            last = L.dr_rd[:, idx]
            rd0 = types.SimpleNamespace(v_m=(last[0], last[1], last[2]), roll=last[3], pitch=last[4],
                                        psi_m=last[5])
            dt = (k - L.dr_k[idx]).astype(np.float64) * L.dt_s[idx]
            v0N, v0E = _horizontal_velocity(rd0, b_hat, s_hat)
            v1N, v1E = _horizontal_velocity(rd, b_hat, s_hat)
            p[0] = np.where(started, p[0] + 0.5 * dt * (v0N + v1N), p[0])
            p[1] = np.where(started, p[1] + 0.5 * dt * (v0E + v1E), p[1])
            L.dr_x[:, idx] = p
        L.dr_rd[:, idx] = np.stack([*rd.v_m, roll, pitch, rd.psi_m])
        L.dr_k[idx] = k
        kk = 1.0 / (1.0 + s_hat)
        q = _quat_from_rpy(roll, pitch, rd.psi_m - b_hat)
        L.xh[:, idx] = np.stack([p[0], p[1], z_m, *q, rd.v_m[0] * kk, rd.v_m[1] * kk, rd.v_m[2] * kk,
                                 x[10], x[11], x[12]])

    def _integrate(self, x, tau):
        """One RK4 step of every lane: ``dynamics.step`` in still water, ``step_current`` in a
        current (each lane as its scalar vehicle steps it)."""
        L = self.L
        if not self.any_cur:
            return np.array(_normalise(_rk4_step(_rhs, x, tau, self.Ct, self.dt_s)))
        out = np.empty((13, L.gid.size))
        still, moving = ~L.has_cur, L.has_cur
        for sel, current in ((still, False), (moving, True)):
            if not sel.any():
                continue
            xs, ts = tuple(a[sel] for a in x), tuple(a[sel] for a in tau)
            cs, dt = tuple(c[sel] for c in self.Ct), self.dt_s[sel]
            if current:
                cur = (*(c[sel] for c in L.cur), xs[2])
                out[:, sel] = np.array(_step_current(xs, ts, cs, cur, dt))
            else:
                out[:, sel] = np.array(_normalise(_rk4_step(_rhs, xs, ts, cs, dt)))
        return out

    # -- the channel's links ----------------------------------------------------------
    def _links(self, scns, lane_slots) -> None:
        """Every directed link, grouped by sender (gid order), each sender's in netem's
        fan-out order (receivers sorted by id), with its random streams and its burst chain."""
        src, dst, slot, srank, drank, bern, burst, biterr = [], [], [], [], [], [], [], []
        per_src: dict[int, list] = {}
        for r, run in enumerate(self.runs):
            ids = run.ids
            by_name = sorted(range(len(ids)), key=lambda j: ids[j])
            rank = {j: i for i, j in enumerate(by_name)}
            seed = scns[r].seed
            for j in by_name:                   # sorted(hears): receivers in id order
                for s_slot, s in enumerate(lane_slots[run.first + j]):
                    per_src.setdefault(run.first + s, []).append(
                        (run.first + j, s_slot, rank[s], rank[j],
                         stream_base(seed, name_key("bernoulli", ids[s], ids[j])),
                         stream_base(seed, name_key("burst", ids[s], ids[j])),
                         stream_base(seed, name_key("bit_errors", ids[s], ids[j]))))
        ptr = [0]
        for g in range(self.G):
            for d, sl, sr, dr, b1, b2, b3 in per_src.get(g, ()):
                src.append(g)
                dst.append(d)
                slot.append(sl)
                srank.append(sr)
                drank.append(dr)
                bern.append(b1)
                burst.append(b2)
                biterr.append(b3)
            ptr.append(len(src))
        self.k_ptr = np.array(ptr, np.int64)
        self.k_src, self.k_dst = np.array(src, np.int64), np.array(dst, np.int64)
        self.k_slot = np.array(slot, np.int64)
        self.k_srank, self.k_drank = np.array(srank, np.int64), np.array(drank, np.int64)
        self.k_bern = np.array(bern, np.uint64)
        self.k_biterr = np.array(biterr, np.uint64)
        self.k_burst_base = burst
        self.k_bad: list[bool | None] = [None] * len(src)
        self.k_at = [0] * len(src)
        lane_run = np.repeat(np.arange(len(self.runs)), [len(r.ids) for r in self.runs])
        self.k_run = lane_run[self.k_src] if len(src) else np.zeros(0, np.int64)
        # per-run channel constants, looked up per link
        ch = [s.channel for s in scns]
        self.r_nsteps = np.array([r.n_steps for r in self.runs], np.int64)
        self.r_latency = np.array([s_to_ns(c.latency_s) for c in ch], np.int64)
        self.r_prop = np.array([c.propagation is True for c in ch], bool)
        self.r_c = np.array([c.sound_speed.c_mps for c in ch])
        self.r_maxr = np.array([np.inf if c.max_range_m is None else c.max_range_m for c in ch])
        self.r_has_maxr = np.array([c.max_range_m is not None for c in ch], bool)
        self.r_p = np.array([c.bernoulli.p for c in ch])
        self.r_burst = [c.burst for c in ch]
        self.r_has_burst = np.array([c.burst is not None for c in ch], bool)
        self.r_frames = np.zeros(len(self.runs), np.int64)
        # the modem (shoal.modems): a frame's time on air, too long for it, its bytes on air
        air_s = [c.modem.airtime_s(FRAME_BYTES) for c in ch]
        self.r_air_s = np.array(air_s)
        self.r_air_ns = np.array([s_to_ns(a) for a in air_s], np.int64)
        self.r_too_long = np.array([c.modem.max_frame_bytes < FRAME_BYTES for c in ch], bool)
        self.r_nbytes = [c.modem.header_bytes + FRAME_BYTES for c in ch]
        self.g_busy = np.full(self.G, -1, np.int64)          # per gid: until when its modem is on air
        # the MAC (netem.mac): slots, each station's offset in the TDMA cycle (stations in id order)
        kinds = {"aloha": ALOHA, "slotted-aloha": SLOTTED, "tdma": TDMA}
        self.r_mac = np.array([kinds[c.mac.kind] for c in ch], np.int64)
        self.r_slot_ns = np.array([s_to_ns(tdma_slot_s(c)) if c.mac.kind == "tdma" else
                                   s_to_ns(aloha_slot_s(c)) if c.mac.kind == "slotted-aloha" else 1
                                   for c in ch], np.int64)
        self.g_offset = np.zeros(self.G, np.int64)
        self.g_cycle = np.ones(self.G, np.int64)
        for r, (run, scn) in enumerate(zip(self.runs, scns, strict=True)):
            hears = scn.hears()
            stations = sorted(set(hears) | {s for lst in hears.values() for s in lst})
            for j, vid in enumerate(run.ids):
                self.g_offset[run.first + j] = stations.index(vid) * self.r_slot_ns[r]
                self.g_cycle[run.first + j] = self.r_slot_ns[r] * max(1, len(stations))
        self.any_waits = bool(np.any(self.r_mac != ALOHA))
        self.g_wait = np.full(self.G, -1, np.int64)          # the slot a frame waiting for it holds
        self.g_wait_recs: list[set[int]] = [set() for _ in range(self.G)]    # that frame's receptions
        self.superseded: set[int] = set()
        self.g_wait_entries: list[list[list]] = [[] for _ in range(self.G)]
        # collisions (netem.interference): per receiver gid, the signals arriving there, each
        # [first bit, last bit, sender gid, range, power (linear), superseded]
        self.r_coll = np.array([c.collisions != "none" for c in ch], bool)
        self.any_coll = bool(self.r_coll.any())
        self.r_sinr = np.array([c.collisions == "sinr" and c.snr is not None for c in ch], bool)
        self.r_ir = [c.interference_range_m for c in ch]
        self.g_energy: list[list[list]] = [[] for _ in range(self.G)]
        # fates decided at arrival: half-duplex, superseded (TDMA, slotted ALOHA); the lag past
        # a tick up to which they are final (AcousticChannel._finality_lag_ns; -1: no arrival fates)
        self.r_hd = np.array([c.half_duplex for c in ch], bool)
        self.any_hd = bool(self.r_hd.any())
        self.g_tx: list[tuple[list[int], list[int]]] = [([], []) for _ in range(self.G)]  # (starts, ends)
        lags = []
        for c in ch:
            lag = []
            if c.mac.kind != "aloha":
                lag.append(s_to_ns(c.latency_s) + s_to_ns(c.modem.min_airtime_s))
            if c.collisions != "none":
                lag.append(s_to_ns(c.latency_s))
            if c.half_duplex:
                lag.append(0)
            lags.append(min(lag) if lag else -1)
        self.r_lag = np.array(lags, np.int64)
        self.r_lagged = self.r_lag >= 0
        self.any_lagged = bool(self.r_lagged.any())
        self.release: dict[int, list[tuple]] = {}            # netem tick -> the receptions it releases
        self.r_stopped = np.zeros(len(self.runs), bool)      # diverged: it records nothing more
        self._n_rec = 0
        # the SNR chain (netem.loss.LinkBudget): the level, the SNR, the PER and its draw
        self.r_budget = [LinkBudget(c.modem, c.snr) if c.snr is not None else None for c in ch]
        self.r_snr = np.array([b is not None for b in self.r_budget], bool)
        self.r_sl_lin = [10 ** (c.modem.source_level_db / 10) for c in ch]
        # the sound speed of a profile (mackenzie, teos10), memoised per run as the channel does
        self.r_varc = np.array([c.propagation is True and c.sound_speed.model != "constant" for c in ch],
                               bool)
        self.r_speed: list[dict[int, float]] = [{} for _ in ch]
        # BELLHOP: the table the scalar channel looks up (netem.bellhop, memoised per process)
        self.r_table = [None] * len(ch)
        for r, (c, s) in enumerate(zip(ch, scns, strict=True)):
            if c.propagation == "bellhop":
                from netem import bellhop
                self.r_table[r] = bellhop.channel_table(c, s.ocean)
        self.r_bellhop = np.array([t is not None for t in self.r_table], bool)
        self.any_bellhop = bool(self.r_bellhop.any())
        self.needs_range = bool(np.any(self.r_prop) or np.any(self.r_has_maxr) or np.any(self.r_snr))
        # an interference range gates interferers by their range: positions matter
        self.needs_range |= any(c.collisions != "none" and c.interference_range_m is not None for c in ch)
        # outages: periodic per link (applies, period, up, phase) and windows
        n = len(src)
        self.o_per = np.zeros(n, bool)
        self.o_period = np.ones(n, np.int64)
        self.o_up = np.zeros(n, np.int64)
        self.o_phase = np.zeros(n, np.int64)
        self.o_windows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        wmax = max((len(c.outage_windows) for c in ch), default=0)
        w_on = np.zeros((wmax, n), bool)
        w_start = np.zeros((wmax, n), np.int64)
        w_end = np.zeros((wmax, n), np.int64)
        for i in range(n):
            run = self.runs[self.k_run[i]]
            c = ch[self.k_run[i]]
            s_id, d_id = run.ids[self.k_src[i] - run.first], run.ids[self.k_dst[i] - run.first]
            o = c.outage
            if o is not None and o.down_fraction > 0 and (o.links is None or (s_id, d_id) in
                                                         {tuple(x) for x in o.links}):
                self.o_per[i] = True
                self.o_period[i] = s_to_ns(o.period_s)
                self.o_up[i] = s_to_ns(o.period_s * (1.0 - o.down_fraction))
                self.o_phase[i] = s_to_ns(o.phase_s)
            for w, win in enumerate(c.outage_windows):
                if win.links is None or (s_id, d_id) in {tuple(x) for x in win.links}:
                    w_on[w, i] = True
                    w_start[w, i], w_end[w, i] = s_to_ns(win.start_s), s_to_ns(win.end_s)
        self.o_windows = [(w_on[w], w_start[w], w_end[w]) for w in range(wmax)]

    # -- bookkeeping --------------------------------------------------------------------
    def _refresh(self) -> None:
        """After the lanes changed: the operands of the vehicle's arithmetic."""
        L = self.L
        self.pos_of[:] = -1
        self.pos_of[L.gid] = np.arange(L.gid.size)
        self.Ct = tuple(L.C)
        P = tuple(L.P)
        g = list(L.gains)
        self.G_ns = types.SimpleNamespace(d=g[0], ell=g[1], k=g[2], k2=(g[3], g[4], g[5]))
        self.model_ns = types.SimpleNamespace(packed=P)
        pr = list(L.path)
        self.helix_ns = types.SimpleNamespace(r=pr[0], w=pr[1], phi=pr[2], c2=pr[3], o=(pr[4], pr[5], pr[6]))
        self.line_ns = types.SimpleNamespace(o=(pr[4], pr[5], pr[6]), d=(pr[7], pr[8], pr[9]))
        self.all_line = bool(L.line.all()) if L.line.size else False
        self.any_line = bool(L.line.any())
        self.vL, self.vLd = L.vL, L.vLd
        self.dt_s = L.dt_s
        self.arange = np.arange(L.gid.size)
        same = lambda a: bool(np.all(a.view(np.int64) == a[:, :1].view(np.int64)))  # noqa: E731  (bitwise: -0.0 too)
        self.same_model = bool(L.gid.size) and same(L.C) and same(L.P)
        self.never_stale = bool(np.all(L.stale_ns == np.iinfo(np.int64).max))
        self._at = None

    def _drop_runs(self, runs: set[int]) -> None:
        self.L.keep(~np.isin(self.L.run, list(runs)))
        self._refresh()

    # -- one step of every lane ----------------------------------------------------------
    def run(self) -> None:
        n_max = max((r.n_steps for r in self.runs), default=0)
        ends: dict[int, set[int]] = {}
        for i, r in enumerate(self.runs):
            ends.setdefault(r.n_steps, set()).add(i)
        for k in range(n_max):
            if k in ends:
                self._finish(ends[k])
            L = self.L
            if not L.gid.size:
                break
            t = k * L.dt_ns
            rec = t >= L.next_nav          # observe: the state at t, before the step that publishes nav
            nav_now = bool(rec.any())
            if nav_now:
                self._observe(rec, t)
            lanes_before = L.gid
            deliveries = self.schedule.pop(k, None)
            if deliveries is not None:
                self._receive(deliveries)
            if self.any_dr:
                self._navigate(t)
            while True:
                if self.nb is not None:
                    ok, v_r, tau_raw, e, x_new, g_new = self._laws_numba(t)
                else:
                    ok, v_r, tau_raw, e = self._laws(t)
                if ok.all():
                    break
                self._diverge(~ok, t, tau_raw)      # those runs stop; the others go on
                L = self.L
                if not L.gid.size:
                    return
                t = k * L.dt_ns
            gamma = L.gamma
            if self.nb is None:
                x = tuple(L.x)
                lm = L.lim
                tau = (np.minimum(np.maximum(tau_raw[0], lm[0]), lm[1]),
                       np.minimum(np.maximum(tau_raw[1], -lm[2]), lm[2]),
                       np.minimum(np.maximum(tau_raw[2], -lm[3]), lm[3]))
                with np.errstate(all="ignore"):     # a lane blowing up: caught at the next check
                    x_new = self._integrate(x, tau)
                    g_new = gamma + v_r * self.dt_s
            if L.gid is not lanes_before:          # runs stopped: the lanes changed
                rec = t >= L.next_nav
                nav_now = bool(rec.any())
                self._at = None
            if nav_now:
                self._nav(rec, t, L.x, e)
            tx = self._due(t, gamma)
            if tx.any():
                self._transmit(tx, t, k, gamma)
            if self.release:
                self._release(k + 1)
            L.x, L.gamma = x_new, g_new
        self._finish({i for i, r in enumerate(self.runs) if r.final_gamma is None and r.error is None})

    def _laws_numba(self, t):
        """``_laws`` and the integration in one compiled pass over the lanes (``_batched_numba``)."""
        L = self.L
        n = L.gid.size
        x_new, g_new = np.empty((13, n)), np.empty(n)
        e, tau_raw, ok = np.empty((3, n)), np.empty((3, n)), np.empty(n, bool)
        v_r = self._rate(t, L.gamma)
        self.nb.step_lanes(L.x, L.gamma, v_r, L.C, L.P, self.same_model, L.gains, L.lim, L.path, L.line,
                           L.vL, L.vLd, L.dt_s, x_new, g_new, e, tau_raw, ok)
        return ok & (np.abs(v_r) <= LIMITS.gamma_rate), v_r, tau_raw, e, x_new, g_new

    def _laws(self, t):
        """``Vehicle.step`` up to the input: the state check, the coordination rate, the path
        and the path-following law, and the force check. (ok per lane, v_r, tau_raw, e)."""
        L, lim = self.L, LIMITS
        x, gamma = tuple(L.x), L.gamma
        p = lim.position_m
        v2 = x[7] * x[7] + x[8] * x[8] + x[9] * x[9]
        w2 = x[10] * x[10] + x[11] * x[11] + x[12] * x[12]
        q2 = x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6]
        ok = ((np.abs(x[0]) <= p) & (np.abs(x[1]) <= p) & (np.abs(x[2]) <= p)
              & (v2 <= lim.speed_mps * lim.speed_mps) & (w2 <= lim.rate_radps * lim.rate_radps)
              & (q2 >= 0.5) & (q2 <= 2.0) & (np.abs(gamma) <= lim.gamma))
        v_r = self._rate(t, gamma)
        ok &= np.abs(v_r) <= lim.gamma_rate
        if self.all_line:
            pd, pd1, pd2 = _line_eval(self.line_ns, gamma)
        else:
            pd, pd1, pd2 = _helix_eval(self.helix_ns, gamma)
            if self.any_line:
                lp, lp1, lp2 = _line_eval(self.line_ns, gamma)
                pd, pd1, pd2 = ([np.where(L.line, a, b) for a, b in zip(lq, hq, strict=True)]
                                for lq, hq in ((lp, pd), (lp1, pd1), (lp2, pd2)))
        xc = tuple(L.xh) if self.any_dr else x          # the state it steers by: its estimate
        with np.errstate(all="ignore"):        # a diverged lane's nan or inf: caught just below
            tau_raw, e = _path_following(xc, pd, pd1, pd2, self.vL, self.vLd, self.G_ns, self.model_ns)
        f = lim.force
        ok &= (np.abs(tau_raw[0]) <= f) & (np.abs(tau_raw[1]) <= f) & (np.abs(tau_raw[2]) <= f)
        return ok, v_r, tau_raw, e

    # -- parts of a step --------------------------------------------------------------
    def _observe(self, rec, t) -> None:
        L = self.L
        lanes = np.flatnonzero(rec)
        at = L.obase[lanes] + t[lanes] // L.nav_ns[lanes] * L.ostride[lanes]
        self.o_gamma[at] = L.gamma[lanes]
        self.o_pos[at] = L.x[:3, lanes].T
        self._at = (lanes, at)                  # the same lanes publish nav at this step (_nav)

    def _rate(self, t, gamma):
        """The law of every lane (``Coordinator.rate``): the active neighbours (their latest
        frame arrived within ``stale_after``), then each group's vectorised law."""
        L = self.L
        if self.never_stale:                # t - stale_ns <= 0 <= every arrival: only rx <= t counts
            active = L.nb_has & (L.nb_rx <= t)
        else:
            active = L.nb_has & (L.nb_rx >= t - L.stale_ns) & (L.nb_rx <= t)
        heard = BatchHeard(active, L.nb_g, L.nb_stamp, L.nb_rx, L.nb_order)
        v_r = np.empty(gamma.size)
        for law, idx, sel in self.laws.split(L.gid):
            if sel is None:
                v_r[:] = law.rate(idx, t, gamma, heard)
            else:
                v_r[sel] = law.rate(idx, t[sel], gamma[sel], heard.take(sel))
        return v_r

    def _due(self, t, gamma):
        """Which lanes' triggers put a frame in the modem's queue at this step."""
        L = self.L
        tx = np.zeros(gamma.size, bool)
        for trigger, idx, sel in self.triggers.split(L.gid):
            if sel is None:
                tx[:] = trigger.due(idx, t, gamma)
            else:
                tx[sel] = trigger.due(idx, t[sel], gamma[sel])
        return tx

    def _nav(self, nav, t, X, e) -> None:
        """Nav of the lanes ``nav`` at ``t``: the published |e| and netem's position (``X`` the
        state at t, lanes x 13)."""
        L = self.L
        if self._at is not None:
            lanes, at = self._at
        else:
            lanes = np.flatnonzero(nav)
            at = L.obase[lanes] + t[lanes] // L.nav_ns[lanes] * L.ostride[lanes]
        self._at = None
        e0, e1, e2 = e[0][lanes], e[1][lanes], e[2][lanes]
        e_norm = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        q = np.rint(e_norm * 1e6) / 1e6
        self.o_enorm[at] = q
        if self.needs_range:
            L.navpos[:, lanes] = np.rint(X[:3, lanes] * 1e6) / 1e6
        L.next_nav[lanes] += L.nav_ns[lanes]

    def _transmit(self, tx, t, k, gamma) -> None:
        """The frames of step ``k`` and their fates, as netem decides them at its next tick."""
        L = self.L
        lanes = np.flatnonzero(tx)
        gids = L.gid[lanes]
        seq = L.seq[lanes].copy()
        t_tx = t[lanes]
        g_sent = gamma[lanes]
        run_f = L.run[lanes]
        np.add.at(self.r_frames, run_f, 1)
        self.tx_log.append((gids, t_tx))
        L.seq[lanes] = (seq + 1) & 0xFFFFFFFF
        # the frame's own fate (AcousticChannel.submit): too long for the modem, or refused by
        # a modem still on air with the previous one; else on air from its start (netem.mac)
        frame_reason = np.where(self.r_too_long[run_f], TOO_LONG, 0).astype(np.int8)
        t_start, waiting = self._mac(gids, run_f, t_tx, frame_reason)
        # the links of these senders
        starts, stops = self.k_ptr[gids], self.k_ptr[gids + 1]
        counts = stops - starts
        if not counts.sum():
            return
        which = np.repeat(np.arange(lanes.size), counts)
        links = np.repeat(starts - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        lseq, ltx, lg, lstart = seq[which], t_tx[which], g_sent[which], t_start[which]
        run = self.k_run[links]
        src_lane = lanes[which]
        dst_lane = self.pos_of[self.k_dst[links]]
        n = links.size
        reason = frame_reason[which]        # 0 delivered, else an index of REASONS
        rng = None
        if self.needs_range:
            P = L.navpos
            dx = P[0, dst_lane] - P[0, src_lane]
            dy = P[1, dst_lane] - P[1, src_lane]
            dz = P[2, dst_lane] - P[2, src_lane]
            rng = np.sqrt(dx * dx + dy * dy + dz * dz)
            reason[(reason == 0) & self.r_has_maxr[run] & (rng > self.r_maxr[run])] = 1
        bh = None
        if self.any_bellhop:
            # BELLHOP (netem.bellhop.Table.lookup, per link): (in-window loss, late power, first
            # arrival) at the source's and receiver's depths and the horizontal range; beyond
            # the table, out of range. Looked up for every receiver of a frame on air.
            bh = np.full((3, n), np.nan)
            bidx = np.flatnonzero((frame_reason[which] == 0) & self.r_bellhop[run])
            rh = np.sqrt(dx[bidx] * dx[bidx] + dy[bidx] * dy[bidx])
            beyond = []
            for i, r, zs, zr, h in zip(bidx.tolist(), run[bidx].tolist(), P[2, src_lane[bidx]].tolist(),
                                       P[2, dst_lane[bidx]].tolist(), rh.tolist(), strict=True):
                got = self.r_table[r].lookup(zs, zr, h)
                if got is None:
                    beyond.append(i)
                else:
                    bh[:, i] = got
            reason[np.array(beyond, np.int64)] = 1
        # outages and the burst chain at the frame's start (its slot's, with TDMA)
        phase = np.mod(lstart - self.o_phase[links], self.o_period[links])
        down = self.o_per[links] & (phase >= self.o_up[links])
        for on, start, end in self.o_windows:
            down |= on[links] & (start[links] <= lstart) & (lstart < end[links])
        reason[(reason == 0) & down] = 2
        arrives = reason == 0               # a signal at the receiver: with collisions, it interferes
        p = self.r_p[run]
        lossy = (reason == 0) & (p > 0.0)
        if lossy.any():
            u = _uniform_at(self.k_bern[links[lossy]], lseq[lossy])
            idx = np.flatnonzero(lossy)
            reason[idx[u < p[lossy]]] = 3
        for i in np.flatnonzero((reason == 0) & self.r_has_burst[run]).tolist():
            if self._burst(self.r_burst[run[i]], int(links[i]), int(lseq[i]), int(lstart[i])):
                reason[i] = 4
        idx = np.flatnonzero((reason == 0) & self.r_snr[run] & ~self.r_sinr[run])    # SINR: at arrival
        if idx.size:
            # LinkBudget.bit_errors: the received level at the range, the SNR, the PER of the
            # frame's bytes on air (each the scalar's own float code, per link), one draw
            bhs = ([None] * idx.size if bh is None else
                   [None if np.isnan(t[0]) else t for t in bh[:, idx].T.tolist()])
            per = [self._per(r, d, b)
                   for r, d, b in zip(run[idx].tolist(), rng[idx].tolist(), bhs, strict=True)]
            u = _uniform_at(self.k_biterr[links[idx]], lseq[idx])
            reason[idx[u < np.array(per)]] = BIT_ERRORS
        ok = reason == 0
        # the receptions whose arrival matters: the delivered, and with collisions every signal
        timed = (ok | (arrives & self.r_coll[run])) if self.any_coll else ok
        t_arr = np.zeros(n, np.int64)
        if timed.any():
            travel = np.zeros(n)
            if rng is not None:
                prop = self.r_prop[run]
                travel = np.where(prop, rng / self.r_c[run], 0.0)
                vidx = np.flatnonzero(timed & self.r_varc[run])
                if vidx.size:
                    # a sound speed of depth (AcousticChannel._speed): at the mean of the two
                    # depths, memoised to 0.1 m, the key as int() makes it (toward zero)
                    depth = 0.5 * (P[2, src_lane[vidx]] + P[2, dst_lane[vidx]])
                    keys = (depth * 10.0 + 0.5).astype(np.int64)
                    c = [self._speed(r, key)
                         for r, key in zip(run[vidx].tolist(), keys.tolist(), strict=True)]
                    travel[vidx] = rng[vidx] / np.array(c)
                if bh is not None:
                    travel = np.where(self.r_bellhop[run], bh[2], travel)
            travel = np.where(timed, travel, 0.0)       # (a link beyond a BELLHOP table has none)
            on_air_ns = np.rint((travel + self.r_air_s[run]) * 1e9).astype(np.int64)
            t_arr = lstart + self.r_latency[run] + on_air_ns
        k_col = np.full(n, k, np.int64)
        power = None
        if self.any_coll:
            power = self._interfere(timed & self.r_coll[run], run, links, t_arr, rng, bh, waiting, which,
                                    gids)
        lagged = ok & self.r_lagged[run] if self.any_lagged else None
        if lagged is not None and lagged.any():
            # fates decided at arrival (half-duplex, superseded): the receptions wait for the
            # tick that releases them, the first at which every frame that could change them
            # is in (AcousticChannel.final_horizon_ns: arrival <= tick + lag)
            ok &= ~lagged
            idx = np.flatnonzero(lagged)
            ids = np.arange(self._n_rec, self._n_rec + idx.size)
            self._n_rec += idx.size
            r_l, ta = run[idx], t_arr[idx]
            dtl = L.dt_ns[dst_lane[idx]]
            tick = np.maximum(k + 1, -(-(ta - self.r_lag[r_l]) // dtl))
            rec = (ids, r_l, k_col[idx], links[idx], lseq[idx], ltx[idx], ta, ta - self.r_air_ns[r_l],
                   lg[idx], tick, np.full(idx.size, np.nan) if power is None else power[idx])
            for j in np.unique(tick).tolist():
                sel = tick == j
                self.release.setdefault(j, []).append(tuple(a[sel] for a in rec))
            if waiting.any():                  # the receptions a newer frame may supersede
                for w in np.flatnonzero(waiting).tolist():
                    self.g_wait_recs[int(gids[w])] = set(ids[which[idx] == w].tolist())
            keep = ~lagged                     # decided now: drops, and other runs' deliveries
            self.fates.append((run[keep], k_col[keep], links[keep], lseq[keep], ltx[keep], reason[keep],
                               t_arr[keep], k_col[keep] + 1, reason[keep] == 0))
        else:
            self.fates.append((run, k_col, links, lseq, ltx, reason, t_arr, k_col + 1, reason == 0))
        # used at the first step at or after both netem's tick (k + 1) and the arrival
        if ok.any():
            idx = np.flatnonzero(ok)
            self._use(idx, links, lg, ltx, t_arr, k_col + 1, k_col, L.dt_ns[dst_lane], run)

    def _use(self, idx, links, lg, ltx, t_arr, tick, k_sub, dtl, run) -> None:
        """Schedule the deliveries ``idx`` (of links ``links``...) for the first step at or after
        both the netem tick that released them and their arrival."""
        use = np.maximum(tick[idx], -(-t_arr[idx] // dtl[idx]))
        good = use < self.r_nsteps[run[idx]]
        if not good.any():
            return
        idx, use = idx[good], use[good]
        kl = links[idx]
        items = (self.k_dst[kl], self.k_slot[kl], lg[idx], ltx[idx], t_arr[idx], tick[idx], k_sub[idx],
                 self.k_srank[kl])
        first = int(use[0])
        if np.all(use == first):       # one fixed latency: one step of use
            self.schedule.setdefault(first, []).append(items)
        else:
            for su in np.unique(use).tolist():
                sel = use == su
                self.schedule.setdefault(su, []).append(tuple(a[sel] for a in items))

    def _mac(self, gids, run_f, t_tx, frame_reason):
        """``Mac.start_ns`` and ``on_air`` of each lane's frame: its start (ALOHA: at once; slotted
        ALOHA: the next slot boundary; TDMA: the sender's next slot once its modem is free),
        ``modem_busy`` refusals set in ``frame_reason`` (not with TDMA, which waits), a frame
        still waiting for its slot superseded by the newer one (which takes that slot), and
        whether each frame waits for its slot. Records each sender's transmissions (half-duplex)."""
        start = t_tx.copy()
        busy = self.g_busy[gids]
        free = frame_reason == 0
        if not self.any_waits:
            frame_reason[free & (busy > t_tx)] = MODEM_BUSY
            waiting = np.zeros(gids.size, bool)
        else:
            mac = self.r_mac[run_f]
            w = self.g_wait[gids]
            sup = free & (w > t_tx)
            for i in np.flatnonzero(sup).tolist():
                self.superseded |= self.g_wait_recs[int(gids[i])]
                for e in self.g_wait_entries[int(gids[i])]:
                    e[5] = True                     # it never radiates: it interferes with nothing
            start[sup] = w[sup]
            rest = free & ~sup
            tdma = rest & (mac == TDMA)
            if tdma.any():
                off, cyc = self.g_offset[gids[tdma]], self.g_cycle[gids[tdma]]
                earliest = np.maximum(t_tx[tdma], busy[tdma])
                start[tdma] = -(-(earliest - off) // cyc) * cyc + off
            frame_reason[rest & (mac != TDMA) & (busy > t_tx)] = MODEM_BUSY
            slotted = rest & (mac == SLOTTED) & (frame_reason == 0)
            if slotted.any():
                sl = self.r_slot_ns[run_f[slotted]]
                start[slotted] = -(-t_tx[slotted] // sl) * sl
            waiting = (frame_reason == 0) & (start > t_tx)
            self.g_wait[gids[waiting]] = start[waiting]
            for i in np.flatnonzero(waiting).tolist():
                self.g_wait_recs[int(gids[i])] = set()
                self.g_wait_entries[int(gids[i])] = []
        on = frame_reason == 0
        air = self.r_air_ns[run_f]
        self.g_busy[gids[on]] = start[on] + air[on]
        if self.any_hd:
            for i in np.flatnonzero(on & self.r_hd[run_f]).tolist():
                starts, ends = self.g_tx[int(gids[i])]
                a = int(start[i])
                if starts and starts[-1] == a:         # the slot of the frame it superseded
                    ends[-1] = a + int(air[i])
                else:
                    starts.append(a)
                    ends.append(a + int(air[i]))
        return start, waiting

    def _interfere(self, sel, run, links, t_arr, rng, bh, waiting, which, gids):
        """``Interference.arriving`` of the receptions ``sel`` (every signal at its receiver,
        lost at transmit or not), in submission order per receiver (senders by id); each
        with its received power (SINR: the level or the BELLHOP in-window power, its linear
        form), and, of a frame waiting for its slot, among what a newer frame supersedes.
        Returns the receptions' power in dB (nan where not needed)."""
        power = np.full(links.size, np.nan)
        idx = np.flatnonzero(sel)
        if not idx.size:
            return power
        idx = idx[np.argsort(self.k_srank[links[idx]], kind="stable")]
        for i in idx.tolist():
            r, link = int(run[i]), int(links[i])
            p_lin = 0.0
            if self.r_sinr[r]:
                b = self.r_budget[r]
                p_db = b.source_level_db - float(bh[0, i]) if self.r_bellhop[r] else b.level_db(float(rng[i]))
                power[i] = p_db
                p_lin = 10 ** (p_db / 10)
            end = int(t_arr[i])
            entry = [end - int(self.r_air_ns[r]), end, int(self.k_src[link]),
                     float(rng[i]) if rng is not None else None, p_lin, False]
            self.g_energy[int(self.k_dst[link])].append(entry)
            w = int(which[i])
            if waiting[w]:
                self.g_wait_entries[int(gids[w])].append(entry)
        return power

    def _collide(self, j: int, r: int, link: int, seq: int, begin: int, end: int, power_db: float) -> int:
        """``Interference.fate`` past half-duplex: the other senders' signals overlapping this
        reception at its receiver (within ``interference_range_m``; not superseded) collide with
        it (``drop``), or add to the noise of its bit-error draw (``sinr``: ``collision`` with
        interferers, ``bit_errors`` without). 0 when it is delivered."""
        src, dst = int(self.k_src[link]), int(self.k_dst[link])
        energy = self.g_energy[dst]
        if len(energy) > 32:
            # nothing released from tick j on begins before its arrival less airtime,
            # at or after the tick before (see _release): older signals overlap none of them
            horizon = (j - 1) * int(self.L_dt0[dst]) - int(self.r_air_ns[r])
            energy[:] = [e for e in energy if e[1] > horizon]
        ir = self.r_ir[r]
        interferers = [e for e in energy if e[0] < end and e[1] > begin and e[2] != src and not e[5]
                       and (ir is None or e[3] is None or e[3] <= ir)]
        if not self.r_sinr[r] or math.isnan(power_db):
            return COLLISION if interferers else 0
        b = self.r_budget[r]
        i_lin = 0.0
        for e in interferers:
            i_lin += e[4]
        sinr_db = power_db - 10 * math.log10(b.noise_lin + i_lin)
        u = uniform_at(int(self.k_biterr[link]), seq)
        if u < b.per(sinr_db, self.r_nbytes[r]):
            return COLLISION if interferers else BIT_ERRORS
        return 0

    def _release(self, j: int) -> None:
        """netem's tick ``j`` (at the end of step j - 1, once the frames of that step are in):
        the receptions it releases, their fates decided at arrival (``Interference.fate``;
        ``superseded``), the deliveries scheduled for their step of use. A reception a run
        never released (past its last tick) has no fate, as in the scalar run."""
        batch = self.release.pop(j, None)
        if batch is None:
            return
        cols = [np.concatenate(c) for c in zip(*batch, strict=True)]
        live = (cols[9] <= self.r_nsteps[cols[1]]) & ~self.r_stopped[cols[1]]
        if not live.all():
            cols = [a[live] for a in cols]
        ids, run, k_sub, links, lseq, ltx, t_arr, t_begin, lg, tick, power = cols
        n = ids.size
        if not n:
            return
        reason = np.zeros(n, np.int8)
        if self.superseded:
            sup = np.isin(ids, np.fromiter(self.superseded, np.int64, len(self.superseded)))
            reason[sup] = SUPERSEDED
            self.superseded -= set(ids[sup].tolist())
        for i in np.flatnonzero((reason == 0) & self.r_hd[run]).tolist():
            starts, ends = self.g_tx[int(self.k_dst[links[i]])]
            at = bisect_left(starts, int(t_arr[i]))     # its transmissions begun before the last bit
            if at and ends[at - 1] > t_begin[i]:         # (disjoint, in order: the latest ends last)
                reason[i] = HALF_DUPLEX
        for i in np.flatnonzero((reason == 0) & self.r_coll[run]).tolist():
            reason[i] = self._collide(j, int(run[i]), int(links[i]), int(lseq[i]), int(t_begin[i]),
                                      int(t_arr[i]), float(power[i]))
        self.fates.append((run, k_sub, links, lseq, ltx, reason, t_arr, tick, np.ones(n, bool)))
        ok = np.flatnonzero(reason == 0)
        if ok.size:
            dst_lane = self.pos_of[self.k_dst[links]]
            ok = ok[dst_lane[ok] >= 0]
            dtl = np.zeros(n, np.int64)
            dtl[ok] = self.L.dt_ns[dst_lane[ok]]
            self._use(ok, links, lg, ltx, t_arr, tick, k_sub, dtl, run)

    def _per(self, r: int, rng: float, bh) -> float:
        """The PER of run ``r``'s frame received at slant range ``rng``, or through the BELLHOP
        cell ``bh`` (``AcousticChannel._radiate``: power = ``level_db`` or the source level less
        the in-window loss; SNR = power - noise, the late arrivals' power added to the noise;
        ``LinkBudget.per`` of its bytes on air)."""
        b = self.r_budget[r]
        if bh is None:
            snr = b.level_db(rng) - b.noise_db
        else:
            power = b.source_level_db - bh[0]
            snr = power - (b.noise_db if bh[1] <= 0.0 else
                           10 * math.log10(b.noise_lin + self.r_sl_lin[r] * bh[1]))
        return b.per(snr, self.r_nbytes[r])

    def _speed(self, r: int, key: int) -> float:
        memo = self.r_speed[r]
        c = memo.get(key)
        if c is None:
            c = memo[key] = sound_speed_mps(self.runs[r].scn.channel, key / 10.0)
        return c

    def _burst(self, b, link: int, seq: int, t_ns: int) -> bool:
        """``netem.loss.burst_loss`` for one link (its chain advances in the link's frame order)."""
        from netem import physics

        u, u_loss = uniform2_at(self.k_burst_base[link], seq)
        if self.k_bad[link] is None:
            bad = u < b.p_gb_per_s / (b.p_gb_per_s + b.p_bg_per_s)
        else:
            bad = self.k_bad[link]
            dt_s = max(0, t_ns - self.k_at[link]) * 1e-9
            stay = (physics.ge_stay_bad if bad else physics.ge_stay_good)(b.p_gb_per_s, b.p_bg_per_s, dt_s)
            if u >= stay:
                bad = not bad
        self.k_bad[link], self.k_at[link] = bad, t_ns
        return u_loss < (b.loss_bad if bad else b.loss_good)

    def _receive(self, deliveries) -> None:
        """``Coordinator.receive`` of the frames used at this step, in the order the scalar
        vehicle takes them (by the netem tick that released them, then arrival, then submission)."""
        L = self.L
        dst, slot, g, stamp, t_arr, tick, k_tx, srank = (np.concatenate(c)
                                                         for c in zip(*deliveries, strict=True))
        lane = self.pos_of[dst]
        keep = lane >= 0
        if not keep.all():
            cols = (dst, slot, g, stamp, t_arr, tick, k_tx, srank, lane)
            dst, slot, g, stamp, t_arr, tick, k_tx, srank, lane = (a[keep] for a in cols)
        order = np.lexsort((srank, k_tx, t_arr, tick, lane))
        lane, slot, g, stamp, t_arr = lane[order], slot[order], g[order], stamp[order], t_arr[order]
        key = lane * max(self.D, 1) + slot
        new_first = False
        if np.unique(key).size == key.size:
            accept = ~L.nb_has[slot, lane] | (stamp > L.nb_stamp[slot, lane])
            first = ~L.nb_has[slot, lane]
            a_l, a_s = lane[accept], slot[accept]
            L.nb_g[a_s, a_l], L.nb_stamp[a_s, a_l] = g[accept], stamp[accept]
            L.nb_rx[a_s, a_l] = t_arr[accept]
            if first.any():
                new_first = True
                L.nb_rank[slot[first], lane[first]] = self._rank + np.arange(int(first.sum()))
                self._rank += int(first.sum())
            L.nb_has[a_s, a_l] = True
        else:
            for i in range(key.size):
                ln, sl = lane[i], slot[i]
                if L.nb_has[sl, ln] and stamp[i] <= L.nb_stamp[sl, ln]:
                    continue
                if not L.nb_has[sl, ln]:
                    L.nb_rank[sl, ln] = self._rank
                    self._rank += 1
                    new_first = True
                L.nb_has[sl, ln] = True
                L.nb_g[sl, ln], L.nb_stamp[sl, ln], L.nb_rx[sl, ln] = g[i], stamp[i], t_arr[i]
        if new_first and self.D > 2:
            L.nb_order = np.argsort(L.nb_rank, axis=0, kind="stable")

    def _diverge(self, bad, t, tau_raw) -> None:
        """The runs with a diverged lane stop: each says what its first diverged vehicle (in
        scenario order, as the scalar engine meets it) would have raised."""
        L = self.L
        x, gamma = L.x, L.gamma
        failed: set[int] = set()
        for lane in np.flatnonzero(bad):
            r = int(L.run[lane])
            if r in failed:
                continue
            failed.add(r)
            run = self.runs[r]
            first = min(np.flatnonzero(bad & (L.run == r)), key=lambda ln: L.col[ln])
            v = self.vehicles[L.gid[first]]
            xs = tuple(float(a[first]) for a in x)
            try:
                v._check(int(t[first]), xs, float(gamma[first]))
                tr = [float(a[first]) for a in tau_raw]
                v._diverged(int(t[first]), "|tau| [N, N m]", max(map(abs, tr)), LIMITS.force)
            except DivergedError as exc:
                run.error = str(exc)
                self.r_stopped[r] = True
            run.steps = int(t[first]) // run.dt_ns
        self._drop_runs(failed)

    def _finish(self, runs) -> None:
        L = self.L
        for r in runs:
            run = self.runs[r]
            if run.error is not None or run.final_gamma is not None:
                continue
            lanes = np.flatnonzero(L.run == r)
            run.final_gamma = {run.ids[L.col[ln]]: float(L.gamma[ln]) for ln in lanes}
            run.steps = run.n_steps
        self._drop_runs(set(runs))

    # -- the traces ---------------------------------------------------------------------
    def traces(self, wall_s: float) -> list[Trace]:
        reasons = np.array(REASONS, dtype=object)
        fates = np.array(["delivered"] + ["dropped"] * (len(REASONS) - 1), dtype=object)
        names = np.array([v.id for v in self.vehicles], dtype=object)
        per_run: list[list[Fate]] = [[] for _ in self.runs]
        if self.fates:
            run, k, links, seq, ttx, reason, tarr, tick, queued = (np.concatenate(c)
                                                                   for c in zip(*self.fates, strict=True))
            dlv = reason == 0
            # netem's order: tick by tick; in a tick the drops decided at transmit (in submission
            # order: step, sender, then receiver, by id), then what the tick released by arrival
            # (deliveries and drops decided at arrival; ties in submission order)
            by_arrival = np.where(queued, tarr, 0)
            order = np.lexsort((self.k_drank[links], self.k_srank[links], k, by_arrival, queued, tick, run))
            cols = (run, links, seq, ttx, reason, tarr, dlv, queued)
            run, links, seq, ttx, reason, tarr, dlv, queued = (a[order] for a in cols)
            t_rx = tarr.astype(object)
            t_rx[~dlv] = None
            rows = list(zip(np.where(queued, tarr, ttx).tolist(), names[self.k_src[links]].tolist(),
                            names[self.k_dst[links]].tolist(), seq.tolist(), ttx.tolist(),
                            fates[reason].tolist(), reasons[reason].tolist(), t_rx.tolist(), strict=True))
            bounds = np.searchsorted(run, np.arange(len(self.runs) + 1))
            per_run = [rows[bounds[r]:bounds[r + 1]] for r in range(len(self.runs))]
        tx: list[dict[str, list[int]]] = [{vid: [] for vid in run.ids} for run in self.runs]
        if self.tx_log:
            gid, t_tx = (np.concatenate(c) for c in zip(*self.tx_log, strict=True))
            order = np.argsort(gid, kind="stable")            # by vehicle, in time within one
            gid, t_tx = gid[order], t_tx[order]
            cuts = np.flatnonzero(np.diff(gid)) + 1
            for g, times in zip(gid[np.r_[0, cuts]].tolist(), np.split(t_tx, cuts), strict=True):
                r = int(self.L_run0[g])
                tx[r][self.runs[r].ids[int(self.L_col0[g])]] = times.tolist()
        out = []
        share = wall_s / len(self.runs) if self.runs else 0.0
        for r, run in enumerate(self.runs):
            scn = run.scn
            V, seg = len(run.ids), slice(run.base, run.base + run.rows * len(run.ids))
            tr = Trace(
                ids=run.ids, hears={k: list(v) for k, v in scn.hears().items()}, v_L=scn.fleet.speed,
                dt_s=scn.clock.dt_s, duration_s=run.steps * run.dt_ns * 1e-9,
                t_ns=nav_times(run.dt_ns, run.nav_ns, run.steps * run.dt_ns),
                gamma=self.o_gamma[seg].reshape(run.rows, V),
                position_m=self.o_pos[seg].reshape(run.rows, V, 3),
                e_norm_m=self.o_enorm[seg].reshape(run.rows, V), fates=per_run[r],
                final_gamma=run.final_gamma or {},
                frames_sent=int(self.r_frames[r]), tx_t_ns=tx[r], wall_s=share, engine="batched",
                error=run.error,
            )
            out.append(tr)
        return out


def run_batch(scns: list[sc.Scenario], *, kernel: str = "auto") -> list[Trace]:
    """Step the runs ``scns`` together; one ``Trace`` per scenario, equal to what
    ``fleet.trace.collect`` returns for it (``engine = "batched"``, ``wall_s`` the batch's
    wall time shared among the runs). Raises ValueError naming the reason for a scenario
    the batched engine does not run (``unsupported``). ``kernel``: the vehicle arithmetic
    compiled with numba (``shoal[fast]``; "auto" when it is installed) or as numpy array
    operations; both give the same doubles."""
    if not scns:
        return []
    for i, scn in enumerate(scns):
        why = unsupported(scn)
        if why is not None:
            raise ValueError(f"scenario {i} ({scn.fleet.name}): {why}")
    t0 = time.perf_counter()
    batch = _Batch(list(scns), kernel)
    batch.run()
    return batch.traces(time.perf_counter() - t0)


__all__ = ["run_batch", "unsupported"]
