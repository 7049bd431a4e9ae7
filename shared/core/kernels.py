"""Specialised closed-loop kernels of the offline simulator: one for ``mass`` (n = 1), one for
``planar2r`` (n = 2), on scalars.

Each does what :func:`teleop.shared.core.sim._loop` (the generic reference, built from
:func:`teleop.shared.core.step.site_tick`, :func:`teleop.shared.core.step.receive`,
:func:`teleop.shared.core.step.slave_env_force` and :func:`teleop.shared.core.step.stored_energy`)
does, with the same floating-point operations in the same order, so the results agree bit for bit
(``tests/test_sim_kernels.py`` checks it). The difference is the plumbing: the state lives in local
floats, every helper takes and returns floats (tuples of floats), and the per-tick results go straight
into the output rows. A tick allocates nothing and passes no arrays between compiled functions —
numba's reference counting and small-array allocation were most of the generic loop's time.

The expressions below repeat those of :mod:`teleop.shared.core.robots`, :mod:`teleop.shared.core.wave`
and :mod:`teleop.shared.core.step` literally (including additions of 0.0 and multiplications by the
zero entries of M, C, g of ``mass``: they decide signed zeros and NaN propagation); change them
together.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.jit import njit, njit_inline

__all__ = ["forward_2r", "keep_mass_state", "loop_2r", "loop_mass", "mass_par", "mass_state", "mass_tick"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# Environment kinds (teleop.shared.core.step.ENV_*; repeated here: step imports robots, not us).
_ENV_FREE, _ENV_MSD, _ENV_WALL = 0, 1, 2


# ---------------------------------------------------------------- shared by both kernels

# The kernels hand their helpers the robot and environment parameters as tuples of floats, not
# arrays: a compiled call that takes an array counts references to it, which costs more than the
# helpers' arithmetic. ``Par`` is such a tuple, indexed as the array it was made from.
Par = tuple[float, ...]


@njit_inline
def _env_tuple(e: F64) -> tuple[float, float, float, float, float]:
    """(mass, damping, stiffness, x₀, y₀) of :func:`teleop.shared.core.step.environment_params`'s
    vector (y₀ = 0 for a one-coordinate task space)."""
    return e[0], e[1], e[2], e[3], e[4] if e.shape[0] > 4 else 0.0


@njit_inline
def _receive(
    k: int, factor: float, w_sent: float, held_seq: int, held: float, since: int, grace: int, hold: bool, watchdog: int
) -> tuple[int, float, int, float, int]:
    """One joint of the receiver's rule (:func:`teleop.shared.core.step.receive` and the watchdog of
    ``sim._loop``) for the packet ``k`` new at this tick (−1: none) whose sent wave is ``w_sent``:
    returns (seq used, wave used, held seq, held wave, ticks since a new packet)."""
    if k >= 0:
        since = 0
        w_new = factor * w_sent
    else:
        since += 1
        w_new = held
    if k >= 0:
        used, w = k, w_new
    elif held_seq >= 0 and (hold or since <= grace):
        used, w = held_seq, held
    else:
        used, w = -1, 0.0
    if k >= 0:
        held_seq, held = k, w_new
    if watchdog > 0 and since >= watchdog:
        used, w, held_seq = -1, 0.0, -1
    return used, w, held_seq, held, since


@njit_inline
def _master_wave(r: float, v_m: float, s: float, b: float, k_m: float) -> tuple[float, float]:
    """(u_m, F_md) of :func:`teleop.shared.core.wave.master_coupling` for one joint (s = √(2b))."""
    r_md = (k_m * r - s * v_m) / (k_m + b)
    f_md = k_m * (r - r_md)
    return s * r_md + v_m, f_md


@njit_inline
def _slave_wave(r: float, u_s: float, s: float, b: float, k_s: float) -> tuple[float, float]:
    """(v_s, F_sd) of :func:`teleop.shared.core.wave.slave_coupling` for one joint (s = √(2b))."""
    r_sd = (s * u_s + k_s * r) / (k_s + b)
    f_sd = k_s * (r_sd - r)
    return u_s - s * r_sd, f_sd


@njit_inline
def _env_force_1(kind: int, e: Par, x: float, xd: float) -> float:
    """:func:`teleop.shared.core.step.environment_force`, one task coordinate."""
    if kind == _ENV_MSD:
        return e[2] * (x - e[3]) + e[1] * xd
    if kind == _ENV_WALL:
        pen = x - e[3]
        if pen > 0.0:
            return max(0.0, e[2] * pen + e[1] * xd)
    return 0.0


@njit_inline
def _env_force_2(kind: int, e: Par, x: float, y: float, xd: float, yd: float) -> tuple[float, float]:
    """:func:`teleop.shared.core.step.environment_force`, two task coordinates."""
    if kind == _ENV_MSD:
        return e[2] * (x - e[3]) + e[1] * xd, e[2] * (y - e[4]) + e[1] * yd
    if kind == _ENV_WALL:
        pen = x - e[3]
        if pen > 0.0:
            return max(0.0, e[2] * pen + e[1] * xd), 0.0
    return 0.0, 0.0


# ---------------------------------------------------------------- mass (n = 1)


@njit_inline
def _accel_mass_env(m: float, q: float, qd: float, tau: float, added: float, kind: int, e: Par) -> float:
    """q̈ of ``mass`` under τ − F_e(q, q̇) (:func:`teleop.shared.core.step._accel_env` with
    :func:`teleop.shared.core.robots.accel`: M = m (+ m_e·1), C = 0, g = 0, J = 1)."""
    f = _env_force_1(kind, e, q, 0.0 + qd)
    t_env = tau - (0.0 + f)
    m00 = m
    if added > 0.0:
        m00 = m00 + added * (0.0 + 1.0 * 1.0)
    c_qd = 0.0 + 0.0 * qd
    rhs = t_env - c_qd - 0.0 - added * 0.0
    return rhs / m00


@njit_inline
def _integrate_mass(
    m: float, q: float, qd: float, tau: float, added: float, dt: float, kind: int, e: Par
) -> tuple[float, float]:
    """:func:`teleop.shared.core.step.integrate` for ``mass``: without an environment the exact step of
    :func:`teleop.shared.core.robots.rk4_step`, else RK4 with F_e at every stage."""
    if kind == _ENV_FREE:
        a = tau / (m + added)
        return q + dt * qd + (0.5 * dt * dt) * a, qd + dt * a
    h = 0.5 * dt
    a = _accel_mass_env(m, q, qd, tau, added, kind, e)
    sum_v, sum_a = qd, a
    qk, vk = q + h * qd, qd + h * a
    a = _accel_mass_env(m, qk, vk, tau, added, kind, e)
    sum_v += 2.0 * vk
    sum_a += 2.0 * a
    qk, vk = q + h * vk, qd + h * a
    a = _accel_mass_env(m, qk, vk, tau, added, kind, e)
    sum_v += 2.0 * vk
    sum_a += 2.0 * a
    qk, vk = q + dt * vk, qd + dt * a
    a = _accel_mass_env(m, qk, vk, tau, added, kind, e)
    return q + dt / 6.0 * (sum_v + vk), qd + dt / 6.0 * (sum_a + a)


# What mass_tick takes and gives (CPython passes a call of more than 30 arguments as *args, which
# numba cannot inline; and arrays handed over in a tuple are reference-counted at every tick): the
# constants, the state carried from tick to tick, the values of one output row.
MassPar = tuple[float, float, float, float, float, float, float, float, int, Par, float, bool, int, int]
MassState = tuple[float, float, float, float, float, float, int, int, int, int]
MassRow = tuple[
    float, float, float, float, float, float, int, float, float, float, float, float, float, int, float, float, float
]


@njit_inline
def mass_tick(
    j: int, par: MassPar, state: MassState, f_h: F64, factor_ms: F64, new_s: I64, factor_sm: F64, new_m: I64,
    u_m: F64, v_s: F64,
) -> tuple[MassState, MassRow]:  # fmt: skip
    """Tick j of :func:`loop_mass`: the state after it and row j of the outputs (:func:`loop_mass`'s
    output arrays in its order; ``u_m``, ``v_s`` hold the rows before j).

    ``par`` = (m_m, m_s, λ, b, √(2b), K_m, K_s, dt, environment kind, its tuple, added mass, hold,
    grace, watchdog); ``state`` = (q_m, q̇_m, q_s, q̇_s, the held waves, their seqs, the ticks since
    a new packet). Inlined, so a batch kernel can run more work in the same loop."""
    mm, ms, lam, b, s, k_m, k_s, dt, env_kind, env, added_mass, hold, grace, watchdog = par
    qm, qdm, qs, qds, held_m, held_s, held_seq_m, held_seq_s, since_m, since_s = state
    k = new_m[j]
    used_m, w_m, held_seq_m, held_m, since_m = _receive(
        k, factor_sm[max(k, 0)], v_s[max(k, 0), 0], held_seq_m, held_m, since_m, grace, hold, watchdog
    )
    k = new_s[j]
    used_s, w_s, held_seq_s, held_s, since_s = _receive(
        k, factor_ms[max(k, 0)], u_m[max(k, 0), 0], held_seq_s, held_s, since_s, grace, hold, watchdog
    )
    # Master: site_control (τ̄_m = −F_md), τ + F_h, the exact step of a free mass.
    r = qdm + lam * qm
    wave, f_c = _master_wave(r, w_m, s, b, k_m)
    tau = -lam * (0.0 + mm * qdm) - lam * 0.0 + 0.0
    tau += -1.0 * f_c
    tau_in = tau + (0.0 + f_h[j, 0])
    qm_n, qdm_n = _integrate_mass(mm, qm, qdm, tau_in, 0.0, dt, _ENV_FREE, env)
    r_m, tau_m, u_m_j = r, tau, wave
    st_m = 0.5 * (0.0 + r * (mm * r))
    # Slave: τ̄_s = +F_sd, no task force, the environment inside the integration.
    r = qds + lam * qs
    wave, f_c = _slave_wave(r, w_s, s, b, k_s)
    tau = -lam * (0.0 + ms * qds) - lam * 0.0 + 0.0
    tau += 1.0 * f_c
    qs_n, qds_n = _integrate_mass(ms, qs, qds, tau + (0.0 + 0.0), added_mass, dt, env_kind, env)
    fe = _env_force_1(env_kind, env, qs, 0.0 + qds)
    if added_mass > 0.0:
        qdd = _accel_mass_env(ms, qs, qds, tau, added_mass, env_kind, env)
        fe += added_mass * ((0.0 + 1.0 * qdd) + 0.0)
    st_s = 0.5 * (0.0 + r * (ms * r))
    row = (
        qm, qdm, r_m, tau_m, u_m_j, w_m, used_m, qs, qds, r, tau, wave, w_s, used_s, fe, st_m, st_s,
    )  # fmt: skip
    return (qm_n, qdm_n, qs_n, qds_n, held_m, held_s, held_seq_m, held_seq_s, since_m, since_s), row


@njit
def loop_mass(
    pm: F64,
    ps: F64,
    lam: float,
    b: float,
    k_m: float,
    k_s: float,
    dt: float,
    f_h: F64,
    env_kind: int,
    env_p: F64,
    added_mass: float,
    factor_ms: F64,
    new_s: I64,
    factor_sm: F64,
    new_m: I64,
    hold: bool,
    grace: int,
    watchdog: int,
    lo: int,
    hi: int,
    xs: F64,
    ks: I64,
    q_m: F64,
    qd_m: F64,
    r_m: F64,
    tau_m: F64,
    u_m: F64,
    v_m: F64,
    seq_m: I64,
    q_s: F64,
    qd_s: F64,
    r_s: F64,
    tau_s: F64,
    v_s: F64,
    u_s: F64,
    seq_s: I64,
    f_e: F64,
    st_m: F64,
    st_s: F64,
) -> None:
    """``sim._loop`` for two ``mass`` sites (n = 1): the same arguments, the same results."""
    par = mass_par(pm, ps, lam, b, k_m, k_s, dt, env_kind, env_p, added_mass, hold, grace, watchdog)
    state = mass_state(xs, ks)
    for j in range(lo, hi):
        state, row = mass_tick(j, par, state, f_h, factor_ms, new_s, factor_sm, new_m, u_m, v_s)
        q_m[j, 0], qd_m[j, 0], r_m[j, 0], tau_m[j, 0], u_m[j, 0], v_m[j, 0], seq_m[j] = row[:7]
        q_s[j, 0], qd_s[j, 0], r_s[j, 0], tau_s[j, 0], v_s[j, 0], u_s[j, 0], seq_s[j] = row[7:14]
        f_e[j, 0], st_m[j], st_s[j] = row[14:]
    keep_mass_state(state, xs, ks)


@njit_inline
def mass_par(
    pm: F64, ps: F64, lam: float, b: float, k_m: float, k_s: float, dt: float, env_kind: int, env_p: F64,
    added_mass: float, hold: bool, grace: int, watchdog: int,
) -> MassPar:  # fmt: skip
    """The ``par`` of :func:`mass_tick` from :func:`loop_mass`'s arguments."""
    return (
        pm[1], ps[1], lam, b, math.sqrt(2.0 * b), k_m, k_s, dt, env_kind, _env_tuple(env_p), added_mass, hold, grace,
        watchdog,
    )  # fmt: skip


