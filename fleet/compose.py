"""The one factory: a scenario (and what a command adds to it) -> the roles of a fleet.

Every command asks it: ``shoal sim`` for all roles on a ``MemoryBus``, each live command
(``shoal netem``, ``agent``, ``modem``, ``record``, ``view``) for its own role on Zenoh. Nobody else
builds a hears-map, a channel or a node. The roles come in the order a discrete step
runs them: the medium, the vehicles in scenario order, the recorder, the viewer.

Where a newcomer adds a role: a class with the ``shoal.roles.Role`` methods, in the package
of its floor (a vehicle-like role in ``agents``, an observer in ``viz``), built here; every
driver (``fleet.clocks``) then runs it on every kind of clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.surface import SurfaceNode
from agents.vehicle import Vehicle, VehicleNode
from netem.channel import AcousticChannel
from netem.node import NetemNode
from shoal import scenario as sc
from shoal.clock import s_to_ns
from shoal.keys import Keys
from shoal.presence import Presence


@dataclass(frozen=True)
class ModemPlan:
    """A virtual Micromodem to build: its spec (``umodem.node.ModemSpec``), where its NMEA
    server puts what clients say (``inbox``) and how it answers them (``send``)."""

    spec: object
    inbox: object
    send: object


@dataclass(frozen=True)
class Ros2Plan:
    """A ROS 2 bridge to build (``shoal ros2``): its node on the ROS side's session
    (``viz.rmw_zenoh.RosNode``), the topics' namespace, and the ROS 2 vehicles: id -> the bus
    that speaks as that vehicle, and id -> (whom it hears, who hears it) as it announces."""

    node: object
    namespace: str
    vehicles: dict = field(default_factory=dict)
    announce: dict = field(default_factory=dict)


@dataclass
class Composition:
    keys: Keys
    roles: list = field(default_factory=list)
    medium: NetemNode | None = None
    vehicles: list[VehicleNode] = field(default_factory=list)
    recorder: object | None = None
    viewer: object | None = None
    modem: object | None = None

    @property
    def presence(self) -> Presence | None:
        return self.medium.presence if self.medium is not None else None

    def close(self) -> None:
        """Observers last: the recorder finishes its file with everything the others said."""
        for role in reversed(self.roles):
            role.close()


def open_topology(scn: sc.Scenario, secure: bool) -> bool:
    """Whether members may change who hears them at run time (``fleet.runtime_topology``)."""
    policy = scn.fleet.runtime_topology
    return policy == "open" or (policy == "auto" and not secure)


def compose(scn: sc.Scenario, bus, *, medium: bool = False, vehicles=(), heard_by=None,
            recorder=None, viewer=None, lead_ns: int = 0, paced_rtf: float | None = None,
            end_ns: int | None = None,
            flush_every_s: float = 1.0, foxglove: bool = True, foxglove_server=None,
            log=None, modem: ModemPlan | None = None, ros2: Ros2Plan | None = None,
            secure: bool = False, contain: bool = False) -> Composition:
    """The roles of ``scn`` on ``bus``.

    ``vehicles``: ids of the scenario's vehicles to run here; ``heard_by``: per id, who
    should hear it (a vehicle added at run time); ``recorder``: an open
    ``viz.mcap_io.McapRunWriter``; ``foxglove``: the recorder also writes Foxglove's channels
    (``viz.foxglove_bridge``); ``viewer``: a Rerun recording stream; ``foxglove_server``: a
    ``viz.foxglove_live.FoxgloveServer`` to feed instead (the Foxglove viewer); ``lead_ns``:
    the medium's lookahead and ``paced_rtf``: a paced netem's rtf (it holds a frame until the nav
    that places its receivers at its time is in: ``netem.node``); ``end_ns``: vehicles stop stepping there;
    ``modem``: a vehicle's virtual Micromodem (``shoal modem``), a stepped role like a vehicle;
    ``ros2``: the fleet as ROS 2 topics (``shoal ros2``), an observer like the viewers;
    ``secure``: the fleet runs under ``--tls`` (``fleet.runtime_topology = "auto"`` is then closed);
    ``contain``: the vehicles share a process (``shoal agent --ids``): one that stops stops alone.
    """
    keys = Keys(scn.fleet.name)
    comp = Composition(keys)
    dt_ns = s_to_ns(scn.clock.dt_s)
    if medium:
        channel = AcousticChannel(scn.channel, scn.hears(), scn.seed, ocean=scn.ocean)
        comp.medium = NetemNode(channel, bus, keys, scn.hears(), dt_ns=dt_ns, lead_ns=lead_ns,
                                paced_rtf=paced_rtf, nav_ns=s_to_ns(1.0 / scn.clock.nav_rate_hz),
                                open_topology=open_topology(scn, secure), scenario=sc.to_builtins(scn))
        comp.roles.append(comp.medium)
    by_id = {v.id: v for v in scn.vehicle}
    for vid in vehicles:
        cfg = by_id[vid]
        role = SurfaceNode(cfg, scn) if cfg.kind == "surface" else Vehicle(cfg, scn)
        node = VehicleNode(role, bus, keys, (heard_by or {}).get(vid, ()), end_ns=end_ns, contain=contain)
        comp.vehicles.append(node)
        comp.roles.append(node)
    if modem is not None:
        from umodem.node import ModemNode

        comp.modem = ModemNode(modem.spec, scn, bus, keys, modem.inbox, modem.send, end_ns=end_ns)
        comp.roles.append(comp.modem)
    if recorder is not None:
        from viz.foxglove_bridge import FoxgloveBridge
        from viz.recorder import RecorderNode

        comp.recorder = RecorderNode(recorder, bus, keys, flush_every_s=flush_every_s,
                                     foxglove=FoxgloveBridge(scn) if foxglove else None)
        comp.roles.append(comp.recorder)
    if viewer is not None:
        from viz.live_view import ViewerNode  # rerun-sdk is an extra: imported only to draw

        comp.viewer = ViewerNode(bus, keys, viewer, scn, log=log)
        comp.roles.append(comp.viewer)
    elif foxglove_server is not None:
        from viz.foxglove_live import FoxgloveViewerNode  # foxglove-sdk is an extra too

        comp.viewer = FoxgloveViewerNode(bus, keys, foxglove_server, scn, log=log)
        comp.roles.append(comp.viewer)
    elif ros2 is not None:
        from viz.ros2_bridge import Ros2Bridge, Topics  # rosbags is an extra too
        from viz.ros2_live import Ros2BridgeNode

        bridge = Ros2Bridge(scn, Topics(ros2.namespace))
        comp.viewer = Ros2BridgeNode(bus, keys, ros2.node, bridge, vehicles=ros2.vehicles,
                                     announce=ros2.announce, log=log)
        comp.roles.append(comp.viewer)
    return comp
