"""Robot models against docs/design.md §4 and the paper's Properties 1–2.

Derivatives are taken by central finite differences of the library's own M(q), forward(q) and
mechanical_energy, so each check ties two independently written pieces of the model together.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from teleop.shared.core.config import RobotCfg
from teleop.shared.core.robots import (
    MASS,
    PLANAR2R,
    accel,
    coriolis,
    forward,
    gravity,
    jacobian,
    mass_matrix,
    mechanical_energy,
    params,
    rk4_step,
)
from teleop.shared.core.step import site_control
from teleop.shared.core.wave import master_coupling, slave_coupling

F64 = NDArray[np.float64]

angle = st.floats(min_value=-np.pi, max_value=np.pi)
rate = st.floats(min_value=-3.0, max_value=3.0)
length = st.floats(min_value=0.2, max_value=2.0)
link_mass = st.floats(min_value=0.2, max_value=5.0)


@st.composite
def arm(draw: st.DrawFn, with_gravity: bool = True) -> F64:
    g = draw(st.sampled_from([0.0, 9.81])) if with_gravity else 0.0
    cfg = RobotCfg(
        model="planar2r", l1=draw(length), l2=draw(length), m1=draw(link_mass), m2=draw(link_mass), gravity=g
    )
    return params(cfg)


@st.composite
def state(draw: st.DrawFn) -> tuple[F64, F64]:
    return np.array([draw(angle), draw(angle)]), np.array([draw(rate), draw(rate)])


def m_dot(p: F64, q: F64, qd: F64, h: float = 1e-6) -> F64:
    """Ṁ = dM/dt along the motion, by central differences along q̇."""
    return (mass_matrix(p, q + h * qd) - mass_matrix(p, q - h * qd)) / (2.0 * h)


def is_skew(a: F64, tol: float) -> bool:
    return bool(np.max(np.abs(a + a.T)) <= tol)


def is_spd(a: F64) -> bool:
    return bool(np.allclose(a, a.T, rtol=0.0, atol=1e-12) and np.linalg.eigvalsh(a).min() > 0.0)


PAPER_ARM = params(RobotCfg(model="planar2r", l1=1.0, l2=0.8, m1=1.5, m2=1.0, gravity=9.81))


# ------------------------------------------------------------------ structure (Properties 1 and 2)


@given(arm(), state())
def test_mdot_minus_2c_is_skew(p: F64, x: tuple[F64, F64]) -> None:
    q, qd = x
    n = m_dot(p, q, qd) - 2.0 * coriolis(p, q, qd)
    assert is_skew(n, 1e-6 * (1.0 + np.max(np.abs(mass_matrix(p, q))) * (1.0 + np.max(np.abs(qd)))))


def test_skew_check_fails_without_the_factor_two() -> None:
    q, qd = np.array([0.3, 1.1]), np.array([0.7, -1.2])
    assert not is_skew(m_dot(PAPER_ARM, q, qd) - coriolis(PAPER_ARM, q, qd), 1e-3)


@given(arm(), state())
def test_mdot_equals_c_plus_c_transpose(p: F64, x: tuple[F64, F64]) -> None:
    """Christoffel C satisfies Ṁ = C + Cᵀ (equivalent to the skew property plus symmetry of Ṁ)."""
    q, qd = x
    c = coriolis(p, q, qd)
    assert np.allclose(m_dot(p, q, qd), c + c.T, atol=1e-6)


@given(arm(), state())
def test_mass_matrix_symmetric_positive_definite(p: F64, x: tuple[F64, F64]) -> None:
    q, _ = x
    m = mass_matrix(p, q)
    assert is_spd(m)
    # Bounded above and below independently of q (Property 1): M depends on q₂ only.
    assert np.array_equal(m, mass_matrix(p, np.array([q[0] + 1.234, q[1]])))


def test_spd_check_fails_for_an_indefinite_matrix() -> None:
    m = mass_matrix(PAPER_ARM, np.array([0.0, 0.5]))
    indefinite = m.copy()
    indefinite[0, 0] = -indefinite[0, 0]
    assert not is_spd(indefinite)
    assert not is_spd(m + np.array([[0.0, 0.1], [0.0, 0.0]]))  # not symmetric


@given(arm(), state())
def test_jacobian_matches_finite_differences(p: F64, x: tuple[F64, F64]) -> None:
    q, _ = x
    h = 1e-6
    fd = np.column_stack([(forward(p, q + h * e) - forward(p, q - h * e)) / (2.0 * h) for e in np.eye(2)])
    assert np.allclose(jacobian(p, q), fd, atol=1e-7)


def test_jacobian_check_fails_for_the_transpose() -> None:
    q, h = np.array([0.4, 0.9]), 1e-6
    fd = np.column_stack(
        [(forward(PAPER_ARM, q + h * e) - forward(PAPER_ARM, q - h * e)) / (2.0 * h) for e in np.eye(2)]
    )
    assert not np.allclose(jacobian(PAPER_ARM, q).T, fd, atol=1e-7)


def test_forward_kinematics_at_known_poses() -> None:
    l1, l2 = PAPER_ARM[2], PAPER_ARM[3]
    assert np.allclose(forward(PAPER_ARM, np.array([0.0, 0.0])), [l1 + l2, 0.0])
    assert np.allclose(forward(PAPER_ARM, np.array([np.pi / 2, 0.0])), [0.0, l1 + l2])
    assert np.allclose(forward(PAPER_ARM, np.array([0.0, np.pi / 2])), [l1, l2])


@given(arm(), state())
def test_gravity_is_the_gradient_of_the_potential(p: F64, x: tuple[F64, F64]) -> None:
    """g(q) = ∂P/∂q, with P = mechanical_energy at rest (its potential part)."""
    q, _ = x
    h, zero = 1e-6, np.zeros(2)
    fd = np.array(
        [(mechanical_energy(p, q + h * e, zero) - mechanical_energy(p, q - h * e, zero)) / (2 * h) for e in np.eye(2)]
    )
    assert np.allclose(gravity(p, q), fd, atol=1e-6)


def test_kinetic_energy_is_half_qd_m_qd() -> None:
    p = params(RobotCfg(model="planar2r", gravity=0.0))
    q, qd = np.array([0.2, 0.7]), np.array([1.0, -0.5])
    assert np.isclose(mechanical_energy(p, q, qd), 0.5 * qd @ mass_matrix(p, q) @ qd)


# ------------------------------------------------------------------ the closed loop [4] → [5]


def closed_loop_residual(p: F64, q: F64, qd: F64, wave: F64, lam: float, is_master: bool, lam_check: float) -> F64:
    """M ṙ + C r − τ̄ with ṙ = q̈ + λ q̇, q̈ from the dynamics [3] under the site's τ [4]."""
    b, k = 1.2, 2.0
    tau, _, r = site_control(p, q, qd, wave, lam, b, k, is_master)
    # τ̄_m = −F_md, τ̄_s = +F_sd (docs/design.md §1)
    tau_bar = -master_coupling(r, wave, b, k)[1] if is_master else slave_coupling(r, wave, b, k)[1]
    qdd = accel(p, q, qd, tau, 0.0)
    r_check = qd + lam_check * q
    return np.asarray(mass_matrix(p, q) @ (qdd + lam_check * qd) + coriolis(p, q, qd) @ r_check - tau_bar)