@njit_inline
def mass_state(xs: F64, ks: I64) -> MassState:
    """The ``state`` of :func:`mass_tick` from :func:`loop_mass`'s ``xs``, ``ks``."""
    return xs[0, 0], xs[1, 0], xs[2, 0], xs[3, 0], xs[4, 0], xs[5, 0], ks[0], ks[1], ks[2], ks[3]


@njit_inline
def keep_mass_state(state: MassState, xs: F64, ks: I64) -> None:
    """Write :func:`mass_tick`'s ``state`` back into ``xs``, ``ks`` (for the next slice of ticks)."""
    xs[0, 0], xs[1, 0], xs[2, 0], xs[3, 0], xs[4, 0], xs[5, 0] = state[:6]
    ks[0], ks[1], ks[2], ks[3] = state[6:]


# ---------------------------------------------------------------- planar2r (n = 2)


@njit_inline
def _mass_matrix_2r(p: Par, q1: float) -> tuple[float, float, float]:
    """(M11, M12, M22) of :func:`teleop.shared.core.robots.mass_matrix`."""
    l1, l2, m1, m2 = p[2], p[3], p[4], p[5]
    lc1, lc2 = 0.5 * l1, 0.5 * l2
    i1, i2 = m1 * l1 * l1 / 12.0, m2 * l2 * l2 / 12.0
    c2 = math.cos(q1)
    m11 = m1 * lc1 * lc1 + i1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + i2
    m12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + i2
    m22 = m2 * lc2 * lc2 + i2
    return m11, m12, m22


