"""One vehicle as a pure, deterministic object, and the thin node binding it to a bus.

``Vehicle.step(t_ns, inbox)`` takes the frames received up to ``t_ns``, runs its
coordination law and its path-following controller on the state at ``t_ns``, returns the
nav message (when due, at ``clock.nav_rate_hz``) and the coordination frame (when its
broadcast trigger says so), then integrates the state over one ``dt`` with the input held.
Nothing here reads a wall clock or a bus.

The law, the trigger and the controller are plugins (``shoal.plugins``; the paper's are the
built-ins): the vehicle calls each once a step and nothing else of them. One that raises,
or answers what is not a number, stops the vehicle with ``PluginFailedError`` (one line
naming the plugin, the vehicle and t), as a divergence does.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from agents import dynamics
from agents import navigation as navigation_mod
from agents.coordination import Coordinator
from shoal import current as current_mod
from shoal import messages as m
from shoal.bus import Bus, Inbox
from shoal.clock import s_to_ns
from shoal.config import WORKING_AREA_M
from shoal.frame import CoordFrame, FrameError, decode_frame, encode_frame
from shoal.keys import Keys
from shoal.plugins import label
from shoal.scenario import Scenario, VehicleCfg

# Nav values are quantised at the source: 1e-6 for metres, m/s, gamma, N; 1e-8 for
# the quaternion, angles, rates and gamma-dot. Ground truth far finer than any
# sensor, and it makes a 1000 s paper recording 2.4x smaller (8.4 -> 3.5 MB,
# measured): full-precision float digits are incompressible noise.
# Order: state (13), rpy (3), gamma, gamma_dot, e (3), |e|, p_d (3), tau (3).
_NAV_SCALE = np.array(
    [1e6] * 3 + [1e8] * 4 + [1e6] * 3 + [1e8] * 3 + [1e8] * 3 + [1e6, 1e8] + [1e6] * 10
)


@dataclass(frozen=True)
class Limits:
    """What the model can mean. Beyond these (or not finite) the integration has diverged:
    bad input (a stiff or tiny vehicle, a path or a speed the controller cannot follow)
    rather than physics, and nothing downstream should be fed the numbers."""

    position_m: float = 10 * WORKING_AREA_M     # any coordinate
    speed_mps: float = 100.0                   # |v|; a small AUV does ~2.5 m/s
    rate_radps: float = 100.0                  # |omega|
    gamma: float = 1e12
    gamma_rate: float = 1e9                    # |gamma_dot| a law answers
    force: float = 1e9                         # any commanded tau, before the actuator limits


LIMITS = Limits()


class VehicleStopped(Exception):
    """The vehicle cannot go on; ``msg`` is what it says on the bus, ``str`` the one line to show."""

    msg: m.Diverged | m.PluginFailed


class DivergedError(VehicleStopped):
    """A vehicle's state, control or gamma diverged."""

    def __init__(self, msg: m.Diverged) -> None:
        value = "not finite" if msg.value is None else f"{msg.value:.3g}"
        super().__init__(f"{msg.vehicle_id} diverged at t = {msg.t_ns * 1e-9:.2f} s: {msg.quantity} = "
                         f"{value} (limit {msg.limit:g})")
        self.msg = msg


class PluginFailedError(VehicleStopped):
    """A vehicle's law, trigger or controller raised, or answered what is not a number."""

    def __init__(self, msg: m.PluginFailed) -> None:
        super().__init__(f"{msg.vehicle_id} stopped at t = {msg.t_ns * 1e-9:.2f} s: its {msg.kind} "
                         f"{msg.plugin} {msg.error}")
        self.msg = msg


@dataclass(slots=True)
class StepOutput:
    nav: m.Nav | None = None
    tx: m.AcommsTx | None = None
    estimate: m.NavEstimate | None = None