@given(arm(), state(), st.floats(min_value=0.1, max_value=3.0), st.booleans(), angle, angle)
def test_preliminary_feedback_gives_the_passive_closed_loop(
    p: F64, x: tuple[F64, F64], lam: float, is_master: bool, w0: float, w1: float
) -> None:
    """τ = −M λ q̇ − C λ q + g + τ̄ [4] turns the robot [3] into M ṙ + C r = τ̄ [5], r = q̇ + λ q
    (free motion, τ_ext = 0), for either site's coupling."""
    q, qd = x
    res = closed_loop_residual(p, q, qd, np.array([w0, w1]), lam, is_master, lam)
    assert np.allclose(res, 0.0, atol=1e-9 * (1.0 + np.max(np.abs(mass_matrix(p, q))) * 10.0))


def test_closed_loop_check_fails_for_another_lambda() -> None:
    q, qd, wave = np.array([0.3, 0.8]), np.array([0.5, -0.7]), np.array([0.2, 0.1])
    assert not np.allclose(closed_loop_residual(PAPER_ARM, q, qd, wave, 1.0, True, 1.5), 0.0, atol=1e-3)


# ------------------------------------------------------------------ integration


def run(p: F64, q: F64, qd: F64, dt: float, steps: int, tau: F64 | None = None) -> tuple[F64, F64, float]:
    """Integrate with rk4_step; returns final (q, q̇) and the work Σ τ·Δq of a torque held over each
    step (exact for a zero-order hold: ∫ τ·q̇ dt = τ·Δq)."""
    work = 0.0
    t = np.zeros(2) if tau is None else tau
    for _ in range(steps):
        q_next, qd = rk4_step(p, q, qd, t, 0.0, dt)
        work += float(t @ (q_next - q))
        q = q_next
    return q, qd, work


@settings(max_examples=6)
@given(arm(with_gravity=False), state(), st.booleans())
def test_free_arm_conserves_energy(p_no_g: F64, x: tuple[F64, F64], with_gravity: bool) -> None:
    """Uncontrolled, frictionless: mechanical energy is constant up to RK4 error over 3 s at dt = 1 ms.
    That error is small, or (a fast, chaotic swing) it is RK4's: halving dt divides it by about 16
    (at least 8 asked). A wrong M, C or g makes the energy drift whatever dt is."""
    p = p_no_g.copy()
    p[6] = 9.81 if with_gravity else 0.0
    q0, qd0 = x
    e0 = mechanical_energy(p, q0, qd0)
    scale = 1.0 + abs(e0) + float(np.sum(p[4:6] * (p[2] + p[3]))) * p[6]
    q, qd, _ = run(p, q0, qd0, 1e-3, 3000)
    drift = abs(mechanical_energy(p, q, qd) - e0)
    if drift <= 1e-7 * scale:
        return
    q, qd, _ = run(p, q0, qd0, 5e-4, 6000)
    drift_half = abs(mechanical_energy(p, q, qd) - e0)
    assert drift <= 1e-4 * scale and drift_half <= drift / 8.0, (drift, drift_half, scale)