@njit_inline
def _coriolis_h_2r(p: Par, q1: float) -> float:
    """h = −m2 l1 lc2 sin q2 of :func:`teleop.shared.core.robots.coriolis`:
    C = [[h q̇2, h(q̇1 + q̇2)], [−h q̇1, 0]]."""
    return -p[5] * p[2] * 0.5 * p[3] * math.sin(q1)


@njit_inline
def _gravity_2r(p: Par, q0: float, q1: float) -> tuple[float, float]:
    """:func:`teleop.shared.core.robots.gravity`."""
    l1, l2, m1, m2, g0 = p[2], p[3], p[4], p[5], p[6]
    c12 = math.cos(q0 + q1)
    g2 = m2 * 0.5 * l2 * g0 * c12
    return (m1 * 0.5 * l1 + m2 * l1) * g0 * math.cos(q0) + g2, g2


@njit_inline
def forward_2r(p: Par, q0: float, q1: float) -> tuple[float, float]:
    """End-effector position of :func:`teleop.shared.core.robots.forward`."""
    l1, l2 = p[2], p[3]
    return l1 * math.cos(q0) + l2 * math.cos(q0 + q1), l1 * math.sin(q0) + l2 * math.sin(q0 + q1)


@njit_inline
def _jacobian_2r(p: Par, q0: float, q1: float) -> tuple[float, float, float, float]:
    """(J00, J01, J10, J11) of :func:`teleop.shared.core.robots.jacobian`."""
    l1, l2 = p[2], p[3]
    s1, c1 = math.sin(q0), math.cos(q0)
    s12, c12 = math.sin(q0 + q1), math.cos(q0 + q1)
    return -l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12


