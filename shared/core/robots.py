"""Robot models (docs/design.md §4): M(q), C(q, q̇), g(q), forward kinematics and Jacobian, and one RK4 step.

A model is a float64 parameter vector ``p`` so the compiled loop can dispatch on it:
``p = [model_id, mass, l1, l2, m1, m2, gravity]`` with model_id 0 = ``mass``, 1 = ``planar2r``.
Dynamics [3]: M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext (+ an environment's added mass, see
:func:`accel`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.config import RobotCfg
from teleop.shared.core.jit import njit

__all__ = [
    "MASS",
    "PLANAR2R",
    "accel",
    "coriolis",
    "feedback_torque",
    "forward",
    "gravity",
    "jacobian",
    "joint_torque",
    "mass_matrix",
    "mass_quadratic",
    "mechanical_energy",
    "params",
    "rk4_step",
    "task_velocity",
    "tip_bias_acceleration",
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
def feedback_torque(p: Vec, q: Vec, qd: Vec, lam: float) -> Vec:
    """−λ M(q) q̇ − λ C(q, q̇) q + g(q): the model's terms of the preliminary feedback [4]
    (:func:`teleop.shared.core.step.site_control` adds τ̄). ``mass`` (M = m, C = 0, g = 0) is computed without
    building M, C and g, as it is the simulator's hot path. The fast paths here repeat the general
    rows' operations with those entries, so they agree bit for bit (signed zeros included)."""
    n = q.shape[0]
    out = np.empty(n)
    if p[0] == MASS:
        for i in range(n):
            m_qd = 0.0 + p[1] * qd[i]
            out[i] = -lam * m_qd - lam * 0.0 + 0.0
        return out
    m = mass_matrix(p, q)
    c = coriolis(p, q, qd)
    g = gravity(p, q)
    for i in range(n):  # row by row, no temporaries
        m_qd = 0.0
        c_q = 0.0
        for j in range(n):
            m_qd += m[i, j] * qd[j]
            c_q += c[i, j] * q[j]
        out[i] = -lam * m_qd - lam * c_q + g[i]
    return out


@njit
def task_velocity(p: Vec, q: Vec, qd: Vec) -> Vec:
    """ẋ = J(q) q̇ (``mass``: J = 1, ẋ = q̇)."""
    if p[0] == MASS:
        return 0.0 + qd
    return matvec(jacobian(p, q), qd)


@njit
def joint_torque(p: Vec, q: Vec, f: Vec) -> Vec:
    """Jᵀ(q) f: a task-space force as joint torques (``mass``: J = 1, the force itself)."""
    if p[0] == MASS:
        return 0.0 + f
    return tmatvec(jacobian(p, q), f)


@njit
def mass_quadratic(p: Vec, q: Vec, r: Vec) -> float:
    """rᵀ M(q) r (``mass``: m rᵀr)."""
    if p[0] == MASS:
        r_m_r = 0.0
        for i in range(r.shape[0]):
            r_m_r += r[i] * (p[1] * r[i])
        return r_m_r
    m = mass_matrix(p, q)
    r_m_r = 0.0
    for i in range(r.shape[0]):
        m_r = 0.0
        for j in range(r.shape[0]):
            m_r += m[i, j] * r[j]
        r_m_r += r[i] * m_r
    return r_m_r


@njit
def tip_bias_acceleration(p: Vec, q: Vec, qd: Vec) -> Vec:
    """J̇(q, q̇) q̇: the end effector's acceleration at q̈ = 0 (ẍ = J q̈ + J̇ q̇); planar2r:
    (−l₁ c₁ q̇₁² − l₂ c₁₂ (q̇₁ + q̇₂)², −l₁ s₁ q̇₁² − l₂ s₁₂ (q̇₁ + q̇₂)²); ``mass``: 0."""
    if p[0] == MASS:
        return np.zeros(1)
    l1, l2 = p[2], p[3]
    w1, w12 = qd[0] * qd[0], (qd[0] + qd[1]) * (qd[0] + qd[1])
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
    return _vec2(-l1 * c1 * w1 - l2 * c12 * w12, -l1 * s1 * w1 - l2 * s12 * w12)


