"""One control tick of a site: the function the offline simulator and the live processes share.

Per tick (both sites): read the newest received wave (:func:`receive`), compute the passive output
r = q̇ + λq [6], the coupling to the channel (:mod:`teleop.shared.core.wave`), the preliminary feedback [4]

    τ = −M λ q̇ − C λ q + g + τ̄,   τ̄_m = −F_md,  τ̄_s = +F_sd,

then hold τ + Jᵀ f over the tick and integrate (:func:`integrate`: RK4, the environment's force
evaluated at every stage). With this τ the closed loop is M ṙ + C r = τ_ext + τ̄ [5].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.config import EnvironmentCfg
from teleop.shared.core.jit import njit
from teleop.shared.core.robots import (
    accel,
    feedback_torque,
    forward,
    jacobian,
    joint_torque,
    mass_quadratic,
    matvec,
    rk4_step,
    task_velocity,
    tip_bias_acceleration,
)
from teleop.shared.core.wave import master_coupling, slave_coupling

__all__ = [
    "ENV_FREE",
    "ENV_MSD",
    "ENV_WALL",
    "environment_force",
    "environment_params",
    "receive",
    "site_control",
    "site_step",
    "site_tick",
    "stored_energy",
]

Vec = NDArray[np.float64]
ENV_FREE, ENV_MSD, ENV_WALL = 0, 1, 2


def environment_params(cfg: EnvironmentCfg) -> tuple[int, Vec]:
    """(kind id, [mass, damping, stiffness, position...]) for the compiled code."""
    kind = {"free": ENV_FREE, "msd": ENV_MSD, "wall": ENV_WALL}[cfg.kind]
    return kind, np.array([cfg.mass, cfg.damping, cfg.stiffness, *cfg.position], dtype=np.float64)


@njit
def environment_force(kind: int, e: Vec, x: Vec, xd: Vec) -> Vec:
    """F_e, the force the slave applies to the environment (the slave feels −Jᵀ F_e).

    msd: F_e = k (x − x₀) + c ẋ, the spring and damper (its mass enters the dynamics as added mass,
    and the reported force with it, :func:`slave_env_force`);
    wall: along the first task coordinate, F_e = max(0, k (x − x_w) + c ẋ) while x > x_w, never pulling.
    """
    f = np.zeros(x.shape[0])
    if kind == ENV_MSD:
        for i in range(x.shape[0]):
            f[i] = e[2] * (x[i] - e[3 + i]) + e[1] * xd[i]
    elif kind == ENV_WALL:
        pen = x[0] - e[3]
        if pen > 0.0:
            f[0] = max(0.0, e[2] * pen + e[1] * xd[0])
    return f


@njit
def receive(
    has_new: bool,
    new_seq: int,
    new_wave: Vec,
    held_seq: int,
    held_wave: Vec,
    ticks_since_new: int,
    grace_ticks: int,
    hold: bool,
) -> tuple[int, Vec]:
    """The receiver's rule for the wave it uses this tick; returns (seq used or −1, wave).

    A new packet (newer by seq than any seen; older ones were already discarded) is used as is.
    Without one, the last packet is kept for ``grace_ticks`` ticks (live jitter; 0 in the lockstep
    simulator), then the ``on_missing`` policy applies: ``hold`` keeps the last wave, ``zero`` sends
    zero (the passive choice).
    """
    if has_new:
        return new_seq, new_wave
    if held_seq >= 0 and (hold or ticks_since_new <= grace_ticks):
        return held_seq, held_wave
    return -1, np.zeros(held_wave.shape[0])


@njit
def site_control(
    p: Vec, q: Vec, qd: Vec, rx_wave: Vec, lam: float, b: float, k: float, is_master: bool
) -> tuple[Vec, Vec, Vec]:
    """(τ, outgoing wave, r) of one site for this tick, given the received wave (v_m or u_s)."""
    r = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        r[i] = qd[i] + lam * q[i]
    if is_master:
        wave_out, f_c, _ = master_coupling(r, rx_wave, b, k)
        sign = -1.0  # τ̄_m = −F_md
    else:
        wave_out, f_c, _ = slave_coupling(r, rx_wave, b, k)
        sign = 1.0  # τ̄_s = +F_sd
    tau = feedback_torque(p, q, qd, lam)
    for i in range(tau.shape[0]):
        tau[i] += sign * f_c[i]
    return tau, wave_out, r


@njit
def site_tick(
    p: Vec,
    q: Vec,
    qd: Vec,
    rx_wave: Vec,
    f_task: Vec,
    added_mass: float,
    lam: float,
    b: float,
    k: float,
    is_master: bool,
    dt: float,
    env_kind: int,
    env_p: Vec,
) -> tuple[Vec, Vec, Vec, Vec, Vec]:
    """Control and integrate one tick: returns (τ, outgoing wave, r, q_next, q̇_next).

    ``f_task`` is the task-space force held over the tick: +F_h on the master (the operator's, sampled
    like the controller's τ), 0 on the slave. The environment (``env_kind``, ``env_p``: the slave's;
    ``ENV_FREE`` on the master) is physics, not
    a sampled signal: −Jᵀ F_e(x, ẋ) is evaluated at every stage of the integration
    (:func:`integrate`). Held over the tick instead, a stiff spring gained energy each tick.
    """
    tau, wave_out, r = site_control(p, q, qd, rx_wave, lam, b, k, is_master)
    tau_in = joint_torque(p, q, f_task)  # τ_ext = Jᵀ f, then τ + τ_ext in place
    for i in range(tau_in.shape[0]):
        tau_in[i] = tau[i] + tau_in[i]
    q_next, qd_next = integrate(p, q, qd, tau_in, added_mass, dt, env_kind, env_p)
    return tau, wave_out, r, q_next, qd_next


@njit
def site_step(
    p: Vec,
    q: Vec,
    qd: Vec,
    rx_wave: Vec,
    f_task: Vec,
    added_mass: float,
    lam: float,
    b: float,
    k: float,
    is_master: bool,
    dt: float,
    env_kind: int,
    env_p: Vec,
) -> tuple[Vec, Vec, Vec, Vec, Vec, Vec, float]:
    """A live site's tick in one compiled call: :func:`site_tick`, and at the tick's state (q, q̇) the
    end effector's x = fk(q) and the stored energy ½ rᵀ M(q) r. Returns (τ, outgoing wave, r, x,
    q_next, q̇_next, stored)."""
    tau, wave_out, r, q_next, qd_next = site_tick(p, q, qd, rx_wave, f_task, added_mass, lam, b, k, is_master, dt,
                                                  env_kind, env_p)  # fmt: skip
    return tau, wave_out, r, forward(p, q), q_next, qd_next, stored_energy(p, q, r)


@njit
def _accel_env(p: Vec, q: Vec, qd: Vec, tau: Vec, added_mass: float, env_kind: int, env_p: Vec) -> Vec:
    """q̈ with τ − Jᵀ F_e(x(q), ẋ(q, q̇)) (the environment at this very state)."""
    f = environment_force(env_kind, env_p, forward(p, q), task_velocity(p, q, qd))
    t_env = joint_torque(p, q, f)
    for i in range(t_env.shape[0]):
        t_env[i] = tau[i] - t_env[i]
    return accel(p, q, qd, t_env, added_mass)


@njit
def integrate(
    p: Vec, q: Vec, qd: Vec, tau: Vec, added_mass: float, dt: float, env_kind: int, env_p: Vec
) -> tuple[Vec, Vec]:
    """Advance (q, q̇) by dt: τ held (zero-order hold), the environment force −Jᵀ F_e evaluated at each
    classical RK4 stage (the stages of :func:`teleop.shared.core.robots.rk4_step`). Without an environment, that
    function itself (exact, and cheaper, for ``mass``)."""
    if env_kind == ENV_FREE:
        return rk4_step(p, q, qd, tau, added_mass, dt)
    n = q.shape[0]
    h = 0.5 * dt
    sum_v = np.empty(n)
    sum_a = np.empty(n)
    qk = np.empty(n)
    vk = np.empty(n)
    a = _accel_env(p, q, qd, tau, added_mass, env_kind, env_p)  # a1
    for i in range(n):
        sum_v[i], sum_a[i] = qd[i], a[i]
        qk[i], vk[i] = q[i] + h * qd[i], qd[i] + h * a[i]  # q₂, v₂
    a = _accel_env(p, qk, vk, tau, added_mass, env_kind, env_p)  # a2
    for i in range(n):
        sum_v[i] += 2.0 * vk[i]
        sum_a[i] += 2.0 * a[i]
        qk[i], vk[i] = q[i] + h * vk[i], qd[i] + h * a[i]  # q₃, v₃
    a = _accel_env(p, qk, vk, tau, added_mass, env_kind, env_p)  # a3
    for i in range(n):
        sum_v[i] += 2.0 * vk[i]
        sum_a[i] += 2.0 * a[i]
        qk[i], vk[i] = q[i] + dt * vk[i], qd[i] + dt * a[i]  # q₄, v₄
    a = _accel_env(p, qk, vk, tau, added_mass, env_kind, env_p)  # a4
    q_new = np.empty(n)
    qd_new = np.empty(n)
    for i in range(n):
        q_new[i] = q[i] + dt / 6.0 * (sum_v[i] + vk[i])
        qd_new[i] = qd[i] + dt / 6.0 * (sum_a[i] + a[i])
    return q_new, qd_new


@njit
def slave_env_force(kind: int, e: Vec, p: Vec, q: Vec, qd: Vec, tau: Vec, added_mass: float) -> Vec:
    """F_e, the whole force between the slave and its environment at the tick's start (task space):
    msd: F_e = k (x − x₀) + c ẋ + m ẍ, with ẍ = J q̈ + J̇ q̇ and q̈ the dynamics' own (the first stage of
    :func:`integrate`, under the tick's held τ); wall: :func:`environment_force`. The mass term is
    what the slave feels of the environment's inertia; the dynamics carry it as added mass."""
    f = environment_force(kind, e, forward(p, q), task_velocity(p, q, qd))
    if added_mass > 0.0:
        qdd = _accel_env(p, q, qd, tau, added_mass, kind, e)
        xdd = matvec(jacobian(p, q), qdd)
        bias = tip_bias_acceleration(p, q, qd)
        for i in range(f.shape[0]):
            f[i] += added_mass * (xdd[i] + bias[i])
    return f


@njit
def stored_energy(p: Vec, q: Vec, r: Vec) -> float:
    """A site's stored energy ½ rᵀ M(q) r (the storage function of M ṙ + C r = τ_ext + τ̄)."""
    return 0.5 * mass_quadratic(p, q, r)
