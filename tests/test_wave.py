"""Wave (scattering) variables and the site couplings against docs/design.md §1.

The relations are written out here from docs/design.md §1 (they are the specification); the library's
functions are only called, never re-derived. Each property is followed by a perturbation that breaks it,
so the check is shown to be able to fail.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from teleop.shared.core.wave import force_flow_from_waves, master_coupling, slave_coupling, waves_from_force_flow

Vec = NDArray[np.float64]

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
impedance = st.floats(min_value=1e-2, max_value=1e2)
gain = st.floats(min_value=1e-2, max_value=1e2)


@st.composite
def vecs(draw: st.DrawFn, count: int = 2) -> list[Vec]:
    """``count`` float vectors of one length n ∈ {1, 2, 3} (one entry per joint)."""
    n = draw(st.integers(min_value=1, max_value=3))
    return [np.array(draw(st.lists(finite, min_size=n, max_size=n)), dtype=np.float64) for _ in range(count)]


def mag(*xs: Vec | float) -> float:
    """The largest magnitude among the quantities of a check (what rounding error is relative to)."""
    return max(float(np.max(np.abs(x))) for x in xs)


def close(a: Vec, b: Vec, scale: float) -> bool:
    """Equal up to rounding, relative to the size of the quantities involved."""
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= 1e-9 * (1.0 + scale)))


def scattering(f: Vec, r: Vec, b: float) -> tuple[Vec, Vec]:
    """docs/design.md §1 [8]: u = (F + b r)/√(2b), v = (F − b r)/√(2b)."""
    return (f + b * r) / math.sqrt(2.0 * b), (f - b * r) / math.sqrt(2.0 * b)


# ------------------------------------------------------------------ transform


@given(vecs(), impedance)
def test_transform_matches_definition_and_round_trips(fr: list[Vec], b: float) -> None:
    f, r = fr
    u, v = waves_from_force_flow(f, r, b)
    u_ref, v_ref = scattering(f, r, b)
    scale = mag(f / math.sqrt(b), r * math.sqrt(b), u, v)
    assert close(u, u_ref, scale) and close(v, v_ref, scale)
    f2, r2 = force_flow_from_waves(u, v, b)
    assert close(f2, f, mag(f, u * math.sqrt(b), v * math.sqrt(b)))
    assert close(r2, r, mag(r, u / math.sqrt(b), v / math.sqrt(b)))


def test_round_trip_fails_with_the_wrong_impedance() -> None:
    f, r, b = np.array([0.7, -1.3]), np.array([0.4, 2.0]), 1.2
    u, v = waves_from_force_flow(f, r, b)
    f2, r2 = force_flow_from_waves(u, v, 2.0 * b)
    assert not close(f2, f, 1.0) and not close(r2, r, 1.0)


@given(vecs(), impedance)
def test_power_identity(fr: list[Vec], b: float) -> None:
    """F·r = (u² − v²)/2, joint by joint: the wave carries exactly the power of the port."""
    f, r = fr
    u, v = waves_from_force_flow(f, r, b)
    assert close(f * r, (u * u - v * v) / 2.0, mag(u * u, v * v))


def test_power_identity_fails_with_swapped_waves() -> None:
    f, r = np.array([0.5]), np.array([0.8])
    u, v = waves_from_force_flow(f, r, 1.2)
    assert not close(f * r, (v * v - u * u) / 2.0, 1.0)


# ------------------------------------------------------------------ couplings, general K ≠ b


@given(vecs(), impedance, gain)
def test_master_coupling_solves_the_scattering_relations(rv: list[Vec], b: float, k_m: float) -> None:
    """Given r_m and the received v_m: F_md = K_m (r_m − r_md) (erratum sign), and (u_m, v_m) are the
    waves of (F_md, r_md): u_m = (F_md + b r_md)/√(2b), v_m = (F_md − b r_md)/√(2b)."""
    r_m, v_m = rv
    u_m, f_md, r_md = master_coupling(r_m, v_m, b, k_m)
    assert close(f_md, k_m * (r_m - r_md), mag(k_m * r_m, k_m * r_md))
    u_ref, v_ref = scattering(f_md, r_md, b)
    scale = mag(f_md / math.sqrt(b), r_md * math.sqrt(b), u_m, v_m, k_m * r_m / math.sqrt(b))
    assert close(u_m, u_ref, scale) and close(v_m, v_ref, scale)


def test_master_coupling_check_fails_with_the_printed_sign() -> None:
    """The paper's printed F_md = K_m (r_md − r_m) is not consistent with the waves the master sends."""
    r_m, v_m, b, k_m = np.array([0.6]), np.array([-0.3]), 1.2, 2.0
    u_m, _, r_md = master_coupling(r_m, v_m, b, k_m)
    u_ref, v_ref = scattering(k_m * (r_md - r_m), r_md, b)
    assert not (close(u_m, u_ref, 1.0) and close(v_m, v_ref, 1.0))


@given(vecs(), impedance, gain)
def test_slave_coupling_solves_the_scattering_relations(rv: list[Vec], b: float, k_s: float) -> None:
    """Given r_s and the received u_s: F_sd = K_s (r_sd − r_s), u_s = (F_sd + b r_sd)/√(2b),
    v_s = (F_sd − b r_sd)/√(2b)."""
    r_s, u_s = rv
    v_s, f_sd, r_sd = slave_coupling(r_s, u_s, b, k_s)
    assert close(f_sd, k_s * (r_sd - r_s), mag(k_s * r_s, k_s * r_sd))
    u_ref, v_ref = scattering(f_sd, r_sd, b)
    scale = mag(f_sd / math.sqrt(b), r_sd * math.sqrt(b), u_s, v_s, k_s * r_s / math.sqrt(b))
    assert close(u_s, u_ref, scale) and close(v_s, v_ref, scale)


