"""Baselines measured in the same process as shoal's integrator (bench only).

The same CONTROL.md model written the way most Python AUV simulators write it:
numpy 3-vectors and 3x3 matrices, ``np.cross``, a rotation matrix in the state
re-orthonormalised by SVD. ``naive_rk4_step`` is RK4 like shoal's; ``naive_euler_step``
is forward Euler, as in the widely used PythonVehicleSimulator. Both compute the
same derivatives as ``agents.dynamics.rhs`` (the benchmark checks it), so the
ratio of times is a like-for-like cost of formulation, on this machine, today.
"""

from __future__ import annotations

import numpy as np


def skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def make_params(packed: tuple[float, ...]) -> dict:
    (m1, m2, m3, J1, J2, J3, Xu, Yv, Zw, Kp, Mq, Nr,
     Xuu, Yvv, Zww, Kpp, Mqq, Nrr, W, B, xb, yb, zb) = packed
    return dict(
        M=np.diag([m1, m2, m3]), J=np.diag([J1, J2, J3]),
        Minv=np.diag([1 / m1, 1 / m2, 1 / m3]), Jinv=np.diag([1 / J1, 1 / J2, 1 / J3]),
        Dl=np.array([Xu, Yv, Zw]), Dq=np.array([Xuu, Yvv, Zww]),
        El=np.array([Kp, Mq, Nr]), Eq=np.array([Kpp, Mqq, Nrr]),
        W=W, B=B, rB=np.array([xb, yb, zb]),
    )


def naive_rhs(p, R, v, w, tau, P):
    M, J = P["M"], P["J"]
    e3 = np.array([0.0, 0.0, 1.0])
    fv = -(P["Dl"] + P["Dq"] * np.abs(v)) * v + R.T @ ((P["W"] - P["B"]) * e3)
    fw = -(P["El"] + P["Eq"] * np.abs(w)) * w + np.cross(P["rB"], R.T @ (-P["B"] * e3))
    dp = R @ v
    dR = R @ skew(w)
    dv = P["Minv"] @ (-np.cross(w, M @ v) + fv + np.array([tau[0], 0.0, 0.0]))
    dw = P["Jinv"] @ (-np.cross(v, M @ v) - np.cross(w, J @ w) + fw + np.array([0.0, tau[1], tau[2]]))
    return dp, dR, dv, dw


def _orthonormalise(R):
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def naive_rk4_step(p, R, v, w, tau, P, dt):
    k1 = naive_rhs(p, R, v, w, tau, P)
    s2 = [x + 0.5 * dt * k for x, k in zip((p, R, v, w), k1, strict=True)]
    k2 = naive_rhs(*s2, tau, P)
    s3 = [x + 0.5 * dt * k for x, k in zip((p, R, v, w), k2, strict=True)]
    k3 = naive_rhs(*s3, tau, P)
    s4 = [x + dt * k for x, k in zip((p, R, v, w), k3, strict=True)]
    k4 = naive_rhs(*s4, tau, P)
    out = [x + dt / 6 * (a + 2 * b + 2 * c + d)
           for x, a, b, c, d in zip((p, R, v, w), k1, k2, k3, k4, strict=True)]
    out[1] = _orthonormalise(out[1])
    return out


def naive_euler_step(p, R, v, w, tau, P, dt):
    k = naive_rhs(p, R, v, w, tau, P)
    out = [x + dt * d for x, d in zip((p, R, v, w), k, strict=True)]
    out[1] = _orthonormalise(out[1])
    return out
