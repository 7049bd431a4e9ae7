"""Energy accounting (docs/design.md §2, §5).

Each packet stands for one tick of power, so a wave w carried for dt brings dt·|w|²/2. The channel's
ledger is what entered minus what left,

    E_ch = Σ_in dt (u_m² + v_s²)/2 − Σ_out dt (u_s² + v_m²)/2,

passive iff it never goes below zero. ``generated`` is the energy the loss stage itself created,
Σ dt · max(0, L² − 1) · |w|²/2 over the packets it passed (0 for every passive form).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["generated_energy", "wave_energy"]


def wave_energy(wave: ArrayLike, dt: float) -> NDArray[np.float64]:
    """dt · |w|²/2 over the last axis (one value per packet)."""
    w = np.asarray(wave, dtype=np.float64)
    return 0.5 * dt * np.sum(w * w, axis=-1)


def generated_energy(wave_in: ArrayLike, factor: ArrayLike, dt: float) -> NDArray[np.float64]:
    """dt · max(0, L² − 1) · |w|²/2 per packet: what a factor |L| > 1 adds to the wave's energy."""
    f = np.asarray(factor, dtype=np.float64)
    return np.maximum(0.0, f * f - 1.0) * wave_energy(wave_in, dt)
