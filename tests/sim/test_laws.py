"""The coordination laws compared, full 6-DOF fleet (CONTROL.md section 3)."""

from __future__ import annotations

import pytest

from fleet.runner import run
from shoal import scenario as sc
from tests.conftest import PAPER

V_L = 0.5


def speed(*overrides: str) -> tuple[float, float]:
    res = run(sc.load(PAPER, list(overrides)), None)
    return res.mean_gamma_dot_last_fifth, res.final_coordination_error


def test_remark6_with_a_wrong_delay_guess_runs_slow():
    v, err = speed("channel.latency_s=8.0")           # true 8 s, assumed 5 s
    assert v <= 0.95 * V_L
    assert v == pytest.approx(0.45, abs=0.015)        # CONTROL.md: ~0.44-0.46
    assert err < 1e-3                                 # still in formation


def test_stamped_needs_no_delay_guess():
    v, err = speed("channel.latency_s=8.0", "coordination.law=stamped")
    assert v == pytest.approx(V_L, rel=0.005)
    assert err < 1e-3


def test_eq6_without_failures_slows_to_v_L_over_1_plus_k_tau():
    v, err = speed("coordination.law=eq6", "channel.outage.down_fraction=0.0")
    k, tau, period, dt = 0.1, 5.0, 0.5, 0.05
    assert v == pytest.approx(V_L / (1 + k * tau), rel=0.02)            # 0.333
    # Each frame is also held until the next one arrives (ages tau, tau + dt, ...,
    # tau + period - dt), so the mean delay the law sees is tau + (period - dt)/2:
    # with it the formula holds to 1e-3.
    assert v == pytest.approx(V_L / (1 + k * (tau + (period - dt) / 2)), rel=1e-3)
    assert err < 1e-3


def test_eq6_with_failures_converges_but_runs_slow():
    v, err = speed("coordination.law=eq6")
    assert 0.43 <= v <= 0.45
    assert err < 1e-3
