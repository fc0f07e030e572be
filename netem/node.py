"""The medium as a role (``shoal.roles``): an ``AcousticChannel`` bound to a ``Bus``.

Subscribes to every vehicle's ``acomms/tx`` (frames to transmit), ``nav`` (geometry),
``announce`` (whom a vehicle hears, who hears it) and ``netem/control`` (live channel
changes), and reads the fleet's presence. Publishes each delivery on
``shoal/<fleet>/<dst>/acomms/rx`` as soon as its fate is final (it carries its arrival
time; the receiver holds it until then), every fate and every membership change on
``shoal/<fleet>/netem/events``, and the hears-map on ``shoal/<fleet>/netem/topology``
whenever it changes and every ``topology_period_ns`` of simulation time.

The medium is opaque: it carries a frame's bytes with the sequence number of its
``AcommsTx`` and never parses them, so any application payload can use the channel.

``tick(t)`` means "every frame sent before t has reached me": it submits the queued
frames (in order of transmit time) and releases every delivery whose fate that makes
final. In a discrete or lockstep run the premise is exact. A paced netem ticks when a
frame comes, at ``now + lead_ns`` (its lookahead), and counts where the premise failed:
``submitted_late`` (a frame sent before a horizon already used to release deliveries
whose fate it could have changed: only channels with collisions, half-duplex or TDMA)
and ``released_late`` (a delivery published when its receiver's nav says it has already
stepped past the arrival: it will use it late).

Geometry: a frame sent at t_tx sees every vehicle where its latest nav at or before t_tx
put it, whenever that nav arrived, so the fates and delays of range-dependent channels
do not depend on the order in which processes ran. A paced netem (``paced_rtf``) holds a
frame until that nav is in for the sender and every live receiver (it comes from other
processes, often a few ms after the frame; at t = 0 a receiver had no nav at all, so the
first broadcast was decided without its range, unlike ``shoal sim``), but never past the
frame's deadline: its time plus the channel's smallest delay, less the lookahead and
``HOLD_MARGIN_NS``. Held that long, none of its deliveries is late; a receiver still
silent then (cut off, stalled) is decided with its latest nav and counted
``positions_late``. Where fates depend on one another (collisions, half-duplex, TDMA)
nothing is released past a held frame's time meanwhile. A channel whose fates do not depend
on geometry (no propagation, range gate or SNR: ``AcousticChannel.geometry_matters``) still
holds (the receiver's nav also says it is still there: a vehicle killed at 20.4 s must get
no fate of a frame sent at 20.5 s) but counts nothing: a late position cannot change a fate.

Callbacks only enqueue (thread-safe: Zenoh calls back on its own threads). Malformed
input is counted per kind, never raised: the medium keeps running whatever is thrown at it.
"""

from __future__ import annotations

from collections import Counter

from netem.channel import AcousticChannel
from shoal import messages as m
from shoal import scenario as sc
from shoal.bus import Bus, Inbox
from shoal.keys import Keys
from shoal.presence import Presence
from shoal.protocol import serve_scenario, serve_schemas
from shoal.trust import NavOrder

TOPOLOGY_PERIOD_NS = 10_000_000_000
HISTORY_SLACK_NS = 1_000_000_000     # keep nav this far behind the horizon (a paced netem's stragglers)
HOLD_MARGIN_NS = 200_000_000         # a paced netem decides a held frame this long before it must