@njit
def accel(p: Vec, q: Vec, qd: Vec, tau: Vec, added_mass: float) -> Vec:
    """q̈ = (M + m_e JᵀJ)⁻¹ (τ − C q̇ − g − m_e Jᵀ J̇ q̇): ``added_mass`` m_e is an environment mass
    rigidly attached at the end effector, whose force on the robot is −m_e ẍ, ẍ = J q̈ + J̇ q̇ (the
    J̇ term keeps ½ q̇ᵀ(M + m_e JᵀJ) q̇ the energy of the free system; for ``mass`` it is 0)."""
    m = mass_matrix(p, q)
    n = q.shape[0]
    bias = np.zeros(n)
    if added_mass > 0.0:
        jac = jacobian(p, q)
        _add_jtj(m, added_mass, jac)
        if p[0] != MASS:
            bias = tmatvec(jac, tip_bias_acceleration(p, q, qd))
    c = coriolis(p, q, qd)
    g = gravity(p, q)
    rhs = np.empty(n)
    for i in range(n):
        c_qd = 0.0
        for j in range(n):
            c_qd += c[i, j] * qd[j]
        rhs[i] = tau[i] - c_qd - g[i] - added_mass * bias[i]
    return solve(m, rhs)


@njit
def _add_jtj(m: Mat, scale: float, j: Mat) -> None:
    """m += scale · JᵀJ, in place on a matrix the caller owns (no temporaries in the hot loop)."""
    n = j.shape[1]
    for a in range(n):
        for b in range(n):
            jtj = 0.0
            for i in range(j.shape[0]):
                jtj += j[i, a] * j[i, b]
            m[a, b] = m[a, b] + scale * jtj


@njit
def rk4_step(p: Vec, q: Vec, qd: Vec, tau: Vec, added_mass: float, dt: float) -> tuple[Vec, Vec]:
    """Advance (q, q̇) by dt with τ held constant over the tick (zero-order hold), classical RK4:

        k-th stage (qₖ, vₖ, aₖ = q̈(qₖ, vₖ)): q₂ = q + ½dt q̇, v₂ = q̇ + ½dt a₁, q₃ = q + ½dt v₂,
        v₃ = q̇ + ½dt a₂, q₄ = q + dt v₃, v₄ = q̇ + dt a₃;
        q ← q + dt/6 (q̇ + 2v₂ + 2v₃ + v₄),  q̇ ← q̇ + dt/6 (a₁ + 2a₂ + 2a₃ + a₄).

    For ``mass`` the acceleration is constant over the tick, where RK4 is exact and reduces to
    q += q̇ dt + ½ q̈ dt², q̇ += q̈ dt (computed directly: it is the simulator's hot path).
    Written as element loops over two stage buffers (the sums are accumulated in the outputs, in
    the same order as the formula) so a step allocates 4 small arrays besides :func:`accel`'s."""
    n = q.shape[0]
    q_new = np.empty(n)
    qd_new = np.empty(n)
    if p[0] == MASS:
        m_total = p[1] + added_mass
        for i in range(n):
            a = tau[i] / m_total
            q_new[i] = q[i] + dt * qd[i] + (0.5 * dt * dt) * a
            qd_new[i] = qd[i] + dt * a
        return q_new, qd_new
    h = 0.5 * dt
    qk = np.empty(n)
    vk = np.empty(n)
    a = accel(p, q, qd, tau, added_mass)  # a1
    for i in range(n):
        q_new[i] = qd[i]  # running sum q̇ + 2v₂ + 2v₃ + v₄
        qd_new[i] = a[i]  # running sum a₁ + 2a₂ + 2a₃ + a₄
        qk[i], vk[i] = q[i] + h * qd[i], qd[i] + h * a[i]  # q₂, v₂
    a = accel(p, qk, vk, tau, added_mass)  # a2
    for i in range(n):
        q_new[i] += 2.0 * vk[i]
        qd_new[i] += 2.0 * a[i]
        qk[i], vk[i] = q[i] + h * vk[i], qd[i] + h * a[i]  # q₃, v₃
    a = accel(p, qk, vk, tau, added_mass)  # a3
    for i in range(n):
        q_new[i] += 2.0 * vk[i]
        qd_new[i] += 2.0 * a[i]
        qk[i], vk[i] = q[i] + dt * vk[i], qd[i] + dt * a[i]  # q₄, v₄
    a = accel(p, qk, vk, tau, added_mass)  # a4
    for i in range(n):
        q_new[i] = q[i] + dt / 6.0 * (q_new[i] + vk[i])
        qd_new[i] = qd[i] + dt / 6.0 * (qd_new[i] + a[i])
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
