"""Counter-based random draws: a pure function of (seed, stream, seq), so the simulator and the live
relay make the same decision for the same packet without sharing any generator state.

The mixer is SplitMix64's finaliser applied to a combination of the three keys; it passes the usual
avalanche checks and costs a few numpy operations per call.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["STREAM_DROP", "STREAM_GE_LOSS", "STREAM_GE_TRANSITION", "STREAM_JITTER", "uniform"]

STREAM_DROP = 0
STREAM_JITTER = 1
STREAM_GE_TRANSITION = 2
STREAM_GE_LOSS = 3

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: NDArray[np.uint64]) -> NDArray[np.uint64]:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def uniform(seed: int, direction: int, stream: int, seq: ArrayLike) -> NDArray[np.float64]:
    """U[0, 1) draws keyed by (seed, direction, stream, seq); vectorised over ``seq``."""
    s = np.atleast_1d(np.asarray(seq, dtype=np.int64)).astype(np.uint64)
    key = np.uint64((seed * 4 + direction) * 16 + stream & 0xFFFFFFFFFFFFFFFF)
    with np.errstate(over="ignore"):
        z = _mix(_mix(np.full_like(s, key) * _GOLDEN + np.uint64(1)) ^ (s * _GOLDEN))
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