def test_work_energy_balance_with_torque() -> None:
    """With a constant torque, ΔE = ∫ τ·q̇ dt; the check fails if the work is counted with the wrong
    sign (so it would catch a wrong C, g or M in the dynamics)."""
    q0, qd0, tau = np.array([0.3, -0.4]), np.array([0.5, 1.0]), np.array([0.8, -0.3])
    e0 = mechanical_energy(PAPER_ARM, q0, qd0)
    q, qd, work = run(PAPER_ARM, q0, qd0, 1e-3, 2000, tau)
    d_e = mechanical_energy(PAPER_ARM, q, qd) - e0
    assert abs(work) > 0.1
    assert abs(d_e - work) < 1e-7
    assert abs(d_e + work) > 0.1


def test_energy_check_fails_with_damping() -> None:
    """The conservation tolerance above is tight enough to see a small viscous loss."""
    p = params(RobotCfg(model="planar2r", gravity=9.81))
    q, qd = np.array([0.3, 0.2]), np.array([1.0, -1.0])
    e0 = mechanical_energy(p, q, qd)
    for _ in range(3000):
        q, qd = rk4_step(p, q, qd, -0.01 * qd, 0.0, 1e-3)
    assert e0 - mechanical_energy(p, q, qd) > 1e-4


# ------------------------------------------------------------------ the mass model (paper §V)


def test_mass_model_matrices() -> None:
    p = params(RobotCfg(model="mass", mass=2.5))
    assert p[0] == MASS and params(RobotCfg(model="planar2r"))[0] == PLANAR2R
    q, qd = np.array([0.7]), np.array([-1.3])
    assert mass_matrix(p, q).tolist() == [[2.5]]
    assert coriolis(p, q, qd).tolist() == [[0.0]]
    assert gravity(p, q).tolist() == [0.0]
    assert jacobian(p, q).tolist() == [[1.0]]
    assert forward(p, q).tolist() == [0.7]
    assert mechanical_energy(p, q, qd) == 0.5 * 2.5 * 1.3**2


@settings(max_examples=25)
@given(
    st.floats(min_value=0.1, max_value=10.0),
    st.floats(min_value=0.0, max_value=5.0),
    st.floats(min_value=-5.0, max_value=5.0),
    st.floats(min_value=-2.0, max_value=2.0),
    st.floats(min_value=-2.0, max_value=2.0),
)
def test_mass_model_is_exact_under_constant_force(m: float, added: float, f: float, q0: float, v0: float) -> None:
    """M q̈ = τ with τ held: q(t) = q₀ + v₀ t + ½ (τ/(m + m_e)) t², q̇(t) = v₀ + (τ/(m + m_e)) t, exactly
    (an environment's added mass m_e is carried rigidly)."""
    p = params(RobotCfg(model="mass", mass=m))
    dt, steps = 1e-3, 500
    q, qd = np.array([q0]), np.array([v0])
    for _ in range(steps):
        q, qd = rk4_step(p, q, qd, np.array([f]), added, dt)
    t, a = dt * steps, f / (m + added)
    assert np.isclose(q[0], q0 + v0 * t + 0.5 * a * t * t, rtol=0.0, atol=1e-10)
    assert np.isclose(qd[0], v0 + a * t, rtol=0.0, atol=1e-10)


def test_mass_exactness_check_fails_if_added_mass_is_ignored() -> None:
    p = params(RobotCfg(model="mass", mass=1.0))
    q, qd = np.array([0.0]), np.array([0.0])
    for _ in range(1000):
        q, qd = rk4_step(p, q, qd, np.array([1.0]), 1.0, 1e-3)
    assert not np.isclose(qd[0], 1.0, atol=1e-3)  # τ/m would give 1.0; τ/(m + m_e) gives 0.5
    assert np.isclose(qd[0], 0.5, atol=1e-12)


@pytest.mark.parametrize("added_mass", [0.2, 1.0])
def test_an_attached_mass_keeps_the_free_arms_energy(added_mass: float) -> None:
    """planar2r with a mass m_e rigidly at the tip, no torque, no gravity: the kinetic energy
    ½ q̇ᵀ(M + m_e JᵀJ) q̇ is conserved (the m_e Jᵀ J̇ q̇ term once missing made it swing by ±50 %)."""
    p = params(RobotCfg(model="planar2r"))
    q, qd = np.array([0.3, 1.2]), np.array([2.0, -3.0])

    def kinetic(q: np.ndarray, qd: np.ndarray) -> float:
        jac = jacobian(p, q)
        return float(0.5 * qd @ (mass_matrix(p, q) + added_mass * jac.T @ jac) @ qd)

    e0, energies = kinetic(q, qd), []
    for _ in range(5000):
        q, qd = rk4_step(p, q, qd, np.zeros(2), added_mass, 1e-3)
        energies.append(kinetic(q, qd))
    assert max(abs(e - e0) for e in energies) < 1e-6 * e0
