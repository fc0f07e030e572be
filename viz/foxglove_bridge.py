"""shoal messages -> Foxglove's own message types, as JSON (what Foxglove's 3-D panel draws).

Foxglove (and Lichtblick, its open fork) draw in the 3-D panel only channels whose schema
is one of Foxglove's (``foxglove.SceneUpdate``, ``foxglove.FrameTransforms``, ...), each
entity placed in a named frame. This bridge makes those messages from shoal's; the recorder
writes them into every recording beside shoal's own channels, and ``shoal view --foxglove``
serves them live. It needs no Foxglove package: the messages are plain JSON, checked against
Foxglove's JSON Schemas (``viz/foxglove_schemas/``, vendored).

Like the Rerun bridge it is pure: ``FoxgloveBridge.feed(msg)`` returns ``(topic, message,
log_time_ns)`` tuples (``message`` a dict of the topic's schema) and keeps only what the
next message needs (latest positions, when each vehicle was last drawn). Times are
simulation time (from ``t_ns``, so a run starts at 1970-01-01 in Foxglove's clock).

Frames:

    map            root, z up (ENU: x east, y north, z up), REP-103's convention and a name
                   Foxglove's 3-D panel picks as display frame by itself
      world        shoal's NED frame (x north, y east, z down): every position in shoal;
                   map -> world is a fixed rotation of 180 deg about (1, 1, 0)/sqrt(2)
        auv1 ...   each vehicle's body frame (x forward, y starboard, z down) at its CG

Topics (``TOPICS``):

    foxglove/tf_static  FrameTransforms  map -> world, once (its own topic, so that the
                                         latest message of the topic is always the root)
    foxglove/tf         FrameTransforms  world -> <vid>, per nav sample drawn
    foxglove/paths      SceneUpdate      every scenario vehicle's path, once (static)
    foxglove/vehicles   SceneUpdate      a box with an arrow at the nose and a label (id and
                                         gamma) in the vehicle's frame, per nav sample drawn
    foxglove/links      SceneUpdate      a delivered frame: a line sender -> receiver
    foxglove/drops      SceneUpdate      a dropped frame: a red sphere at the receiver,
                                         the reason in the entity's metadata

Rate: a vehicle is drawn at most every ``period_ns`` of simulation time, on the grid
k x period (the recorder: 2 Hz, ``RECORDING_PERIOD_NS``; full-rate nav stays on shoal's
own channels; the live server: every sample); every channel event is drawn. Numbers are
rounded where no eye can tell (positions to 1 mm, quaternions to 1e-6) so the JSON stays
short.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import msgspec

from shoal import messages as m
from shoal import scenario as sc
from viz.scene import Feeder, Palette, path_samples

SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
SCENE_UPDATE = "foxglove.SceneUpdate"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"
TF_STATIC, TF = "foxglove/tf_static", "foxglove/tf"
PATHS, VEHICLES, LINKS, DROPS = "foxglove/paths", "foxglove/vehicles", "foxglove/links", "foxglove/drops"
TOPICS = {TF_STATIC: FRAME_TRANSFORMS, TF: FRAME_TRANSFORMS, PATHS: SCENE_UPDATE,
          VEHICLES: SCENE_UPDATE, LINKS: SCENE_UPDATE, DROPS: SCENE_UPDATE}

ROOT, WORLD = "map", "world"
H = math.sqrt(0.5)
NED_IN_ENU = (H, H, 0.0, 0.0)           # (x, y, z, w): 180 deg about (1, 1, 0)/sqrt(2)
RECORDING_PERIOD_NS = 500_000_000       # vehicles drawn at 2 Hz in a recording
VEHICLE_LIFETIME_NS = 2_000_000_000     # a vehicle no longer heard from fades after 2 s
FRAME_LIFETIME_NS = 1_000_000_000       # a delivered or dropped frame shows for 1 s
PATH_POINTS = 400                       # the paper's 1.28 turns: 0.4 m chords, 1 mm off the helix
BODY_M = (1.6, 0.19, 0.19)              # REMUS 100: 1.6 m long, 0.19 m in diameter
DROP_COLOUR = (200, 0, 0)


@cache
def schema_json(name: str) -> bytes:
    """Foxglove's JSON Schema of ``name`` (``foxglove.SceneUpdate``, ...), minified."""
    text = (SCHEMA_DIR / f"{name.removeprefix('foxglove.')}.json").read_text(encoding="utf-8")
    return json.dumps(json.loads(text), separators=(",", ":")).encode()


