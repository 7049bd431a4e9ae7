"""Wave (scattering) variables and the coupling of each site to the channel (docs/design.md §1).

Convention: the master sends u_m and receives v_m; the slave receives u_s and sends v_s.
All functions are elementwise over the n joints; b, K_m, K_s are scalars (diagonal gains).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.jit import njit

__all__ = ["force_flow_from_waves", "master_coupling", "slave_coupling", "waves_from_force_flow"]

Vec = NDArray[np.float64]


@njit
def waves_from_force_flow(f: Vec, r: Vec, b: float) -> tuple[Vec, Vec]:
    """Scattering transform [8]: u = (F + b r)/√(2b), v = (F − b r)/√(2b)."""
    s = math.sqrt(2.0 * b)
    return (f + b * r) / s, (f - b * r) / s


@njit
def force_flow_from_waves(u: Vec, v: Vec, b: float) -> tuple[Vec, Vec]:
    """Inverse transform: F = √(b/2)(u + v), r = (u − v)/√(2b). Power: F·r = (u² − v²)/2."""
    return math.sqrt(b / 2.0) * (u + v), (u - v) / math.sqrt(2.0 * b)


@njit
def master_coupling(r_m: Vec, v_m: Vec, b: float, k_m: float) -> tuple[Vec, Vec, Vec]:
    """Master side of the channel, solved for what it sends (docs/design.md §1, erratum applied):

        r_md = (K_m r_m − √(2b) v_m)/(K_m + b),  F_md = K_m (r_m − r_md),  u_m = √(2b) r_md + v_m.

    Returns (u_m, F_md, r_md); the master's coupling torque is τ̄_m = −F_md. With K_m = b this
    collapses to u_m = √(b/2) r_m.
    """
    s = math.sqrt(2.0 * b)
    n = r_m.shape[0]
    u_m, f_md, r_md = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):  # elementwise, without temporaries (called every tick)
        r_md[i] = (k_m * r_m[i] - s * v_m[i]) / (k_m + b)
        f_md[i] = k_m * (r_m[i] - r_md[i])
        u_m[i] = s * r_md[i] + v_m[i]
    return u_m, f_md, r_md


@njit
def slave_coupling(r_s: Vec, u_s: Vec, b: float, k_s: float) -> tuple[Vec, Vec, Vec]:
    """Slave side of the channel, solved for what it sends (docs/design.md §1):

        r_sd = (√(2b) u_s + K_s r_s)/(K_s + b),  F_sd = K_s (r_sd − r_s),  v_s = u_s − √(2b) r_sd.

    Returns (v_s, F_sd, r_sd); the slave's coupling torque is τ̄_s = +F_sd. With K_s = b this
    collapses to v_s = −√(b/2) r_s.
    """
    s = math.sqrt(2.0 * b)
    n = r_s.shape[0]
    v_s, f_sd, r_sd = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):  # elementwise, without temporaries (called every tick)
        r_sd[i] = (s * u_s[i] + k_s * r_s[i]) / (k_s + b)
        f_sd[i] = k_s * (r_sd[i] - r_s[i])
        v_s[i] = u_s[i] - s * r_sd[i]
    return v_s, f_sd, r_sd
