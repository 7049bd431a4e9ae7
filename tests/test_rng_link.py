"""Counter-based draws and channel timing (docs/design.md §6): a packet made at tick k is used by its receiver
from tick k + d, d = max(1, round(delay_s · rate_hz)); without ``reorder`` the link is FIFO; a receiver
only ever uses a packet newer than all it has seen."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

from teleop.shared.core.config import ChannelCfg, parse_scenario
from teleop.shared.core.link import arrival_ticks, fifo, new_packet_per_tick
from teleop.shared.core.loss import TO_MASTER, TO_SLAVE
from teleop.shared.core.rng import STREAM_DROP, STREAM_GE_LOSS, STREAM_GE_TRANSITION, STREAM_JITTER, uniform
from teleop.shared.core.sim import simulate

I64 = NDArray[np.int64]
SEQ = np.arange(100_000, dtype=np.int64)


# ------------------------------------------------------------------ rng


def test_uniform_range_and_moments() -> None:
    u = uniform(0, TO_SLAVE, STREAM_DROP, SEQ)
    assert u.dtype == np.float64 and u.shape == SEQ.shape
    assert u.min() >= 0.0 and u.max() < 1.0
    assert u.mean() == pytest.approx(0.5, abs=0.005)
    assert u.var() == pytest.approx(1.0 / 12.0, abs=0.002)
    counts, _ = np.histogram(u, bins=20, range=(0.0, 1.0))
    chi2 = float(np.sum((counts - SEQ.size / 20) ** 2 / (SEQ.size / 20)))
    assert chi2 < 60.0  # 19 degrees of freedom; p ≈ 1e-5 at 60
    lag1 = np.corrcoef(u[:-1], u[1:])[0, 1]
    assert abs(lag1) < 0.02


def test_uniform_is_a_pure_function_of_its_keys() -> None:
    u = uniform(5, TO_MASTER, STREAM_JITTER, SEQ[:1000])
    assert np.array_equal(u, uniform(5, TO_MASTER, STREAM_JITTER, SEQ[:1000]))
    singles = np.array([uniform(5, TO_MASTER, STREAM_JITTER, k)[0] for k in range(1000)])
    assert np.array_equal(u, singles)
    assert np.array_equal(u[500:], uniform(5, TO_MASTER, STREAM_JITTER, SEQ[500:1000]))


@pytest.mark.parametrize(
    "other",
    [
        (6, TO_MASTER, STREAM_JITTER),
        (5, TO_SLAVE, STREAM_JITTER),
        (5, TO_MASTER, STREAM_DROP),
        (5, TO_MASTER, STREAM_GE_LOSS),
        (5, TO_MASTER, STREAM_GE_TRANSITION),
    ],
)
def test_every_key_changes_the_draws(other: tuple[int, int, int]) -> None:
    """The purity check above can fail: change any one key and the draws are different and uncorrelated."""
    base = uniform(5, TO_MASTER, STREAM_JITTER, SEQ[:20000])
    alt = uniform(*other, SEQ[:20000])
    assert np.mean(base == alt) < 0.001
    assert abs(np.corrcoef(base, alt)[0, 1]) < 0.03


def test_large_seeds_are_accepted() -> None:
    u = uniform(2**63 - 1, TO_SLAVE, STREAM_DROP, SEQ[:100])
    assert u.min() >= 0.0 and u.max() < 1.0


# ------------------------------------------------------------------ arrival ticks


@pytest.mark.parametrize(
    ("delay_s", "rate_hz", "d"),
    [(0.0, 1000.0, 1), (0.0004, 1000.0, 1), (0.05, 1000.0, 50), (0.2, 500.0, 100), (0.0151, 1000.0, 15)],
)
def test_constant_delay_in_ticks(delay_s: float, rate_hz: float, d: int) -> None:
    ch = ChannelCfg(delay_s=delay_s)
    assert np.array_equal(arrival_ticks(ch, 0, TO_SLAVE, SEQ[:500], rate_hz), SEQ[:500] + d)


@given(st.floats(min_value=0.0, max_value=0.2), st.floats(min_value=0.001, max_value=0.1), st.integers(0, 1000))
def test_jitter_stays_within_delay_and_delay_plus_jitter(delay_s: float, jitter_s: float, seed: int) -> None:
    rate_hz = 1000.0
    ch = ChannelCfg(delay_s=delay_s, jitter_s=jitter_s)
    d = arrival_ticks(ch, seed, TO_MASTER, SEQ[:2000], rate_hz) - SEQ[:2000]
    assert d.min() >= max(1, round(delay_s * rate_hz))
    assert d.max() <= max(1, round((delay_s + jitter_s) * rate_hz))
    if jitter_s * rate_hz >= 5:
        assert np.unique(d).size > 2  # it does jitter
    assert np.array_equal(d + SEQ[:2000], arrival_ticks(ch, seed, TO_MASTER, SEQ[:2000], rate_hz))


def test_fifo_never_lets_a_packet_overtake() -> None:
    ch = ChannelCfg(delay_s=0.01, jitter_s=0.05)
    arrive = arrival_ticks(ch, 3, TO_SLAVE, SEQ[:5000], 1000.0)
    assert np.any(np.diff(arrive) < 0)  # jitter alone would reorder
    delivered = uniform(3, TO_SLAVE, STREAM_DROP, SEQ[:5000]) < 0.8
    out = fifo(arrive, delivered)
    assert np.all(np.diff(out[delivered]) >= 0)
    assert np.all(out >= arrive)
    assert np.array_equal(out[~delivered], arrive[~delivered])
    # A packet is only held back as far as the one in front of it.
    assert np.array_equal(out[delivered], np.maximum.accumulate(arrive[delivered]))


def test_new_packet_per_tick_rules() -> None:
    """Newest wins; a stale packet (older than one already seen) is never used; undelivered packets
    and packets arriving after the run are ignored."""
    seq = np.arange(6, dtype=np.int64)
    arrive = np.array([3, 2, 5, 5, 4, 20], dtype=np.int64)  # 1 overtakes 0; 2 and 3 land together
    delivered = np.array([True, True, True, True, False, True])
    new = new_packet_per_tick(seq, arrive, delivered, 8)
    assert new.tolist() == [-1, -1, 1, -1, -1, 3, -1, -1]


def test_new_packet_check_fails_when_packets_are_in_order() -> None:
    """Contrast: in order, each delivered packet is new exactly at its own arrival tick."""
    seq = np.arange(6, dtype=np.int64)
    arrive = seq + 2
    new = new_packet_per_tick(seq, arrive, np.ones(6, dtype=bool), 8)
    assert new.tolist() == [-1, -1, 0, 1, 2, 3, 4, 5]


# ------------------------------------------------------------------ the simulator uses that timing


@pytest.mark.parametrize(("delay_s", "rate_hz", "d"), [(0.0, 1000, 1), (0.05, 1000, 50), (0.2, 500, 100)])
def test_simulator_uses_packet_k_from_tick_k_plus_d(delay_s: float, rate_hz: int, d: int) -> None:
    raw = {"run": {"duration_s": 0.5, "rate_hz": rate_hz}, "slave": {"q0": [0.5]}, "channel": {"delay_s": delay_s}}
    s = parse_scenario(raw)
    res = simulate(s)
    assert np.all(res.v_s != 0.0)  # the slave starts away from rest, so every wave carries something
    j = np.arange(s.run.n_ticks)
    expected = np.where(j >= d, j - d, -1)
    assert np.array_equal(res.rx_seq_m, expected)
    assert np.array_equal(res.rx_seq_s, expected)
    # Until the first packet arrives a receiver uses a zero wave (on_missing = zero).
    assert np.all(res.v_m[:d] == 0.0) and np.all(res.u_s[:d] == 0.0)
    assert np.array_equal(res.u_s[d:], res.u_m[:-d])
    assert np.array_equal(res.v_m[d:], res.v_s[:-d])