@dataclass(slots=True)
class VehicleCounters:
    steps: int = 0
    frames_sent: int = 0
    frames_used: int = 0
    rejected: Counter = field(default_factory=Counter)
    last_tx_ns: int | None = None      # the inter-event times of the trigger's frames:
    min_interval_ns: int | None = None  # the shortest,
    sum_interval_ns: int = 0            # and their sum (mean = sum / (frames_sent - 1))

    def sent(self, t_ns: int) -> None:
        self.frames_sent += 1
        if self.last_tx_ns is not None:
            gap = t_ns - self.last_tx_ns
            self.sum_interval_ns += gap
            if self.min_interval_ns is None or gap < self.min_interval_ns:
                self.min_interval_ns = gap
        self.last_tx_ns = t_ns


class Vehicle:
    kind = "auv"

    def __init__(self, cfg: VehicleCfg, scn: Scenario) -> None:
        self.id = cfg.id
        self.model = dynamics.Model.from_params(scn.vehicle_params(cfg))
        ctx = scn.plugin_context(cfg)
        self.path = ctx.path
        co = scn.coordination
        self.v_L, self.v_L_dot = scn.fleet.speed, scn.fleet.speed_dot
        self.law, self.trigger, self.controller = scn.plugins(cfg, ctx)
        self.coord = Coordinator(self.law, stale_after_s(co.stale_after_s, self.trigger), cfg.hears)
        self.dt_ns = s_to_ns(scn.clock.dt_s)
        self.dt_s = self.dt_ns * 1e-9
        self.nav_ns = s_to_ns(1.0 / scn.clock.nav_rate_hz)
        q0 = dynamics.quat_from_rpy(*cfg.start_rpy_rad)
        self.x: dynamics.State = (*cfg.start_position_m, *q0, *cfg.start_velocity_mps, 0.0, 0.0, 0.0)
        self.gamma = float(cfg.gamma0)
        self.v_r = scn.fleet.speed
        self.t_ns = 0
        self.seq = 0
        self._next_nav_ns = 0
        self.counters = VehicleCounters()
        # the water and what the vehicle believes (docs/OCEAN.md): none, and the truth, by default
        self.current = current_mod.for_vehicle(scn, cfg)
        nav_cfg = scn.nav(cfg)
        self.nav = navigation_mod.build(nav_cfg, scn.seed, cfg.id, self.x, self.dt_ns)
        self.navigates = nav_cfg.kind != "truth"
        self.broadcast_position = nav_cfg.broadcast_position
        self.x_hat: dynamics.State = self.x            # the state it steers by
        self._vc: tuple | None = None                  # the current met at the step's start (NED)
        self.publishes_estimate = (self.navigates or self.current is not None
                                   or scn.gains(cfg).current_compensation != "none")

    def start_at(self, t_ns: int) -> None:
        """Begin (or join) at step time ``t_ns`` with the initial state; for live agents
        that start after the fleet's epoch. Nav and broadcasts follow their grids."""
        if t_ns % self.dt_ns:
            raise ValueError(f"start time {t_ns} ns is not a multiple of dt ({self.dt_ns} ns)")
        self.t_ns = t_ns
        for kind, plugin in (("law", self.law), ("trigger", self.trigger), ("controller", self.controller)):
            start = getattr(plugin, "start_at", None)
            if start is not None:
                try:
                    start(t_ns)
                except Exception as exc:
                    self._plugin_failed(t_ns, kind, plugin, exc)
        self._next_nav_ns = -(-t_ns // self.nav_ns) * self.nav_ns

    # -- inputs -------------------------------------------------------------------
    def receive(self, rx: m.AcommsRx) -> None:
        """Take one received frame (strictly decoded; rejects are counted)."""
        try:
            frame = decode_frame(rx.frame)
        except FrameError as exc:
            self.counters.rejected[exc.kind] += 1
            return
        if frame.src != rx.src:
            self.counters.rejected["src_mismatch"] += 1
            return
        if rx.vehicle_id != self.id:
            self.counters.rejected["wrong_receiver"] += 1
            return
        if frame.position_m is not None and rx.owtt_range_m is not None:
            # a sender that says where it was at its stamp: the travel time is a range to it
            self.nav.take_range(frame.src, frame.seq, frame.t_ns, rx.owtt_range_m, frame.position_m,
                                frame.sigma_m)
        if frame.gamma is None:
            return                          # a fix source (a surface node): nothing to coordinate
        if self.coord.receive(frame.src, frame.gamma, frame.t_ns, rx.t_ns):
            self.counters.frames_used += 1
        else:
            self.counters.rejected["stale_or_not_neighbour"] += 1

    # -- one step -----------------------------------------------------------------
    def step(self, t_ns: int, inbox: list[m.AcommsRx] = ()) -> StepOutput:
        if t_ns != self.t_ns:
            raise ValueError(f"{self.id}: state is at {self.t_ns} ns, asked to step at {t_ns} ns")
        for rx in inbox:
            self.receive(rx)
        x, gamma = self.x, self.gamma
        self._check(t_ns, x, gamma)
        # the controller steers by the estimate (the truth unless the vehicle navigates)
        x_hat = self.nav.observe(t_ns, x) if self.navigates else x
        self.x_hat = x_hat
        try:
            v_r, n_active = self.coord.rate(t_ns, gamma)
            ok = abs(v_r) <= LIMITS.gamma_rate       # False for nan, TypeError for what is no number
        except Exception as exc:
            self._plugin_failed(t_ns, "law", self.law, exc)
        if not ok:
            self._plugin_failed(t_ns, "law", self.law, f"answered gamma_dot = {v_r!r} (a finite "
                                f"number of magnitude <= {LIMITS.gamma_rate:g} was expected)")
        pd, pd1, pd2 = self.path.eval(gamma)
        try:
            tau_raw, e = self.controller.control(t_ns, x_hat, gamma, v_r, pd, pd1, pd2)
            t0, t1, t2 = tau_raw
            e0, e1, e2 = e
        except Exception as exc:
            self._plugin_failed(t_ns, "controller", self.controller, exc)
        f = LIMITS.force
        if not (abs(t0) <= f and abs(t1) <= f and abs(t2) <= f):
            self._diverged(t_ns, "|tau| [N, N m]", max(map(abs, tau_raw)), f)
        tau = self.model.clip(tau_raw)
        cur = None if self.current is None else self.current.at(t_ns, x[2])
        self._vc = None if cur is None else cur[:3]

        out = StepOutput()
        try:
            send = self.trigger.due(t_ns, gamma)
        except Exception as exc:
            self._plugin_failed(t_ns, "trigger", self.trigger, exc)
        if send:
            pos = (x_hat[0], x_hat[1], x_hat[2]) if self.broadcast_position else None
            frame = encode_frame(CoordFrame(self.id, self.seq, t_ns, gamma, pos, self.nav.sigma_m))
            out.tx = m.AcommsTx(t_ns=t_ns, vehicle_id=self.id, seq=self.seq, frame=frame)
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            self.counters.sent(t_ns)
        if t_ns >= self._next_nav_ns:
            out.nav = self._nav(t_ns, x, gamma, v_r, e, pd, tau, n_active)
            if self.publishes_estimate:
                out.estimate = self._estimate(t_ns, x_hat)
            self._next_nav_ns += self.nav_ns

        if cur is None:
            self.x = dynamics.step(x, tau, self.model.fast, self.dt_s)
        else:
            self.x = dynamics.step_current(x, tau, self.model.fast, (*cur, x[2]), self.dt_s)
        self.gamma = gamma + v_r * self.dt_s
        self.v_r = v_r
        self.t_ns = t_ns + self.dt_ns
        self.counters.steps += 1
        return out

    def _check(self, t_ns: int, x, gamma: float) -> None:
        """The state at ``t_ns`` is finite and within ``LIMITS`` (comparisons with nan fail,
        so nan is caught too); else ``DivergedError``. ~1 us of a ~27 us step."""
        lim = LIMITS
        p = lim.position_m
        if not (abs(x[0]) <= p and abs(x[1]) <= p and abs(x[2]) <= p):
            self._diverged(t_ns, "|position| [m]", max(abs(x[0]), abs(x[1]), abs(x[2])), p)
        v2 = x[7] * x[7] + x[8] * x[8] + x[9] * x[9]
        if not v2 <= lim.speed_mps * lim.speed_mps:
            self._diverged(t_ns, "|v| [m/s]", math.sqrt(v2), lim.speed_mps)
        w2 = x[10] * x[10] + x[11] * x[11] + x[12] * x[12]
        if not w2 <= lim.rate_radps * lim.rate_radps:
            self._diverged(t_ns, "|omega| [rad/s]", math.sqrt(w2), lim.rate_radps)
        q2 = x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6]
        if not 0.5 <= q2 <= 2.0:          # a unit quaternion, renormalised each step
            self._diverged(t_ns, "|q|^2", q2, 1.0)
        if not abs(gamma) <= lim.gamma:
            self._diverged(t_ns, "|gamma|", abs(gamma), lim.gamma)

    def _diverged(self, t_ns: int, quantity: str, value: float, limit: float):
        raise DivergedError(m.Diverged(t_ns=t_ns, vehicle_id=self.id, quantity=quantity,
                                       value=value if math.isfinite(value) else None, limit=limit))

    def _plugin_failed(self, t_ns: int, kind: str, plugin, why: Exception | str):
        text = why if isinstance(why, str) else f"raised {type(why).__name__}: {why}"
        text = " ".join(text.split())[:300]
        raise PluginFailedError(m.PluginFailed(t_ns=t_ns, vehicle_id=self.id, kind=kind, plugin=label(plugin),
                                               error=text)) from (None if isinstance(why, str) else why)

    def _nav(self, t_ns, x, gamma, v_r, e, pd, tau, n_active) -> m.Nav:
        rpy = dynamics.rpy_from_quat(x[3], x[4], x[5], x[6])
        e_norm = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        q = (np.rint(np.array((*x, *rpy, gamma, v_r, *e, e_norm, *pd, *tau)) * _NAV_SCALE)
             / _NAV_SCALE).tolist()
        return m.Nav(
            t_ns=t_ns,
            vehicle_id=self.id,
            position_m=(q[0], q[1], q[2]),
            quaternion=(q[3], q[4], q[5], q[6]),
            velocity_mps=(q[7], q[8], q[9]),
            omega_radps=(q[10], q[11], q[12]),
            rpy_rad=(q[13], q[14], q[15]),
            gamma=q[16],
            gamma_dot=q[17],
            e_m=(q[18], q[19], q[20]),
            e_norm_m=q[21],
            path_point_m=(q[22], q[23], q[24]),
            tau=(q[25], q[26], q[27]),
            neighbours_active=n_active,
        )

    def _estimate(self, t_ns: int, x_hat) -> m.NavEstimate:
        """The estimate beside the nav (quantised as the nav is)."""
        r6 = lambda v: round(v, 6)  # noqa: E731
        r8 = lambda v: round(v, 8)  # noqa: E731
        rpy = dynamics.rpy_from_quat(x_hat[3], x_hat[4], x_hat[5], x_hat[6])
        c = self.nav.counters
        c_hat = getattr(self.controller, "current_estimate", None)
        return m.NavEstimate(
            t_ns=t_ns, vehicle_id=self.id, navigation=self.nav.kind,
            position_m=(r6(x_hat[0]), r6(x_hat[1]), r6(x_hat[2])),
            rpy_rad=(r8(rpy[0]), r8(rpy[1]), r8(rpy[2])),
            velocity_mps=(r6(x_hat[7]), r6(x_hat[8]), r6(x_hat[9])),
            sigma_m=r6(self.nav.sigma_m),
            current_mps=None if self._vc is None else tuple(map(r6, self._vc)),
            current_estimate_mps=None if c_hat is None else tuple(map(r6, c_hat)),
            fixes_used=c["fixes_used"], ranges_used=c["ranges_used"], ranges_rejected=c["ranges_rejected"],
        )

    @property
    def position(self) -> tuple[float, float, float]:
        return self.x[0], self.x[1], self.x[2]