@njit_inline
def _tip_bias_2r(p: Par, q0: float, q1: float, qd0: float, qd1: float) -> tuple[float, float]:
    """J̇ q̇ of :func:`teleop.shared.core.robots.tip_bias_acceleration`."""
    l1, l2 = p[2], p[3]
    w1, w12 = qd0 * qd0, (qd0 + qd1) * (qd0 + qd1)
    c1, s1 = math.cos(q0), math.sin(q0)
    c12, s12 = math.cos(q0 + q1), math.sin(q0 + q1)
    return -l1 * c1 * w1 - l2 * c12 * w12, -l1 * s1 * w1 - l2 * s12 * w12


@njit_inline
def _accel_2r(
    p: Par, q0: float, q1: float, qd0: float, qd1: float, t0: float, t1: float, added: float
) -> tuple[float, float]:
    """q̈ of :func:`teleop.shared.core.robots.accel` (added mass m_e at the end effector)."""
    m00, m01, m11 = _mass_matrix_2r(p, q1)
    m10 = m01
    b0, b1 = 0.0, 0.0
    if added > 0.0:
        j00, j01, j10, j11 = _jacobian_2r(p, q0, q1)
        jtj00 = 0.0 + j00 * j00 + j10 * j10
        jtj01 = 0.0 + j00 * j01 + j10 * j11
        jtj10 = 0.0 + j01 * j00 + j11 * j10
        jtj11 = 0.0 + j01 * j01 + j11 * j11
        m00 = m00 + added * jtj00
        m01 = m01 + added * jtj01
        m10 = m10 + added * jtj10
        m11 = m11 + added * jtj11
        tb0, tb1 = _tip_bias_2r(p, q0, q1, qd0, qd1)
        b0 = 0.0 + j00 * tb0 + j10 * tb1
        b1 = 0.0 + j01 * tb0 + j11 * tb1
    h = _coriolis_h_2r(p, q1)
    g0, g1 = _gravity_2r(p, q0, q1)
    c_qd0 = 0.0 + h * qd1 * qd0 + h * (qd0 + qd1) * qd1
    c_qd1 = 0.0 + -h * qd0 * qd0 + 0.0 * qd1
    r0 = t0 - c_qd0 - g0 - added * b0
    r1 = t1 - c_qd1 - g1 - added * b1
    det = m00 * m11 - m01 * m10
    return (m11 * r0 - m01 * r1) / det, (m00 * r1 - m10 * r0) / det


