"""The floor for the simulator benchmark: a plain compiled loop of the same 1-DOF law, as a person
would write it by hand for one scenario — floats in locals, no allocation, nothing else.

The law (docs/design.md §1–2, as ``teleop.shared.core.kernels.loop_mass`` runs it): two masses, passive
outputs r = q̇ + λq, wave coupling with gains K_m, K_s, a pulse of force on the master, ``pulse`` loss
applied as ``scale`` (u_s = L u_m, v_m = L v_s) with a delay of d ticks, a mass–spring–damper
environment on the slave. Integration: for a free mass the package's exact step (constant q̈ over the
tick), with the environment classical RK4 with F_e at every stage (teleop.shared.core.step.integrate).
It keeps what a run must keep: q and the two sent waves of every tick (the delayed packets are read
back from them).

``floor_steps_per_s`` times it on a scenario's numbers; ``bench/bench_sim.py`` reports the simulator's
speed as a ratio to it, measured in the same process.
"""

from __future__ import annotations

import math
import time
from typing import Any, cast

import numpy as np
from numba import njit
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@njit(cache=False, nogil=True)
def _accel(m: float, q: float, qd: float, tau: float, m_e: float, k_e: float, c_e: float, x_e: float) -> float:
    """q̈ of a mass m with an attached environment mass m_e, spring k_e to x_e, damper c_e."""
    return (tau - (k_e * (q - x_e) + c_e * qd)) / (m + m_e)


@njit(cache=False, nogil=True)
def floor_loop(
    n_ticks: int, dt: float, m_m: float, m_s: float, lam: float, b: float, k_m: float, k_s: float,
    f_amp: float, f_start_s: float, f_width_s: float, m_e: float, k_e: float, c_e: float, x_e: float,
    period_s: float, rate: float, phase_s: float, delay_ticks: int, q_m0: float, q_s0: float,
    q_m: F64, q_s: F64, u_m: F64, v_s: F64,
) -> None:  # fmt: skip
    """Run the closed loop for ``n_ticks``, writing q_m, q_s and the sent waves u_m, v_s per tick."""
    s = math.sqrt(2.0 * b)
    qm, qdm, qs, qds = q_m0, 0.0, q_s0, 0.0
    window = rate * period_s - 1e-9 * period_s
    h = 0.5 * dt
    for j in range(n_ticks):
        k = j - delay_ticks
        if k >= 0:
            tk = k * dt
            loss = 0.0 if (tk - phase_s) % period_s < window else 1.0
            v_rx, u_rx = loss * v_s[k], loss * u_m[k]
        else:
            v_rx, u_rx = 0.0, 0.0
        t = j * dt
        f_h = f_amp if f_start_s <= t < f_start_s + f_width_s else 0.0
        # Master: τ = −λ m q̇ − F_md + F_h; exact step of a free mass.
        r = qdm + lam * qm
        r_md = (k_m * r - s * v_rx) / (k_m + b)
        u_m[j] = s * r_md + v_rx
        a = (-lam * m_m * qdm - k_m * (r - r_md) + f_h) / m_m
        q_m[j] = qm
        qm, qdm = qm + dt * qdm + (0.5 * dt * dt) * a, qdm + dt * a
        # Slave: τ = −λ m q̇ + F_sd; RK4 with the environment at every stage.
        r = qds + lam * qs
        r_sd = (s * u_rx + k_s * r) / (k_s + b)
        v_s[j] = u_rx - s * r_sd
        tau = -lam * m_s * qds + k_s * (r_sd - r)
        a1 = _accel(m_s, qs, qds, tau, m_e, k_e, c_e, x_e)
        q2, v2 = qs + h * qds, qds + h * a1
        a2 = _accel(m_s, q2, v2, tau, m_e, k_e, c_e, x_e)
        q3, v3 = qs + h * v2, qds + h * a2
        a3 = _accel(m_s, q3, v3, tau, m_e, k_e, c_e, x_e)
        q4, v4 = qs + dt * v3, qds + dt * a3
        a4 = _accel(m_s, q4, v4, tau, m_e, k_e, c_e, x_e)
        q_s[j] = qs
        qs = qs + dt / 6.0 * (qds + 2.0 * v2 + 2.0 * v3 + v4)
        qds = qds + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


def floor_args(s: Any) -> tuple[Any, ...]:
    """The floor's arguments (without the output arrays) from a scenario of the benchmark's kind:
    ``mass`` robots, a ``pulse`` operator, an ``msd`` environment, ``pulse`` loss in ``scale`` mode."""
    assert s.master.robot.model == s.slave.robot.model == "mass"
    assert s.operator.kind == "pulse" and s.environment.kind == "msd"
    assert s.channel.loss.model == "pulse" and s.channel.loss.apply == "scale" and s.channel.jitter_s == 0.0
    c, e, lo = s.control, s.environment, s.channel.loss
    delay = max(1, round(s.channel.delay_s * s.run.rate_hz))
    return (
        s.run.n_ticks, s.run.dt_s, s.master.robot.mass, s.slave.robot.mass, c.lam, c.b, c.k_m, c.k_s,
        s.operator.amplitude[0], s.operator.start_s, s.operator.width_s, e.mass, e.stiffness, e.damping,
        e.position[0], lo.period_s, lo.rate, lo.phase_s, delay, s.master.q0[0], s.slave.q0[0],
    )  # fmt: skip


def run_floor(s: Any) -> tuple[float, F64, F64]:
    """One timed run of the floor on scenario ``s``: (wall seconds, q_m, q_s)."""
    args = floor_args(s)
    n = s.run.n_ticks
    q_m, q_s, u_m, v_s = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    t0 = time.perf_counter()
    cast(Any, floor_loop)(*args, q_m, q_s, u_m, v_s)
    return time.perf_counter() - t0, q_m, q_s


def floor_steps_per_s(s: Any) -> float:
    """Ticks per second of the floor on scenario ``s`` (compiled before the timed run)."""
    if s.run.n_ticks > 1:
        run_floor(s)  # compile (first call) outside the timing
    wall, _, _ = run_floor(s)
    return float(s.run.n_ticks / wall)
