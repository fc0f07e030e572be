"""The 6-DOF model: rotations, restoring sign, energy, RK4 accuracy."""

from __future__ import annotations

import math
import random

import pytest

from agents import dynamics as D
from shoal.scenario import resolve_params

REMUS = D.Model.from_params(resolve_params("remus100", {}))
REST = (0.0, 0.0, 0.0)


def state(pos=(0, 0, 0), rpy=(0, 0, 0), nu=(0, 0, 0), omega=(0, 0, 0)):
    return (*map(float, pos), *D.quat_from_rpy(*rpy), *map(float, nu), *map(float, omega))


def test_rotation_is_orthonormal_for_random_attitudes():
    rnd = random.Random(7)
    for _ in range(200):
        q = D.quat_from_rpy(rnd.uniform(-3, 3), rnd.uniform(-1.5, 1.5), rnd.uniform(-3, 3))
        R = D.rotation(*q)
        rows = [R[0:3], R[3:6], R[6:9]]
        for i in range(3):
            for j in range(3):
                dot = sum(rows[i][k] * rows[j][k] for k in range(3))
                assert dot == pytest.approx(1.0 if i == j else 0.0, abs=1e-12)
        det = (R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6])
               + R[2] * (R[3] * R[7] - R[4] * R[6]))
        assert det == pytest.approx(1.0, abs=1e-12)


def test_rpy_round_trip():
    for rpy in [(0.1, -0.2, 0.3), (-1.0, 0.5, 2.5), (0.0, 0.0, -3.0)]:
        assert D.rpy_from_quat(*D.quat_from_rpy(*rpy)) == pytest.approx(rpy, abs=1e-12)


def test_yaw_rotates_body_x_to_east():
    R = D.rotation(*D.quat_from_rpy(0.0, 0.0, math.pi / 2))
    assert (R[0], R[3], R[6]) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)   # body x -> NED y


def test_restoring_roll_moment_is_minus_B_h_phi():
    phi = 0.01
    B, h = 304.4, 0.02
    d = D.rhs(state(rpy=(phi, 0, 0)), REST, REMUS.fast)
    moment = d[10] * REMUS.packed[3]            # J11 p-dot at rest = restoring moment K
    assert moment == pytest.approx(-B * h * math.sin(phi), rel=1e-9)
    assert moment == pytest.approx(-B * h * phi, rel=1e-4)


def test_pitch_restoring_sign():
    d = D.rhs(state(rpy=(0, 0.05, 0)), REST, REMUS.fast)
    assert d[11] < 0                               # nose up -> pitch-down moment


def test_quaternion_stays_unit_over_a_long_manoeuvre():
    x = state(nu=(1.0, 0.1, 0.05), omega=(0.3, 0.2, 0.4))
    for _ in range(5000):
        x = D.step(x, (5.0, 1.0, -1.0), REMUS.fast, 0.05)
    assert math.sqrt(sum(c * c for c in x[3:7])) == pytest.approx(1.0, abs=1e-14)


def test_energy_never_rises_without_thrust():
    rnd = random.Random(3)
    for _ in range(5):
        x = state(rpy=(rnd.uniform(-0.5, 0.5), rnd.uniform(-0.3, 0.3), rnd.uniform(-3, 3)),
                  nu=[rnd.uniform(-1, 1) for _ in range(3)],
                  omega=[rnd.uniform(-0.5, 0.5) for _ in range(3)])
        e_prev = D.energy(x, REMUS.packed)
        e0 = e_prev
        for _ in range(400):
            x = D.step(x, REST, REMUS.fast, 0.05)
            e = D.energy(x, REMUS.packed)
            assert e <= e_prev + 1e-9
            e_prev = e
        assert e_prev < e0                           # damping does take energy out


def test_coriolis_and_restoring_terms_conserve_energy():
    """With all damping set to zero the model is conservative (skew-symmetric C)."""
    zero = {k: 0.0 for k in ("x_u", "y_v", "z_w", "k_p", "m_q", "n_r",
                             "x_uu", "y_vv", "z_ww", "k_pp", "m_qq", "n_rr")}
    model = D.Model.from_params(resolve_params("remus100", zero))
    x = state(rpy=(0.2, -0.1, 0.5), nu=(0.8, -0.3, 0.2), omega=(0.4, -0.2, 0.3))
    e0 = D.energy(x, model.packed)
    for _ in range(400):
        x = D.step(x, REST, model.fast, 0.01)
    assert D.energy(x, model.packed) == pytest.approx(e0, rel=1e-7)


def test_rk4_against_analytic_decay_and_fourth_order():
    a = 0.7

    def decay(x, u, P):
        return tuple(-a * c for c in x)

    def err(dt):
        x = tuple([1.0] * 13)
        n = int(round(2.0 / dt))
        for _ in range(n):
            x = D.rk4_step(decay, x, None, None, dt)
        return abs(x[0] - math.exp(-a * 2.0))

    assert err(0.05) < 1e-8
    assert err(0.1) / err(0.05) == pytest.approx(16.0, rel=0.05)


def test_surge_decay_matches_linear_damping_solution():
    """Pure surge, linear damping only: u(t) = u0 exp(-X_u t / m11)."""
    zero_quad = {k: 0.0 for k in ("x_uu", "y_vv", "z_ww", "k_pp", "m_qq", "n_rr")}
    model = D.Model.from_params(resolve_params("remus100", zero_quad))
    x = state(nu=(1.0, 0.0, 0.0))
    for _ in range(200):
        x = D.step(x, REST, model.fast, 0.05)
    t = 200 * 0.05
    assert x[7] == pytest.approx(math.exp(-1.59 * t / 31.87), rel=1e-9)
    # and the position is the integral of that velocity
    assert x[0] == pytest.approx(31.87 / 1.59 * (1 - math.exp(-1.59 * t / 31.87)), rel=1e-8)


def test_clip_applies_actuator_limits():
    model = D.Model.from_params(resolve_params("remus100", {"tau_u_min_n": 0.0, "tau_q_max_nm": 2.0}))
    assert model.clip((-3.0, 5.0, -50.0)) == (0.0, 2.0, -10.0)