class NetemNode:
    kind = "netem"
    id = "netem"
    stepped = False

    def __init__(
        self, channel: AcousticChannel, bus: Bus, keys: Keys, hears: dict[str, list[str]],
        *, dt_ns: int, lead_ns: int = 0, topology_period_ns: int = TOPOLOGY_PERIOD_NS,
        presence: Presence | None = None, nav_ns: int | None = None, paced_rtf: float | None = None,
        open_topology: bool = True,
        scenario: dict | None = None,
    ) -> None:
        """``scenario``: the resolved scenario to serve on ``shoal/<fleet>/scenario`` (the values a
        vehicle written elsewhere needs: its step, rates, gains, paths)."""
        self.channel, self.bus, self.keys = channel, bus, keys
        self.dt_ns, self.lead_ns = dt_ns, lead_ns
        self.nav_ns = nav_ns or dt_ns
        self.paced = paced_rtf is not None
        self._held: list[tuple[str, m.AcommsTx]] = []   # paced: frames waiting for their geometry
        self.positions_late = 0
        self.ranges_unknown = 0     # paced, geometry-free: fates recorded without a late receiver's range
        self.hears = {k: list(v) for k, v in hears.items()}
        self.channel.set_topology(self.hears)
        # closed (``fleet.runtime_topology``): the scenario's vehicles hear whom it says and
        # are heard by whom it says; a vehicle not in it may say whom it hears, never who
        # hears it (that would make others receive it: 573 extra fates in one attack)
        self.open_topology = open_topology
        self._scenario_ids = frozenset(hears) | {v for vs in hears.values() for v in vs}
        self._nav_in = Inbox()                        # (vid, raw nav payload)
        self._nav: dict[str, list[tuple[int, tuple[float, float, float]]]] = {}   # vid -> [(t_ns, position)]
        self._nav_order = NavOrder()                  # an older nav is a replay: never progress
        # the latest time a vehicle can have reached (the driver knows: the paced clock now
        # plus a skew allowance, the lockstep window's end); a nav beyond it is a forgery
        # that would lock its vehicle's real nav out as "older" (None: not checked)
        self.nav_horizon_ns = None
        self.inbox = Inbox()                          # (vid, AcommsTx) to transmit
        self.control = Inbox()                        # announcements and channel changes
        self._rejected: Counter = Counter()
        self.members: dict[tuple[str, str], bool] = {}
        self.changes: list[m.ChannelChange] = []
        self.submitted_late = self.released_late = 0
        self._horizon_used = 0                        # the latest known-horizon a release relied on
        self._topology_period_ns = topology_period_ns
        self._next_topology_ns = 0
        # One subscription for every input, dispatched here by kind: Zenoh keeps one
        # publisher's messages in order on one subscription, not across subscriptions (each
        # runs on a thread of its own). So a vehicle's frame always comes before its later
        # nav, and the fleet's progress netem reads from nav never outruns a frame it holds.
        self._dispatch = {"tx": self._on_tx, "nav": self._on_nav, "announce": self._on_announce,
                          "control": self._on_control, "diverged": self._on_diverged,
                          "failed": self._on_failed}
        self._subs = [bus.subscribe(keys.everything, self._on_message),
                      *serve_schemas(bus, keys)]      # the JSON Schema of every type on the wire
        if scenario is not None:
            self._subs.append(serve_scenario(bus, keys, scenario))
        self._joined_ns: dict[str, int] = {}             # agent -> netem's time when it (re)joined
        # A lost vehicle (its token gone) still receives the frames sent while it was there,
        # up to its last nav and one nav period; from the first frame sent after that it is
        # out of the channel's fan-out (no fates for a receiver that is not there) until it
        # comes back (its token again: it announces itself within a second)
        self._gone: dict[str, int] = {}                  # agent -> until when it received
        self._excluded: set[str] = set()
        self._first_tick_ns: int | None = None
        self._t_ns = 0                                # the latest tick (the energy figures' time)
        self.released: Counter = Counter()           # deliveries published, per receiver (this life)
        self._own_presence = presence is None
        self.presence = presence or Presence(bus, keys)
        self._token = bus.declare_token(keys.alive("netem", "netem"))

    # -- callbacks: decode, check, enqueue ------------------------------------------
    def _on_message(self, key: str, payload: bytes) -> None:
        handler = self._dispatch.get(self.keys.classify(key)[0])
        if handler is not None:        # everything else (its own output, others' stats) is not input
            handler(key, payload)

    def _on_tx(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        msg = m.decode_counted(payload, m.AcommsTx, self._rejected, "tx_decode")
        if msg is None:
            return
        if msg.vehicle_id != vid:
            self._rejected["tx_key_mismatch"] += 1
            return
        self.inbox.put((vid, msg))

    def _on_nav(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        if vid is not None:
            self._nav_in.put((vid, payload))

    def _on_announce(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        msg = m.decode_counted(payload, m.Announce, self._rejected, "announce_decode")
        if msg is None:
            return
        if msg.vehicle_id != vid:
            self._rejected["announce_key_mismatch"] += 1
            return
        self.control.put(msg)

    def _on_diverged(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        msg = m.decode_counted(payload, m.Diverged, self._rejected, "diverged_decode")
        if msg is not None and msg.vehicle_id == vid:
            self.control.put(msg)
        elif msg is not None:
            self._rejected["diverged_key_mismatch"] += 1

    def _on_failed(self, key: str, payload: bytes) -> None:
        kind, vid = self.keys.classify(key)
        msg = m.decode_counted(payload, m.PluginFailed, self._rejected, "failed_decode")
        if msg is not None and msg.vehicle_id == vid:
            self.control.put(msg)
        elif msg is not None:
            self._rejected["failed_key_mismatch"] += 1

    def _on_control(self, key: str, payload: bytes) -> None:
        msg = m.decode_counted(payload, m.ChannelSet, self._rejected, "control_decode")
        if msg is not None:
            self.control.put(msg)

    def _reconfigure(self, msg: m.ChannelSet, t_ns: int) -> m.ChannelChange:
        """Apply ``channel.*`` assignments to the running channel, validated as at load."""
        try:
            cfg = sc.reconfigured_channel(self.channel.cfg, msg.assignments)
            self.channel.configure(cfg)         # a BELLHOP table may refuse it (netem.bellhop)
        except sc.ScenarioError as exc:
            return m.ChannelChange(t_ns=t_ns, assignments=msg.assignments, applied=False, error=str(exc))
        return m.ChannelChange(t_ns=t_ns, assignments=msg.assignments, applied=True)

    # -- geometry ---------------------------------------------------------------------
    def _take_nav(self) -> None:
        """Decode the nav that came (every one: a malformed one is counted) into each
        vehicle's track, oldest first (one publisher's messages come in order)."""
        for vid, payload in self._nav_in.drain():
            msg = m.decode_counted(payload, m.NavFix, self._rejected, "nav_decode")
            if msg is None:
                continue
            if msg.vehicle_id != vid:
                self._rejected["nav_key_mismatch"] += 1
                continue
            if self.nav_horizon_ns is not None and msg.t_ns > self.nav_horizon_ns():
                self._rejected["nav_from_the_future"] += 1
                continue
            if not self._nav_order.accept(vid, msg.t_ns):
                self._rejected["nav_not_newer"] += 1      # a nav at or before its latest
                continue
            self._nav.setdefault(vid, []).append((msg.t_ns, msg.position_m))

    def progress_ns(self) -> int | None:
        """The simulation time of the slowest live vehicle, by its latest nav (None: none yet).

        A vehicle not heard yet counts too. One that was there when netem started counts as at
        t = 0: left out, one slow to start (a starved process) let the others run ahead of
        the frames it was about to send at t = 0 (seen on two loaded cores at rtf 400, also
        when netem's first tick came a few hundred ms of simulation time late). One that
        joins later counts as at its join: it may step from there (its bound is its join plus
        the lead), and its first frame, sent at its join or later, reaches the others in time."""
        self._take_nav()
        alive = self.presence.ids("agent")
        latest = []
        for vid in alive:
            track = self._nav.get(vid)
            if track:
                latest.append(track[-1][0])
            elif vid in self._joined_ns:
                latest.append(self._joined_ns[vid])
        return min(latest) if latest else None

    def positions_at(self, t_ns: int, vids) -> dict[str, tuple[float, float, float]]:
        """Each of ``vids`` where its latest nav at or before ``t_ns`` put it (if known)."""
        out = {}
        for vid in vids:
            for t, pos in reversed(self._nav.get(vid, ())):    # newest first: usually the first fits
                if t <= t_ns:
                    out[vid] = pos
                    break
        return out

    def _without_stale(self, vid: str, t_ns: int, positions: dict) -> dict:
        """Paced, on a channel whose fates no position changes: a frame released at its
        deadline before a receiver's (or its sender's) nav at its time came would report a
        range from an older nav, a number ``shoal sim`` never gives. Such a range is left
        unknown (None) instead, and counted (``ranges_unknown``): the fate is the same."""
        need = t_ns // self.nav_ns * self.nav_ns
        stale = {v for v in positions if self._nav[v][-1][0] < need}
        if not stale:
            return positions
        receivers = [v for v in self.channel.receivers_of(vid) if v in positions]
        if vid in stale:       # the sender's position unknown: every range is
            self.ranges_unknown += len(receivers)
            return {}
        self.ranges_unknown += sum(1 for v in receivers if v in stale)
        return {v: p for v, p in positions.items() if v not in stale}

    def _trim_history(self, horizon_ns: int) -> None:
        """Forget nav that no frame sent from ``horizon_ns`` on can need: per vehicle, keep
        the latest entry at or before the horizon and everything after it."""
        for track in self._nav.values():
            keep = 0
            for i in range(len(track) - 1, 0, -1):
                if track[i][0] <= horizon_ns:
                    keep = i
                    break
            if keep:
                del track[:keep]

    def _hold_until_ns(self, tx: m.AcommsTx) -> int:
        """When a held frame must be decided for none of its deliveries to be late."""
        return tx.t_ns + max(0, self.channel.min_delay_ns - self.lead_ns - HOLD_MARGIN_NS)

    def _geometry_known(self, incoming: list[tuple[str, m.AcommsTx]], t_ns: int
                        ) -> list[tuple[str, m.AcommsTx]]:
        """Paced: of the held frames and ``incoming``, in order of transmit time, those whose
        sender and live receivers have nav at their time's nav instant (the latest at or before
        it: what ``shoal sim`` uses), or whose deadline has come; the first that is neither
        holds every later one back (they are submitted in order of transmit time)."""
        queue = sorted(self._held + incoming, key=lambda item: (item[1].t_ns, item[0]))
        alive = self.presence.ids("agent")
        for i, (vid, tx) in enumerate(queue):
            need = tx.t_ns // self.nav_ns * self.nav_ns
            for v in (vid, *self.channel.receivers_of(vid)):
                track = self._nav.get(v)
                if v in alive and (not track or track[-1][0] < need):
                    break
            else:
                continue
            if t_ns >= self._hold_until_ns(tx):    # a receiver still silent: decided as it is
                if self.channel.geometry_matters:    # else no position could change a fate
                    self.positions_late += 1
                continue
            self._held = queue[i:]
            return queue[:i]
        self._held = []
        return queue

    # -- work -------------------------------------------------------------------------
    def _apply_announce(self, msg: m.Announce) -> bool:
        hears, heard_by = msg.hears, msg.heard_by
        if not self.open_topology:
            if heard_by:
                self._rejected["announce_heard_by_closed"] += 1
                heard_by = []
            if msg.vehicle_id in self._scenario_ids:
                if sorted(hears) != sorted(self.hears.get(msg.vehicle_id, [])):
                    self._rejected["announce_hears_closed"] += 1
                hears = self.hears.get(msg.vehicle_id, [])
        vid = msg.vehicle_id
        mine = [h for h in hears if h != vid]
        # the usual announce changes nothing (every vehicle says it once a second): seen without
        # copying the whole map (a copy each was O(n) an announce, O(n^2) a second at 1000)
        if self.hears.get(vid) == mine and all(other == vid or vid in self.hears.get(other, ())
                                              for other in heard_by):
            return False
        new = {k: list(v) for k, v in self.hears.items()}
        new[vid] = mine
        for other in heard_by:
            if other != msg.vehicle_id and msg.vehicle_id not in new.setdefault(other, []):
                new[other].append(msg.vehicle_id)
        if new == self.hears:
            return False
        self.hears = new
        self._apply_topology()
        return True

    def _apply_topology(self) -> None:
        """The hears-map less the vehicles that are gone, as the channel's fan-out."""
        self.channel.set_topology({k: v for k, v in self.hears.items() if k not in self._excluded})

    def _leave_out_the_gone(self, t_tx_ns: int) -> None:
        """Before a frame sent at ``t_tx_ns``: leave out every vehicle gone before it."""
        out = [v for v, until in self._gone.items() if t_tx_ns >= until and v not in self._excluded]
        if out:
            self._excluded.update(out)
            for v in out:
                self._nav.pop(v, None)         # where it was is no longer where anyone is
            self._apply_topology()

    def publish_topology(self, t_ns: int) -> None:
        msg = m.Topology(t_ns=t_ns, hears={k: list(v) for k, v in sorted(self.hears.items())})
        self.bus.publish(self.keys.topology, m.encode(msg))
        self._next_topology_ns = t_ns + self._topology_period_ns

    def _membership(self, t_ns: int) -> None:
        for (role, ident), alive in self.presence.changes():
            if self.members.get((role, ident)) == alive or (role, ident) == ("netem", "netem"):
                continue
            self.members[(role, ident)] = alive
            if role == "agent" and not alive:
                self._take_nav()               # its last nav came before its token went
                track = self._nav.get(ident)
                self._gone[ident] = track[-1][0] + self.nav_ns if track else self._joined_ns.get(ident, 0)
            elif role == "agent":
                self._gone.pop(ident, None)
                if ident in self._excluded:
                    self._excluded.discard(ident)
                    self._apply_topology()
                # a new life counts its deliveries from 0 (it subscribes before it declares
                # its token, so it receives every one counted from then on)
                self.released.pop(ident, None)
                # there at netem's start: at t = 0, wherever netem's first tick fell
                self._joined_ns[ident] = 0 if t_ns == self._first_tick_ns else max(t_ns, 0)
            self.bus.publish(self.keys.events, m.encode(m.Membership(
                t_ns=max(t_ns, 0), role=role, vehicle_id=ident, change="joined" if alive else "lost")))

    def tick(self, t_ns: int) -> None:
        """Take control input and membership changes, submit every queued frame, publish
        every delivery made final by "all frames sent before ``t_ns`` + lead are in"."""
        if self._first_tick_ns is None:
            self._first_tick_ns = t_ns
        self._t_ns = max(self._t_ns, t_ns)
        publish, events_key = self.bus.publish, self.keys.events
        self._membership(t_ns)
        changed = False
        for item in self.control.drain():
            if isinstance(item, m.Announce):
                changed |= self._apply_announce(item)
            elif isinstance(item, m.Diverged | m.PluginFailed):
                change = "diverged" if isinstance(item, m.Diverged) else "failed"
                self.bus.publish(events_key, m.encode(m.Membership(
                    t_ns=item.t_ns, role="agent", vehicle_id=item.vehicle_id, change=change)))
            else:
                change = self._reconfigure(item, t_ns)
                self.changes.append(change)
                publish(events_key, m.encode(change))
        if changed or t_ns >= self._next_topology_ns:
            self.publish_topology(t_ns)

        known = t_ns + self.lead_ns
        self._take_nav()
        pending = self.inbox.drain()
        if self.paced:
            pending = self._geometry_known(pending, t_ns)
            if self._held and self.channel.final_horizon_ns(0) is not None:
                known = min(known, self._held[0][1].t_ns)   # fates that a held frame may change
        if pending:
            pending.sort(key=lambda item: (item[1].t_ns, item[0]))
            # fates that depend on other frames, or the link layer's actions, which run in
            # time order among the frames: a frame before a horizon already used came late
            checked = self.channel.final_horizon_ns(0) is not None or self.channel.link_layer
            for vid, tx in pending:
                if checked and tx.t_ns < self._horizon_used:
                    self.submitted_late += 1
                if self._gone:
                    self._leave_out_the_gone(tx.t_ns)
                positions = self.positions_at(tx.t_ns, [vid, *self.channel.receivers_of(vid)])
                if self.paced and not self.channel.geometry_matters:
                    positions = self._without_stale(vid, tx.t_ns, positions)
                for ev in self.channel.submit(vid, tx.seq, tx.t_ns, tx.frame, positions):
                    publish(events_key, m.encode(ev))
        released = self.channel.release(known)
        if released or self.channel.link_layer:
            self._horizon_used = max(self._horizon_used, known)
            for rx, ev in released:
                if rx is not None:
                    track = self._nav.get(rx.vehicle_id)
                    if track and track[-1][0] > rx.t_ns:     # the receiver is already past it
                        self.released_late += 1
                    publish(self.keys.rx(rx.vehicle_id), m.encode(rx))
                    self.released[rx.vehicle_id] += 1
                publish(events_key, m.encode(ev))
        # Frames still to come are sent no earlier than the slowest live vehicle's latest nav
        # (one session's keys arrive in order) nor than a held frame: trimming by this
        # process's clock alone dropped the nav of vehicles a little behind it (a loaded
        # machine), and their frames were decided without ranges (44 of 2400 fates at rtf 50).
        floor = self.progress_ns()
        if self._held:
            floor = min(floor if floor is not None else known, self._held[0][1].t_ns)
        self._trim_history(min(known, known if floor is None else floor) - HISTORY_SLACK_NS)

    # -- the role -----------------------------------------------------------------------
    def due_ns(self) -> int | None:
        """When the next tick can release something (or the topology is due again)."""
        nxt = self.channel.next_final_ns()
        due = self._next_topology_ns
        if self._held:
            due = min(due, self._hold_until_ns(self._held[0][1]))
        return due if nxt is None else min(due, nxt - self.lead_ns)

    def has_input(self) -> bool:
        held = self._held and len(self._nav_in)
        return bool(len(self.inbox) or len(self.control) or self.presence.has_changes() or held)

    def heartbeat(self, t_ns: int) -> None:
        pass

    def counters(self) -> dict[str, int]:
        st = self.channel.stats
        link = {}
        if st.transmissions or st.acks:       # the link layer (netem.link) ran
            link = {"messages": st.messages, "transmissions": st.transmissions, "acks": st.acks,
                    "acks_delivered": st.acks_delivered,
                    **{f"acks_dropped_{k}": v for k, v in sorted(st.acks_dropped.items())},
                    **{f"arq_{k}": v for k, v in sorted(st.arq.items())}}
        return {"frames": st.frames, "delivered": st.delivered, "in_flight": self.channel.pending,
                "submitted_late": self.submitted_late, "released_late": self.released_late,
                "positions_late": self.positions_late, "ranges_unknown": self.ranges_unknown,
                **{f"dropped_{k}": v for k, v in sorted(st.dropped.items())}, **link}

    def values(self) -> dict[str, float]:
        """Joules per vehicle's modem up to the latest tick (``AcousticChannel.energy_j``), when
        the modem has power figures."""
        md = self.channel.modem
        if not (md.tx_w or md.rx_w or md.idle_w):
            return {}
        return {f"energy_j.{vid}": j for vid, j in self.channel.energy_j(self._t_ns).items()}

    def rejected(self) -> dict[str, int]:
        return dict(self._rejected)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        if self._own_presence:
            self.presence.close()
        self._token.undeclare()