@njit_inline
def _accel_2r_env(
    p: Par, q0: float, q1: float, qd0: float, qd1: float, t0: float, t1: float, added: float, kind: int, e: Par
) -> tuple[float, float]:
    """q̈ under τ − Jᵀ F_e(x(q), ẋ(q, q̇)) (:func:`teleop.shared.core.step._accel_env`)."""
    x, y = forward_2r(p, q0, q1)
    j00, j01, j10, j11 = _jacobian_2r(p, q0, q1)
    xd = 0.0 + j00 * qd0 + j01 * qd1
    yd = 0.0 + j10 * qd0 + j11 * qd1
    f0, f1 = _env_force_2(kind, e, x, y, xd, yd)
    e0 = 0.0 + j00 * f0 + j10 * f1
    e1 = 0.0 + j01 * f0 + j11 * f1
    return _accel_2r(p, q0, q1, qd0, qd1, t0 - e0, t1 - e1, added)


@njit_inline
def _stage_2r(
    p: Par, q0: float, q1: float, qd0: float, qd1: float, t0: float, t1: float, added: float, kind: int, e: Par
) -> tuple[float, float]:
    """One RK4 stage's q̈: :func:`teleop.shared.core.robots.rk4_step`'s (no environment) or
    :func:`teleop.shared.core.step.integrate`'s."""
    if kind == _ENV_FREE:
        return _accel_2r(p, q0, q1, qd0, qd1, t0, t1, added)
    return _accel_2r_env(p, q0, q1, qd0, qd1, t0, t1, added, kind, e)


