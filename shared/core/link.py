"""Timing of the channel: when a packet reaches its receiver, and which packet a receiver sees as new.

docs/design.md §6: a packet made at tick k is used by its receiver from tick k + d,
d = max(1, round(delay · rate_hz)), where delay = delay_s + jitter_s · U (U ∈ [0, 1) drawn per packet
from the seed). Without ``reorder`` the arrival ticks of one direction never decrease (a late packet
holds back the ones behind it, as a FIFO link does). The live relay releases a packet at the start of
tick k + d − 1 (rig time), so it is at the receiver for tick k + d as in the simulator.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.config import ChannelCfg
from teleop.shared.core.rng import STREAM_JITTER, uniform

__all__ = ["arrival_ticks", "new_packet_per_tick"]

I64 = NDArray[np.int64]


def arrival_ticks(ch: ChannelCfg, seed: int, direction: int, seq: NDArray[np.int64], rate_hz: float) -> I64:
    """k + d for each packet (unconstrained by ordering; see :func:`fifo`)."""
    s = np.atleast_1d(np.asarray(seq, dtype=np.int64))
    delay = np.full(s.shape[0], ch.delay_s)
    if ch.jitter_s > 0.0:
        delay = delay + ch.jitter_s * uniform(seed, direction, STREAM_JITTER, s)
    d = np.maximum(1, np.rint(delay * rate_hz).astype(np.int64))
    return s + d


def fifo(arrive: I64, delivered: NDArray[np.bool_]) -> I64:
    """Arrival ticks of a first-in-first-out link: no delivered packet overtakes an earlier one."""
    out = arrive.copy()
    idx = np.flatnonzero(delivered)
    out[idx] = np.maximum.accumulate(arrive[idx]) if idx.size else arrive[idx]
    return out


def new_packet_per_tick(seq: I64, arrive: I64, delivered: NDArray[np.bool_], n_ticks: int) -> I64:
    """For each receiver tick j, the seq of the packet that is new at j, or −1.

    New means newer (by seq) than every packet that arrived before; older ones are stale and dropped,
    exactly the live receiver's rule.
    """
    best = np.full(n_ticks, -1, dtype=np.int64)
    ok = delivered & (arrive < n_ticks)
    np.maximum.at(best, arrive[ok], seq[ok])
    best = np.maximum.accumulate(best)
    prev = np.concatenate(([-1], best[:-1]))
    return np.where(best > prev, best, -1)
