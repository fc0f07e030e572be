"""Closed-form predictions a sweep is drawn and tabled beside (a spec's ``[reference]``).

Each formula takes a grid point's scenario and returns the predicted metric.
"""

from __future__ import annotations

from collections.abc import Callable

from shoal import scenario as sc


def mean_age_s(scn: sc.Scenario) -> float:
    """The mean age of the neighbour gamma the law uses without failures: the channel's
    latency, plus the hold until the next frame (ages tau, tau + dt, ..., tau + period - dt,
    CONTROL.md section 3 and README "The coordination laws compared"): tau + (period - dt)/2."""
    co = scn.coordination
    return scn.channel.latency_s + (co.broadcast_period_s - scn.clock.dt_s) / 2


def eq6_fleet_speed(scn: sc.Scenario) -> float:
    """Eq. 6 without failures: the fleet runs at v_L / (1 + k tau_eff), tau_eff the mean age."""
    return scn.fleet.speed / (1 + scn.coordination.k * mean_age_s(scn))


def v_L(scn: sc.Scenario) -> float:
    """The fleet speed a law that compensates the delay exactly reaches: v_L itself."""
    return scn.fleet.speed


FORMULAS: dict[str, Callable[[sc.Scenario], float]] = {
    "eq6": eq6_fleet_speed,
    "v_L": v_L,
}