@njit_inline
def _integrate_2r(
    p: Par, q0: float, q1: float, qd0: float, qd1: float, t0: float, t1: float, added: float, dt: float, kind: int,
    e: Par,
) -> tuple[float, float, float, float]:  # fmt: skip
    """Classical RK4 over dt, τ held (:func:`teleop.shared.core.step.integrate`): (q0, q1, q̇0, q̇1)."""
    h = 0.5 * dt
    a0, a1 = _stage_2r(p, q0, q1, qd0, qd1, t0, t1, added, kind, e)
    sv0, sv1, sa0, sa1 = qd0, qd1, a0, a1
    k0, k1, v0, v1 = q0 + h * qd0, q1 + h * qd1, qd0 + h * a0, qd1 + h * a1
    a0, a1 = _stage_2r(p, k0, k1, v0, v1, t0, t1, added, kind, e)
    sv0 += 2.0 * v0
    sv1 += 2.0 * v1
    sa0 += 2.0 * a0
    sa1 += 2.0 * a1
    k0, k1, v0, v1 = q0 + h * v0, q1 + h * v1, qd0 + h * a0, qd1 + h * a1
    a0, a1 = _stage_2r(p, k0, k1, v0, v1, t0, t1, added, kind, e)
    sv0 += 2.0 * v0
    sv1 += 2.0 * v1
    sa0 += 2.0 * a0
    sa1 += 2.0 * a1
    k0, k1, v0, v1 = q0 + dt * v0, q1 + dt * v1, qd0 + dt * a0, qd1 + dt * a1
    a0, a1 = _stage_2r(p, k0, k1, v0, v1, t0, t1, added, kind, e)
    return (
        q0 + dt / 6.0 * (sv0 + v0),
        q1 + dt / 6.0 * (sv1 + v1),
        qd0 + dt / 6.0 * (sa0 + a0),
        qd1 + dt / 6.0 * (sa1 + a1),
    )


@njit_inline
def _feedback_2r(p: Par, q0: float, q1: float, qd0: float, qd1: float, lam: float) -> tuple[float, float]:
    """−λ M q̇ − λ C q + g of :func:`teleop.shared.core.robots.feedback_torque`."""
    m00, m01, m11 = _mass_matrix_2r(p, q1)
    h = _coriolis_h_2r(p, q1)
    g0, g1 = _gravity_2r(p, q0, q1)
    m_qd0 = 0.0 + m00 * qd0 + m01 * qd1
    c_q0 = 0.0 + h * qd1 * q0 + h * (qd0 + qd1) * q1
    m_qd1 = 0.0 + m01 * qd0 + m11 * qd1
    c_q1 = 0.0 + -h * qd0 * q0 + 0.0 * q1
    return -lam * m_qd0 - lam * c_q0 + g0, -lam * m_qd1 - lam * c_q1 + g1