def stale_after_s(explicit: float | None, trigger) -> float:
    """How long a neighbour's latest frame keeps it active: ``coordination.stale_after_s``, or
    1.5 x the longest silence of the trigger (its ``max_interval_s``: periodic, the broadcast
    period; event, ``max_silence_s``), or for ever (inf) when the trigger has no such bound."""
    if explicit is not None:
        return explicit
    longest = getattr(trigger, "max_interval_s", None)
    return 1.5 * longest if longest is not None else math.inf


LATENESS_KEPT = 10_000      # per report: the lateness of each frame used (a bounded sample)
MARKS_KEPT = 8              # gamma at the last marks, for status lines that compare vehicles


class VehicleNode:
    """A ``Vehicle`` as a role (``shoal.roles``): callbacks enqueue, ``tick`` does the work.

    Receives ``acomms/rx`` (frames for this vehicle) and the medium's topology (whom this
    vehicle hears: it changes when vehicles join at run time); publishes ``nav``,
    ``acomms/tx`` and, on ``announce()`` (at its first tick and every heartbeat), whom it
    hears and who hears it, so that netem can route frames to and from a vehicle it did
    not know. A received frame is held until the first step at or after its arrival
    time; one used at a later step than that is counted ``frames_used_late`` (the one
    fidelity defect a live fleet can have: a discrete run never has any).
    """

    kind = "agent"
    stepped = True

    def __init__(self, vehicle: Vehicle, bus: Bus, keys: Keys, heard_by: list[str] = (),
                 end_ns: int | None = None, contain: bool = False) -> None:
        self.vehicle, self.bus, self.keys = vehicle, bus, keys
        self.id = vehicle.id
        # hosted beside others (``shoal agent --ids``): a vehicle that stops (diverged, its
        # plugin raised) stops alone; its token goes, so netem lets it go, and the rest go on
        self.contain = contain
        self.stopped: VehicleStopped | None = None
        # a lockstep driver reports the window a vehicle stopped in (its last puts counted)
        # before its token goes: it sets this, and calls ``leave()`` after that report
        self.defer_leave = False
        self.leaving = False
        self.heard_by = list(heard_by)
        self.end_ns = end_ns
        self.inbox = Inbox()
        self.topology = Inbox()
        self._pending: list[m.AcommsRx] = []      # received, arrival time not reached yet
        self._rejected: Counter = Counter()
        self.frames_used_late = 0
        self._lateness: list[int] = []
        # gamma at every multiple of mark_ns of simulation time (the driver sets the spacing):
        # reports of different vehicles, made at different moments, share these times
        self.mark_ns = 10_000_000_000
        self._marks: dict[int, float] = {}
        self._subs = [
            bus.subscribe(keys.rx(vehicle.id), self._on_rx),
            bus.subscribe(keys.topology, self._on_topology),
        ]
        self._token = bus.declare_token(keys.alive("agent", vehicle.id))
        self._announced = False

    def _on_rx(self, key: str, payload: bytes) -> None:
        msg = m.decode_counted(payload, m.AcommsRx, self._rejected, "rx_decode")
        if msg is not None:
            self.inbox.put(msg)

    # the latest topology decoded in this process, by its bytes: every vehicle gets the same
    # map of the whole fleet, and n vehicles decoding it each was O(n^2) (4 s of 51 at 600)
    _topology_seen: tuple[bytes, m.Topology] | None = None

    def _on_topology(self, key: str, payload: bytes) -> None:
        seen = VehicleNode._topology_seen
        if seen is not None and seen[0] == payload:
            self.topology.put(seen[1])
            return
        msg = m.decode_counted(payload, m.Topology, self._rejected, "topology_decode")
        if msg is not None:
            VehicleNode._topology_seen = (bytes(payload), msg)
            self.topology.put(msg)

    def announce(self, t_ns: int) -> None:
        msg = m.Announce(t_ns=t_ns, vehicle_id=self.vehicle.id,
                         hears=sorted(self.vehicle.coord.neighbours), heard_by=self.heard_by)
        self.bus.publish(self.keys.announce(self.vehicle.id), m.encode(msg))
        self._announced = True

    # -- the role ---------------------------------------------------------------------
    def due_ns(self) -> int | None:
        if self.stopped is not None:
            return None
        t = self.vehicle.t_ns
        return None if self.end_ns is not None and t >= self.end_ns else t

    def has_input(self) -> bool:
        return False          # frames wait for their step: a vehicle ticks on its grid only

    def start_at(self, t_ns: int) -> None:
        self.vehicle.start_at(t_ns)

    def tick(self, t_ns: int) -> StepOutput:
        if not self._announced:
            self.announce(t_ns)
        if len(self.topology):
            latest = self.topology.drain()[-1]
            mine = latest.hears.get(self.vehicle.id)
            if mine is not None and set(mine) != self.vehicle.coord.neighbours:
                self.vehicle.coord.set_neighbours(mine)
        if len(self.inbox):
            self._pending.extend(self.inbox.drain())
        due: list[m.AcommsRx] = []
        if self._pending:
            due = [rx for rx in self._pending if rx.t_ns <= t_ns]
            self._pending = [rx for rx in self._pending if rx.t_ns > t_ns] if len(due) < len(
                self._pending) else []
        dt = self.vehicle.dt_ns
        for rx in due:
            late = t_ns - rx.t_ns
            if late >= dt:
                self.frames_used_late += 1
            if len(self._lateness) < LATENESS_KEPT:
                self._lateness.append(late)
        if t_ns % self.mark_ns == 0:
            self._marks[t_ns] = self.vehicle.gamma
            if len(self._marks) > MARKS_KEPT:
                del self._marks[min(self._marks)]
        try:
            out = self.vehicle.step(t_ns, due)
        except VehicleStopped as exc:       # said on the bus (netem records it), then stop
            key = self.keys.diverged if isinstance(exc, DivergedError) else self.keys.failed
            self.bus.publish(key(self.id), m.encode(exc.msg))
            if not self.contain:
                raise
            self.stopped = exc
            if self.defer_leave:
                self._unsubscribe()
                self.leaving = True
            else:
                self._leave()
            return StepOutput()
        if out.nav is not None:
            self.bus.publish(self.keys.nav(self.vehicle.id), m.encode(out.nav))
        if out.estimate is not None:
            self.bus.publish(self.keys.nav_estimate(self.vehicle.id), m.encode(out.estimate))
        if out.tx is not None:
            self.bus.publish(self.keys.tx(self.vehicle.id), m.encode(out.tx))
        return out

    def heartbeat(self, t_ns: int) -> None:
        if self.stopped is None:
            self.announce(t_ns)        # a restarted netem learns whom this vehicle hears

    def counters(self) -> dict[str, int]:
        c = self.vehicle.counters
        out = {"steps": c.steps, "frames_sent": c.frames_sent, "frames_used": c.frames_used,
               "frames_used_late": self.frames_used_late}
        if c.min_interval_ns is not None:      # the trigger's inter-event times, in ns
            out["tx_interval_min_ns"] = c.min_interval_ns
            out["tx_interval_sum_ns"] = c.sum_interval_ns
        return out

    def rejected(self) -> dict[str, int]:
        return dict(self.vehicle.counters.rejected + self._rejected)

    def values(self) -> dict[str, float]:
        """For a status line: gamma now, the rate last commanded, and gamma at the last marks
        (``gamma@<t_s>``: compare vehicles at one time, whenever each reported)."""
        out = {"gamma": self.vehicle.gamma, "gamma_dot": self.vehicle.v_r}
        out.update({f"gamma@{t * 1e-9:g}": g for t, g in self._marks.items()})
        return out

    @property
    def sim_time_ns(self) -> int:
        return self.vehicle.t_ns

    def take_lateness(self) -> list[int]:
        """Per frame used since the last call: the step time that used it minus its arrival."""
        out, self._lateness = self._lateness, []
        return out

    def _unsubscribe(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []

    def leave(self) -> None:
        """A stopped vehicle's token goes (after the report of its last window)."""
        self.leaving = False
        self._leave()

    def _leave(self) -> None:
        self._unsubscribe()
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def close(self) -> None:
        self._leave()