def test_slave_coupling_check_fails_with_a_flipped_sign() -> None:
    r_s, u_s, b, k_s = np.array([0.6]), np.array([-0.3]), 1.2, 2.0
    v_s, _, r_sd = slave_coupling(r_s, u_s, b, k_s)
    u_ref, v_ref = scattering(k_s * (r_s - r_sd), r_sd, b)
    assert not (close(u_s, u_ref, 1.0) and close(v_s, v_ref, 1.0))


@given(vecs(), impedance, gain)
def test_couplings_are_passive_dampers(rv: list[Vec], b: float, k: float) -> None:
    """Each coupling is a damper K between r and r_d, so it only dissipates:
    master: F_md·r_m (from the robot) − (u_m² − v_m²)/2 (into the channel) = K_m (r_m − r_md)² ≥ 0;
    slave:  (u_s² − v_s²)/2 (from the channel) − F_sd·r_s (into the robot) = K_s (r_sd − r_s)² ≥ 0."""
    r, w = rv
    u_m, f_md, r_md = master_coupling(r, w, b, k)
    scale = mag(u_m * u_m, w * w, f_md * r, k * r * r, k * r_md * r_md)
    assert close(f_md * r - (u_m * u_m - w * w) / 2.0, k * (r - r_md) ** 2, scale)
    v_s, f_sd, r_sd = slave_coupling(r, w, b, k)
    scale = mag(v_s * v_s, w * w, f_sd * r, k * r * r, k * r_sd * r_sd)
    assert close((w * w - v_s * v_s) / 2.0 - f_sd * r, k * (r - r_sd) ** 2, scale)


def test_flipped_master_force_would_inject_energy() -> None:
    """With the printed sign (τ̄_m = +F_md) the master's coupling is an active element."""
    r, w, b, k = np.array([1.0]), np.array([0.0]), 1.2, 1.2
    u_m, f_md, _ = master_coupling(r, w, b, k)
    into_channel = (u_m * u_m - w * w) / 2.0
    assert float((f_md * r - into_channel)[0]) > 0.0
    assert float((-f_md * r - into_channel)[0]) < 0.0


@given(vecs(), impedance, gain)
def test_reflection_coefficient(rv: list[Vec], b: float, k: float) -> None:
    """The part of the outgoing wave that is the incoming one sent back is (K − b)/(K + b) of it, on
    both sides; it vanishes only for K = b (docs/design.md §3.5)."""
    r, w = rv
    rho = (k - b) / (k + b)
    u_m, _, _ = master_coupling(r, w, b, k)
    u_m0, _, _ = master_coupling(r, np.zeros_like(w), b, k)
    scale = mag(u_m, u_m0, w, r * math.sqrt(b))
    assert close(u_m - u_m0, rho * w, scale)
    v_s, _, _ = slave_coupling(r, w, b, k)
    v_s0, _, _ = slave_coupling(r, np.zeros_like(w), b, k)
    scale = mag(v_s, v_s0, w, r * math.sqrt(b))
    assert close(v_s - v_s0, rho * w, scale)


# ------------------------------------------------------------------ K = b collapse (paper [14])


@given(vecs(4), impedance)
def test_matched_impedance_collapse(xs: list[Vec], b: float) -> None:
    """K_m = K_s = b: u_m = √(b/2) r_m whatever v_m, v_s = −√(b/2) r_s whatever u_s; and the desired
    outputs are 2 r_md = r_m + r_s*, 2 r_sd = r_m* + r_s, where * is the other side's signal as it
    arrives over a lossless channel (u_s = u_m*, v_m = v_s*)."""
    r_m, r_s, any_v_m, any_u_s = xs
    u_m, _, _ = master_coupling(r_m, any_v_m, b, b)
    assert close(u_m, math.sqrt(b / 2.0) * r_m, mag(u_m, any_v_m, r_m * math.sqrt(b)))
    v_s, _, _ = slave_coupling(r_s, any_u_s, b, b)
    assert close(v_s, -math.sqrt(b / 2.0) * r_s, mag(v_s, any_u_s, r_s * math.sqrt(b)))
    # Close the loop: each side receives what the other one sent.
    _, _, r_md = master_coupling(r_m, v_s, b, b)
    _, _, r_sd = slave_coupling(r_s, u_m, b, b)
    assert close(2.0 * r_md, r_m + r_s, mag(r_m, r_s))
    assert close(2.0 * r_sd, r_m + r_s, mag(r_m, r_s))


def test_collapse_fails_when_k_differs_from_b() -> None:
    r_m, v_m, b = np.array([0.5]), np.array([0.4]), 1.2
    u_m, _, _ = master_coupling(r_m, v_m, b, 1.5 * b)
    assert not close(u_m, math.sqrt(b / 2.0) * r_m, 1.0)
    v_s, _, _ = slave_coupling(r_m, v_m, b, 0.5 * b)
    assert not close(v_s, -math.sqrt(b / 2.0) * r_m, 1.0)


@settings(max_examples=30)
@given(vecs(), impedance)
def test_elementwise_over_joints(rv: list[Vec], b: float) -> None:
    """Joints are independent (diagonal gains): joint i's outputs depend only on joint i's inputs."""
    r, w = rv
    u_all, f_all, rd_all = master_coupling(r, w, b, 2.0 * b)
    for i in range(r.shape[0]):
        u_i, f_i, rd_i = master_coupling(r[i : i + 1].copy(), w[i : i + 1].copy(), b, 2.0 * b)
        assert (u_all[i], f_all[i], rd_all[i]) == (u_i[0], f_i[0], rd_i[0])