@njit_inline
def _stored_2r(p: Par, q1: float, r0: float, r1: float) -> float:
    """½ rᵀ M r (:func:`teleop.shared.core.step.stored_energy`)."""
    m00, m01, m11 = _mass_matrix_2r(p, q1)
    mr0 = 0.0 + m00 * r0 + m01 * r1
    mr1 = 0.0 + m01 * r0 + m11 * r1
    return 0.5 * (0.0 + r0 * mr0 + r1 * mr1)


@njit
def loop_2r(
    pm: F64,
    ps: F64,
    lam: float,
    b: float,
    k_m: float,
    k_s: float,
    dt: float,
    f_h: F64,
    env_kind: int,
    env_p: F64,
    added_mass: float,
    factor_ms: F64,
    new_s: I64,
    factor_sm: F64,
    new_m: I64,
    hold: bool,
    grace: int,
    watchdog: int,
    lo: int,
    hi: int,
    xs: F64,
    ks: I64,
    q_m: F64,
    qd_m: F64,
    r_m: F64,
    tau_m: F64,
    u_m: F64,
    v_m: F64,
    seq_m: I64,
    q_s: F64,
    qd_s: F64,
    r_s: F64,
    tau_s: F64,
    v_s: F64,
    u_s: F64,
    seq_s: I64,
    f_e: F64,
    st_m: F64,
    st_s: F64,
) -> None:
    """``sim._loop`` for two ``planar2r`` sites (n = 2): the same arguments, the same results."""
    s = math.sqrt(2.0 * b)
    env = _env_tuple(env_p)
    rm = (pm[0], pm[1], pm[2], pm[3], pm[4], pm[5], pm[6])
    rs = (ps[0], ps[1], ps[2], ps[3], ps[4], ps[5], ps[6])
    qm0, qm1, qdm0, qdm1 = xs[0, 0], xs[0, 1], xs[1, 0], xs[1, 1]
    qs0, qs1, qds0, qds1 = xs[2, 0], xs[2, 1], xs[3, 0], xs[3, 1]
    hm0, hm1, hs0, hs1 = xs[4, 0], xs[4, 1], xs[5, 0], xs[5, 1]
    held_seq_m, held_seq_s, since_m, since_s = ks[0], ks[1], ks[2], ks[3]
    for j in range(lo, hi):
        # Both joints share one packet: the rule is applied per joint with the same seq and counters.
        k = new_m[j]
        kk = max(k, 0)
        f = factor_sm[kk]
        used_m, wm0, _seq, hm0, _since = _receive(k, f, v_s[kk, 0], held_seq_m, hm0, since_m, grace, hold, watchdog)
        used_m, wm1, held_seq_m, hm1, since_m = _receive(
            k, f, v_s[kk, 1], held_seq_m, hm1, since_m, grace, hold, watchdog
        )
        k = new_s[j]
        kk = max(k, 0)
        f = factor_ms[kk]
        used_s, ws0, _seq, hs0, _since = _receive(k, f, u_m[kk, 0], held_seq_s, hs0, since_s, grace, hold, watchdog)
        used_s, ws1, held_seq_s, hs1, since_s = _receive(
            k, f, u_m[kk, 1], held_seq_s, hs1, since_s, grace, hold, watchdog
        )
        # Master.
        r0, r1 = qdm0 + lam * qm0, qdm1 + lam * qm1
        u0, fc0 = _master_wave(r0, wm0, s, b, k_m)
        u1, fc1 = _master_wave(r1, wm1, s, b, k_m)
        t0, t1 = _feedback_2r(rm, qm0, qm1, qdm0, qdm1, lam)
        t0 += -1.0 * fc0
        t1 += -1.0 * fc1
        j00, j01, j10, j11 = _jacobian_2r(rm, qm0, qm1)
        fh0, fh1 = f_h[j, 0], f_h[j, 1]
        ti0 = t0 + (0.0 + j00 * fh0 + j10 * fh1)
        ti1 = t1 + (0.0 + j01 * fh0 + j11 * fh1)
        nm0, nm1, ndm0, ndm1 = _integrate_2r(rm, qm0, qm1, qdm0, qdm1, ti0, ti1, 0.0, dt, _ENV_FREE, env)
        q_m[j, 0], q_m[j, 1] = qm0, qm1
        qd_m[j, 0], qd_m[j, 1] = qdm0, qdm1
        r_m[j, 0], r_m[j, 1] = r0, r1
        tau_m[j, 0], tau_m[j, 1] = t0, t1
        u_m[j, 0], u_m[j, 1] = u0, u1
        v_m[j, 0], v_m[j, 1] = wm0, wm1
        seq_m[j] = used_m
        st_m[j] = _stored_2r(rm, qm1, r0, r1)
        # Slave.
        r0, r1 = qds0 + lam * qs0, qds1 + lam * qs1
        w0, fc0 = _slave_wave(r0, ws0, s, b, k_s)
        w1, fc1 = _slave_wave(r1, ws1, s, b, k_s)
        t0, t1 = _feedback_2r(rs, qs0, qs1, qds0, qds1, lam)
        t0 += 1.0 * fc0
        t1 += 1.0 * fc1
        j00, j01, j10, j11 = _jacobian_2r(rs, qs0, qs1)
        ti0 = t0 + (0.0 + j00 * 0.0 + j10 * 0.0)
        ti1 = t1 + (0.0 + j01 * 0.0 + j11 * 0.0)
        ns0, ns1, nds0, nds1 = _integrate_2r(rs, qs0, qs1, qds0, qds1, ti0, ti1, added_mass, dt, env_kind, env)
        x, y = forward_2r(rs, qs0, qs1)
        xd = 0.0 + j00 * qds0 + j01 * qds1
        yd = 0.0 + j10 * qds0 + j11 * qds1
        fe0, fe1 = _env_force_2(env_kind, env, x, y, xd, yd)
        if added_mass > 0.0:
            a0, a1 = _accel_2r_env(rs, qs0, qs1, qds0, qds1, t0, t1, added_mass, env_kind, env)
            xdd0 = 0.0 + j00 * a0 + j01 * a1
            xdd1 = 0.0 + j10 * a0 + j11 * a1
            tb0, tb1 = _tip_bias_2r(rs, qs0, qs1, qds0, qds1)
            fe0 += added_mass * (xdd0 + tb0)
            fe1 += added_mass * (xdd1 + tb1)
        q_s[j, 0], q_s[j, 1] = qs0, qs1
        qd_s[j, 0], qd_s[j, 1] = qds0, qds1
        r_s[j, 0], r_s[j, 1] = r0, r1
        tau_s[j, 0], tau_s[j, 1] = t0, t1
        v_s[j, 0], v_s[j, 1] = w0, w1
        u_s[j, 0], u_s[j, 1] = ws0, ws1
        seq_s[j] = used_s
        st_s[j] = _stored_2r(rs, qs1, r0, r1)
        f_e[j, 0], f_e[j, 1] = fe0, fe1
        qm0, qm1, qdm0, qdm1 = nm0, nm1, ndm0, ndm1
        qs0, qs1, qds0, qds1 = ns0, ns1, nds0, nds1
    xs[0, 0], xs[0, 1], xs[1, 0], xs[1, 1] = qm0, qm1, qdm0, qdm1
    xs[2, 0], xs[2, 1], xs[3, 0], xs[3, 1] = qs0, qs1, qds0, qds1
    xs[4, 0], xs[4, 1], xs[5, 0], xs[5, 1] = hm0, hm1, hs0, hs1
    ks[0], ks[1], ks[2], ks[3] = held_seq_m, held_seq_s, since_m, since_s
