"""The one protocol every part of a fleet speaks, whatever clock drives it.

A *role* is a pure, deterministic object bound to a ``Bus`` (a vehicle, the medium, the
recorder, the viewer bridge). Its bus callbacks only enqueue; all its work happens in
``tick``. A *driver* (``fleet.clocks``) runs any set of roles against one kind of clock:
``discrete`` (in process, as fast as the CPU), ``paced`` (wall clock x rtf) or
``lockstep`` (several processes, as fast as the slowest). Roles never read the wall
clock and never know which driver runs them.

What a driver needs to know of a role:

- ``stepped``: a stepped role (a vehicle) is ticked at each of its due times, in order,
  never skipped, with ``t_ns`` = that time. Any other role is ticked at the present time
  when it is due or has input.
- ``due_ns()``: the simulation time of the next tick it needs (None: only on input).
- ``has_input()``: something arrived that a tick would consume.
- ``tick(t_ns)``: do the work at ``t_ns``. For the medium ``t_ns`` also means "every frame
  sent before t_ns has been handed to me" (exactly so in discrete and lockstep runs).
- ``heartbeat(t_ns)``: once a second of wall time in a live process (a vehicle
  re-announces itself, the recorder flushes its file).
- ``counters()`` / ``rejected()``: cumulative figures for its ``Stats``.
- ``close()``: undeclare, finish files.
"""

from __future__ import annotations

from typing import Protocol

from shoal import messages as m

ROLE_KINDS = ("agent", "netem", "recorder", "viewer")


class Role(Protocol):
    kind: str
    id: str
    stepped: bool

    def due_ns(self) -> int | None: ...

    def has_input(self) -> bool: ...

    def tick(self, t_ns: int) -> None: ...

    def heartbeat(self, t_ns: int) -> None: ...

    def counters(self) -> dict[str, int]: ...

    def rejected(self) -> dict[str, int]: ...

    def close(self) -> None: ...


def role_stats(role: Role, t_ns: int, extra: dict[str, int] | None = None, *, final: bool = False,
               max_lag_ms: float = 0.0) -> m.Stats:
    """A role's ``Stats``: its own counters, the driver's (``extra``), its rejected input."""
    lateness = getattr(role, "take_lateness", None)
    values = getattr(role, "values", None)
    return m.Stats(t_ns=max(t_ns, 0), role=role.kind, id=role.id,
                   counters={**role.counters(), **(extra or {})},
                   rejected=dict(sorted(role.rejected().items())), values=values() if values else {},
                   max_lag_ms=max_lag_ms, lateness_ns=lateness() if lateness else [], final=final)
