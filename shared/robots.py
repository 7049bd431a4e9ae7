"""Robot models (DESIGN §4): M(q), C(q, q̇), g(q), forward kinematics and Jacobian, and one RK4 step.

A model is a float64 parameter vector ``p`` so the compiled loop can dispatch on it:
``p = [model_id, mass, l1, l2, m1, m2, gravity]`` with model_id 0 = ``mass``, 1 = ``planar2r``.
Dynamics [3]: M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext (+ an environment's added mass, see
:func:`accel`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from shared.config import RobotCfg
from shared.jit import njit

__all__ = [
    "MASS",
    "PLANAR2R",
    "accel",
    "coriolis",
    "forward",
    "gravity",
    "jacobian",
    "mass_matrix",
    "mechanical_energy",
    "params",
    "rk4_step",
]

Vec = NDArray[np.float64]
Mat = NDArray[np.float64]
MASS = 0
PLANAR2R = 1


def params(cfg: RobotCfg) -> Vec:
    """Pack a validated :class:`RobotCfg` into the parameter vector the compiled code takes."""
    model = MASS if cfg.model == "mass" else PLANAR2R
    return np.array([model, cfg.mass, cfg.l1, cfg.l2, cfg.m1, cfg.m2, cfg.gravity], dtype=np.float64)


@njit
def _vec2(a: float, b: float) -> Vec:
    out = np.empty(2)
    out[0], out[1] = a, b
    return out


@njit
def _mat2(a: float, b: float, c: float, d: float) -> Mat:
    """[[a, b], [c, d]] (np.array of nested lists is slow in compiled code)."""
    out = np.empty((2, 2))
    out[0, 0], out[0, 1], out[1, 0], out[1, 1] = a, b, c, d
    return out


@njit
def matvec(a: Mat, x: Vec) -> Vec:
    """a @ x for the tiny matrices here (numba's ``@`` would pull in SciPy's BLAS)."""
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            out[i] += a[i, j] * x[j]
    return out


@njit
def tmatvec(a: Mat, x: Vec) -> Vec:
    """aᵀ @ x."""
    out = np.zeros(a.shape[1])
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            out[j] += a[i, j] * x[i]
    return out


@njit
def solve(a: Mat, rhs: Vec) -> Vec:
    """a⁻¹ rhs for a symmetric positive definite 1×1 or 2×2 (mass) matrix."""
    if a.shape[0] == 1:
        return rhs / a[0, 0]
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    return _vec2((a[1, 1] * rhs[0] - a[0, 1] * rhs[1]) / det, (a[0, 0] * rhs[1] - a[1, 0] * rhs[0]) / det)


@njit
def mass_matrix(p: Vec, q: Vec) -> Mat:
    """M(q). mass: [[m]]. planar2r (links as uniform rods, centre of mass at l/2):
    M11 = m1 lc1² + I1 + m2(l1² + lc2² + 2 l1 lc2 cos q2) + I2, M12 = m2(lc2² + l1 lc2 cos q2) + I2,
    M22 = m2 lc2² + I2, with I = m l²/12."""
    if p[0] == MASS:
        out = np.empty((1, 1))
        out[0, 0] = p[1]
        return out
    l1, l2, m1, m2 = p[2], p[3], p[4], p[5]
    lc1, lc2 = 0.5 * l1, 0.5 * l2
    i1, i2 = m1 * l1 * l1 / 12.0, m2 * l2 * l2 / 12.0
    c2 = math.cos(q[1])
    m11 = m1 * lc1 * lc1 + i1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + i2
    m12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + i2
    m22 = m2 * lc2 * lc2 + i2
    return _mat2(m11, m12, m12, m22)


@njit
def coriolis(p: Vec, q: Vec, qd: Vec) -> Mat:
    """C(q, q̇) from Christoffel symbols, so Ṁ − 2C is skew. planar2r with h = −m2 l1 lc2 sin q2:
    C = [[h q̇2, h(q̇1 + q̇2)], [−h q̇1, 0]]."""
    if p[0] == MASS:
        return np.zeros((1, 1))
    h = -p[5] * p[2] * 0.5 * p[3] * math.sin(q[1])
    return _mat2(h * qd[1], h * (qd[0] + qd[1]), -h * qd[0], 0.0)


@njit
def gravity(p: Vec, q: Vec) -> Vec:
    """g(q) = ∂P/∂q, gravity along −y: g1 = (m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2),
    g2 = m2 lc2 g cos(q1 + q2)."""
    if p[0] == MASS:
        return np.zeros(1)
    l1, l2, m1, m2, g0 = p[2], p[3], p[4], p[5], p[6]
    c12 = math.cos(q[0] + q[1])
    g2 = m2 * 0.5 * l2 * g0 * c12
    return _vec2((m1 * 0.5 * l1 + m2 * l1) * g0 * math.cos(q[0]) + g2, g2)


@njit
def forward(p: Vec, q: Vec) -> Vec:
    """Task-space position: mass: x = q; planar2r: end effector (x, y)."""
    if p[0] == MASS:
        return q.copy()
    l1, l2 = p[2], p[3]
    return _vec2(l1 * math.cos(q[0]) + l2 * math.cos(q[0] + q[1]), l1 * math.sin(q[0]) + l2 * math.sin(q[0] + q[1]))


@njit
def jacobian(p: Vec, q: Vec) -> Mat:
    """J(q) = ∂x/∂q; task forces F enter joint space as Jᵀ F."""
    if p[0] == MASS:
        return np.ones((1, 1))
    l1, l2 = p[2], p[3]
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return _mat2(-l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12)


@njit
def accel(p: Vec, q: Vec, qd: Vec, tau: Vec, added_mass: float) -> Vec:
    """q̈ = (M + m_e JᵀJ)⁻¹ (τ − C q̇ − g): ``added_mass`` m_e is an environment mass rigidly
    attached at the end effector (its J̇ term is neglected; exact for ``mass``)."""
    m = mass_matrix(p, q)
    if added_mass > 0.0:
        j = jacobian(p, q)
        m = m + added_mass * _jtj(j)
    rhs = tau - matvec(coriolis(p, q, qd), qd) - gravity(p, q)
    return solve(m, rhs)


@njit
def _jtj(j: Mat) -> Mat:
    n = j.shape[1]
    out = np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            for i in range(j.shape[0]):
                out[a, b] += j[i, a] * j[i, b]
    return out


@njit
def rk4_step(p: Vec, q: Vec, qd: Vec, tau: Vec, added_mass: float, dt: float) -> tuple[Vec, Vec]:
    """Advance (q, q̇) by dt with τ held constant over the tick (zero-order hold), classical RK4.

    For ``mass`` the acceleration is constant over the tick, where RK4 is exact and reduces to
    q += q̇ dt + ½ q̈ dt², q̇ += q̈ dt (computed directly: it is the simulator's hot path)."""
    if p[0] == MASS:
        a = tau / (p[1] + added_mass)
        return q + dt * qd + (0.5 * dt * dt) * a, qd + dt * a
    a1 = accel(p, q, qd, tau, added_mass)
    q2, v2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
    a2 = accel(p, q2, v2, tau, added_mass)
    q3, v3 = q + 0.5 * dt * v2, qd + 0.5 * dt * a2
    a3 = accel(p, q3, v3, tau, added_mass)
    q4, v4 = q + dt * v3, qd + dt * a3
    a4 = accel(p, q4, v4, tau, added_mass)
    q_new = q + dt / 6.0 * (qd + 2.0 * v2 + 2.0 * v3 + v4)
    qd_new = qd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return q_new, qd_new


@njit
def mechanical_energy(p: Vec, q: Vec, qd: Vec) -> float:
    """½ q̇ᵀ M q̇ + P(q), P = gravity potential (planar2r, y up)."""
    ke = 0.5 * np.sum(qd * matvec(mass_matrix(p, q), qd))
    if p[0] == MASS:
        return ke
    l1, l2, m1, m2, g0 = p[2], p[3], p[4], p[5], p[6]
    pe = g0 * (m1 * 0.5 * l1 * math.sin(q[0]) + m2 * (l1 * math.sin(q[0]) + 0.5 * l2 * math.sin(q[0] + q[1])))
    return ke + pe
