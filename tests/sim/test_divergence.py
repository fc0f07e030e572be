"""A vehicle whose state blows up stops the run and says so: one line, exit 1, the event
in a finished recording (issue 15)."""

from __future__ import annotations

import math

import pytest

from agents.vehicle import DivergedError, Vehicle
from fleet.cli import main
from shoal import messages as m
from shoal import scenario as sc
from tests.conftest import PAPER
from viz.mcap_io import read_recording


def test_a_diverging_vehicle_stops_the_run_with_one_line_and_a_finished_recording(tmp_path, capsys):
    out = tmp_path / "d.mcap"
    # a vehicle of 1 g surging with 10 N: RK4 at dt 0.05 s cannot hold it
    rc = main(["sim", str(PAPER), "--out", str(out), "-q", "--set", "vehicle.auv2.params.m11=0.001"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert err[0].startswith("shoal sim: auv2 diverged at t = 0.05 s: |v| [m/s] = ")
    assert "(limit 100)" in err[0] and str(out) in err[0]
    rec = read_recording(out)
    assert not rec.truncated
    [div] = [d for _, d in rec.of_type(m.Diverged)]
    assert (div.vehicle_id, div.t_ns, div.quantity, div.limit) == ("auv2", 50_000_000, "|v| [m/s]", 100.0)
    assert div.value > 100.0


@pytest.mark.parametrize("index, quantity", [(0, "|position| [m]"), (8, "|v| [m/s]"), (11, "|omega| [rad/s]"),
                                             (3, "|q|^2")])
def test_a_state_that_is_not_finite_is_divergence_not_a_number_passed_on(paper_raw, index, quantity):
    scn = sc.from_raw(paper_raw)
    v = Vehicle(scn.vehicle[0], scn)
    x = list(v.x)
    x[index] = math.nan
    v.x = tuple(x)
    with pytest.raises(DivergedError) as err:
        v.step(0)
    assert err.value.msg.quantity == quantity and err.value.msg.value is None
    assert "not finite" in str(err.value)


def test_the_paper_never_comes_near_the_limits(paper_raw):
    """The bounds are far from any real run: the paper's vehicles stay well inside them."""
    scn = sc.from_raw(paper_raw, ["clock.duration_s=200"])
    v = Vehicle(scn.vehicle[0], scn)
    top = 0.0
    for k in range(4000):
        v.step(k * v.dt_ns)
        top = max(top, math.sqrt(v.x[7] ** 2 + v.x[8] ** 2 + v.x[9] ** 2))
    assert top < 2.0                              # m/s, against a limit of 100