def encode(message: dict) -> bytes:
    """Compact JSON (no spaces, UTF-8): what goes on a Foxglove channel. msgspec's encoder:
    a third of ``json.dumps``'s time on these messages."""
    return _encoder.encode(message)


_encoder = msgspec.json.Encoder()
_DROP_SIZE = {"x": 0.5, "y": 0.5, "z": 0.5}


# -- Foxglove's value types ------------------------------------------------------------------

def _time(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _vec(p) -> dict:
    return {"x": round(float(p[0]), 3), "y": round(float(p[1]), 3), "z": round(float(p[2]), 3)}


def _quat(xyzw) -> dict:
    x, y, z, w = xyzw
    return {"x": round(x, 6), "y": round(y, 6), "z": round(z, 6), "w": round(w, 6)}


# What is drawn the same every time is built once and shared between messages: the bridge's
# messages are only ever encoded, never changed (``coalesce`` merges into new lists), and the
# empty lists are tuples. At 200 vehicles the Foxglove channels were half the recorder's CPU.
@cache
def _colour(rgb, a: float = 1.0) -> dict:
    return {"r": round(rgb[0] / 255, 3), "g": round(rgb[1] / 255, 3), "b": round(rgb[2] / 255, 3), "a": a}


def _pose(position=(0.0, 0.0, 0.0), xyzw=(0.0, 0.0, 0.0, 1.0)) -> dict:
    return {"position": _vec(position), "orientation": _quat(xyzw)}


_ORIGIN = _pose()
_NONE = ()


def _line(points, rgb, thickness_m: float) -> dict:
    return {"type": 0, "pose": _ORIGIN, "thickness": thickness_m, "scale_invariant": False,
            "points": [_vec(p) for p in points], "color": _colour(rgb), "colors": _NONE, "indices": _NONE}


def entity(t_ns: int, frame_id: str, eid: str, lifetime_ns: int = 0, *, frame_locked: bool = False,
           metadata: dict[str, str] | None = None, **primitives) -> dict:
    """A ``foxglove.SceneEntity``: every field the schema requires, primitives given by kind
    (``cubes=[...]``, ``lines=[...]``, ...). A lifetime of 0 keeps it until replaced."""
    return {"timestamp": _time(t_ns), "frame_id": frame_id, "id": eid,
            "lifetime": _time(lifetime_ns), "frame_locked": frame_locked,
            "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
            **{kind: primitives.get(kind, _NONE) for kind in _PRIMITIVES}}


_PRIMITIVES = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def scene_update(*entities: dict) -> dict:
    return {"deletions": [], "entities": list(entities)}


def frame_transform(t_ns: int, parent: str, child: str, position, xyzw) -> dict:
    return {"transforms": [{"timestamp": _time(t_ns), "parent_frame_id": parent, "child_frame_id": child,
                            "translation": _vec(position), "rotation": _quat(xyzw)}]}


def coalesce(items) -> list[tuple[str, dict, int]]:
    """Items of one topic and one time merged into one message (entities, or transforms,
    in the order they came); first appearance decides the order of the messages.

    The recorder and the live server pass each batch through this: a step of the paper's
    fleet draws three vehicles at once and decides up to four fates at once, and in MCAP a
    message costs framing and a 16-byte index entry on top of its content (measured on the
    paper's run: 20 002 messages one by one, +1.25 MB or +35 %; merged, 6 002 messages,
    +0.91 MB or +25 %). One message per (topic, time) also hands a player that shows the
    latest message of a topic every vehicle at once."""
    merged: dict[tuple[str, int], tuple[str, dict, int]] = {}
    for topic, msg, t_ns in items:
        have = merged.get((topic, t_ns))
        if have is None:
            merged[(topic, t_ns)] = (topic, msg, t_ns)
        else:
            into = have[1]
            for field in ("transforms", "entities", "deletions"):
                if field in msg:
                    into[field] = into[field] + msg[field]
    return list(merged.values())


# -- the bridge ------------------------------------------------------------------------------

class FoxgloveBridge(Feeder):
    def __init__(self, scn: sc.Scenario | None = None, period_ns: int | None = RECORDING_PERIOD_NS) -> None:
        """``period_ns``: how often a vehicle is drawn (None: at every nav sample)."""
        self.scn, self.period_ns = scn, period_ns
        self.palette = Palette(scn.ids() if scn is not None else ())
        self.positions: dict[str, tuple[float, float, float]] = {}
        self._next_ns: dict[str, int] = {}        # vehicle -> the earliest time it is drawn again
        self._bodies: dict[str, tuple[dict, dict, dict]] = {}
        self._paths: list[tuple[str, dict]] | None = None

    def static(self, t_ns: int = 0, duration_s: float | None = None) -> list[tuple[str, dict, int]]:
        """The root transform, and the scenario's paths (if there is a scenario), stamped
        ``t_ns`` (a recording: 0; a live server sends them again as players join)."""
        out = [(TF_STATIC, frame_transform(t_ns, ROOT, WORLD, (0.0, 0.0, 0.0), NED_IN_ENU), t_ns)]
        if self.scn is not None:
            if self._paths is None:
                self._paths = [(vid, _line(p, self.palette.colour(vid), 0.05))
                               for vid, p in path_samples(self.scn, duration_s, PATH_POINTS)]
            paths = [entity(t_ns, WORLD, f"path/{vid}", lines=[line]) for vid, line in self._paths]
            out.append((PATHS, scene_update(*paths), t_ns))
        return out


    def nav(self, nav: m.Nav) -> list[tuple[str, dict, int]]:
        vid, t = nav.vehicle_id, nav.t_ns
        self.positions[vid] = nav.position_m
        if self.period_ns is not None:
            if t < self._next_ns.get(vid, 0):
                return []
            self._next_ns[vid] = (t // self.period_ns + 1) * self.period_ns
        cube, arrow, label = self._body(vid)
        w, x, y, z = nav.quaternion
        body = entity(t, vid, vid, VEHICLE_LIFETIME_NS, frame_locked=True, cubes=[cube], arrows=[arrow],
                      texts=[{**label, "text": f"{vid} γ {nav.gamma:.2f}"}])
        return [(TF, frame_transform(t, WORLD, vid, nav.position_m, (x, y, z, w)), t),
                (VEHICLES, scene_update(body), t)]

    def _body(self, vid: str) -> tuple[dict, dict, dict]:
        """A vehicle's box, the arrow at its nose and its label's place: the same at every sample."""
        have = self._bodies.get(vid)
        if have is not None:
            return have
        rgb, (length, width, _) = self.palette.colour(vid), BODY_M
        cube = {"pose": _pose(), "size": _vec(BODY_M), "color": _colour(rgb)}
        arrow = {"pose": _pose((length / 2, 0.0, 0.0)), "shaft_length": 0.5, "shaft_diameter": 0.05,
                 "head_length": 0.2, "head_diameter": 0.12, "color": _colour(rgb)}
        label = {"pose": _pose((0.0, 0.0, -3 * width)), "billboard": True, "font_size": 14.0,
                 "scale_invariant": True, "color": _colour(rgb)}
        self._bodies[vid] = cube, arrow, label
        return cube, arrow, label

    def event(self, ev: m.ChannelEvent) -> list[tuple[str, dict, int]]:
        src, dst = self.positions.get(ev.src), self.positions.get(ev.dst)
        link = f"{ev.src}->{ev.dst}"         # one entity per link: the latest frame replaces the last
        if ev.fate == "delivered":
            if src is None or dst is None:
                return []
            line = _line((src, dst), self.palette.colour(ev.src), 0.04)
            return [(LINKS, scene_update(entity(ev.t_ns, WORLD, link, FRAME_LIFETIME_NS, lines=[line],
                                                metadata={"seq": str(ev.seq)})), ev.t_ns)]
        if dst is None:
            return []
        sphere = {"pose": {"position": _vec(dst), "orientation": _ORIGIN["orientation"]}, "size": _DROP_SIZE,
                  "color": _colour(DROP_COLOUR, 0.8)}
        return [(DROPS, scene_update(entity(ev.t_ns, WORLD, link, FRAME_LIFETIME_NS, spheres=[sphere],
                                            metadata={"reason": ev.reason or "", "seq": str(ev.seq)})),
                 ev.t_ns)]
