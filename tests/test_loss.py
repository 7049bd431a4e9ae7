"""The loss model L(t) and the loss stage against docs/design.md §2 (and the paper's eq. [2]).

The paper's series is written out here from the paper (seed, eq. [2]) as the specification; the
library is only called. Periodic forms are sampled on an even grid over whole periods, where the mean of
a trigonometric polynomial of lower degree than the grid size is exact.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from teleop.shared.core.config import LossCfg
from teleop.shared.core.energy import generated_energy, wave_energy
from teleop.shared.core.loss import TO_MASTER, TO_SLAVE, LossStage, loss_form

F64 = NDArray[np.float64]


def one_period(period_s: float, n: int = 20000, phase_s: float = 0.0) -> F64:
    return np.asarray(phase_s + np.arange(n) * (period_s / n), dtype=np.float64)


def paper_eq2(t: float, period_s: float, rate: float, terms: int) -> float:
    """The paper's eq. [2], verbatim: L(t) = Σ_{n=1}^{N} aₙ cos(n ω₀ t) + bₙ sin(n ω₀ t), ω₀ = 2π/T,
    aₙ = −sin(2π n α/T)/(π n), bₙ = [cos(2π n α/T) − (−1)ⁿ]/(π n)."""
    w0 = 2.0 * math.pi / period_s
    total = 0.0
    for n in range(1, terms + 1):
        a_n = -1.0 / (math.pi * n) * math.sin(2.0 * math.pi * n * rate)
        b_n = 1.0 / (math.pi * n) * (math.cos(2.0 * math.pi * n * rate) - (-1.0) ** n)
        total += a_n * math.cos(n * w0 * t) + b_n * math.sin(n * w0 * t)
    return total


rates = st.floats(min_value=0.0, max_value=0.99)
periods = st.floats(min_value=0.1, max_value=100.0)
phases = st.floats(min_value=-50.0, max_value=50.0)
times = st.lists(st.floats(min_value=-200.0, max_value=200.0), min_size=1, max_size=50)


# ------------------------------------------------------------------ periodic forms


@given(rates, st.integers(min_value=1, max_value=200), phases, periods, times)
def test_fejer_stays_in_unit_interval(rate: float, terms: int, phase: float, period: float, t: list[float]) -> None:
    grid = np.concatenate([np.asarray(t), one_period(period, 2000, phase)])
    level = loss_form("fejer", grid, period, rate, terms, phase)
    assert level.min() >= -1e-12 and level.max() <= 1.0 + 1e-12


def test_unit_interval_check_fails_for_the_truncated_series() -> None:
    """The same check rejects the plain N-term series (Gibbs overshoot)."""
    level = loss_form("fourier", one_period(10.0), 10.0, 0.02, 20)
    assert not (level.min() >= -1e-12 and level.max() <= 1.0 + 1e-12)


@settings(max_examples=50)
@given(st.floats(min_value=0.01, max_value=0.5), st.integers(min_value=1, max_value=100), periods)
def test_fourier_and_fejer_mean_is_one_minus_rate(rate: float, terms: int, period: float) -> None:
    """Both keep the true DC term 1 − α/T (the fraction of each period that gets through)."""
    t = one_period(period, 4 * terms + 16)
    for form in ("fourier", "fejer"):
        assert loss_form(form, t, period, rate, terms).mean() == pytest.approx(1.0 - rate, abs=1e-9)


def test_fourier_range_and_overshoot() -> None:
    """α/T = 0.02, N = 20: ≈ 0.25 … 1.13 (docs/design.md §2 table): it overshoots 1."""
    level = loss_form("fourier", one_period(10.0), 10.0, 0.02, 20)
    assert 0.24 < level.min() < 0.26
    assert 1.12 < level.max() < 1.14


def test_fourier_approaches_the_pulse_with_more_terms() -> None:
    """The series is the pulse's: its L² distance to the pulse shrinks as N grows."""
    t = one_period(10.0, 40000)
    pulse = loss_form("pulse", t, 10.0, 0.05)
    err = [np.sqrt(np.mean((loss_form("fourier", t, 10.0, 0.05, n) - pulse) ** 2)) for n in (5, 20, 80, 320)]
    assert all(a > b for a, b in itertools.pairwise(err))
    assert err[-1] < 0.02


@settings(max_examples=50)
@given(rates, st.integers(min_value=1, max_value=40), periods, times)
def test_paper_form_is_eq2_verbatim(rate: float, terms: int, period: float, t: list[float]) -> None:
    level = loss_form("paper", t, period, rate, terms, 0.0)
    ref = np.array([paper_eq2(x % period, period, rate, terms) for x in t])
    assert np.allclose(level, ref, rtol=0.0, atol=1e-9)


def test_paper_form_check_fails_against_the_true_series() -> None:
    t = one_period(10.0, 200)
    ref = np.array([paper_eq2(x, 10.0, 0.02, 20) for x in t])
    assert not np.allclose(loss_form("fourier", t, 10.0, 0.02, 20), ref, atol=1e-3)


def test_paper_form_mean_zero_and_range() -> None:
    """No constant term: mean 0 (it passes nothing on average); range ≈ −0.57 … 0.61 for α/T = 0.02,
    N = 20 (docs/design.md §2 table), so |L| < 1 everywhere."""
    level = loss_form("paper", one_period(10.0), 10.0, 0.02, 20)
    assert abs(level.mean()) < 1e-9
    assert -0.58 < level.min() < -0.56
    assert 0.60 < level.max() < 0.62


@given(
    st.floats(min_value=0.01, max_value=0.9),
    st.floats(min_value=0.5, max_value=50.0),
    st.floats(min_value=-20.0, max_value=20.0),
    st.integers(min_value=-3, max_value=3),
    st.floats(min_value=0.01, max_value=0.99),
)
def test_pulse_window(rate: float, period: float, phase: float, k: int, x: float) -> None:
    """pulse is exactly 0 on [phase, phase + α) mod T and exactly 1 on the rest of the period."""
    alpha = rate * period
    inside = phase + k * period + x * alpha
    outside = phase + k * period + alpha + x * (period - alpha)
    level = loss_form("pulse", [inside, outside], period, rate, 20, phase)
    assert level.tolist() == [0.0, 1.0]


def test_pulse_fraction_and_phase_shift() -> None:
    t = one_period(10.0, 10000)
    assert loss_form("pulse", t, 10.0, 0.05).mean() == pytest.approx(0.95, abs=1e-3)
    # Without a phase the window is at the start of the period; with phase_s = 3 it moves to [3, 3.5).
    assert loss_form("pulse", [0.1, 3.1], 10.0, 0.05).tolist() == [0.0, 1.0]
    assert loss_form("pulse", [0.1, 3.1], 10.0, 0.05, phase_s=3.0).tolist() == [1.0, 0.0]


@settings(max_examples=50)
@given(st.sampled_from(["pulse", "paper", "fourier", "fejer"]), rates, periods, phases, times)
def test_phase_shifts_every_form(form: str, rate: float, period: float, phase: float, t: list[float]) -> None:
    """L(t; phase) = L(t − phase; 0): the phase moves the window and nothing else."""
    tt = np.asarray(t)
    shifted = loss_form(form, tt, period, rate, 20, phase)
    ref = loss_form(form, tt - phase, period, rate, 20, 0.0)
    assert np.allclose(shifted, ref, atol=1e-9)


def test_phase_shift_check_fails_without_the_phase() -> None:
    t = one_period(10.0, 500)
    assert not np.allclose(loss_form("fejer", t, 10.0, 0.05, 20, 2.5), loss_form("fejer", t, 10.0, 0.05, 20, 0.0))


def test_unknown_form_is_an_error() -> None:
    with pytest.raises(ValueError, match="unknown loss form"):
        loss_form("square", [0.0], 10.0, 0.02)


# ------------------------------------------------------------------ energy of the loss stage


def test_generated_energy_only_where_the_factor_exceeds_one() -> None:
    """Σ dt·max(0, L² − 1)·|w|²/2 (docs/design.md §5): zero for every passive form, positive exactly at the
    packets where the fourier form overshoots."""
    t = one_period(10.0, 5000)
    wave = np.ones((t.size, 2))
    dt = 1e-3
    for form in ("pulse", "paper", "fejer"):
        assert np.all(generated_energy(wave, loss_form(form, t, 10.0, 0.02, 20), dt) == 0.0)
    level = loss_form("fourier", t, 10.0, 0.02, 20)
    gen = generated_energy(wave, level, dt)
    assert np.array_equal(gen > 0.0, np.abs(level) > 1.0)
    assert np.allclose(gen, (level**2 - 1.0).clip(min=0.0) * wave_energy(wave, dt))


# ------------------------------------------------------------------ the loss stage


def stage(seed: int = 0, direction: int = TO_SLAVE, **kw: Any) -> LossStage:
    return LossStage(replace(LossCfg(), **kw), seed, direction)


def packets(n: int, rate_hz: float = 1000.0) -> tuple[NDArray[np.int64], F64]:
    seq = np.arange(n, dtype=np.int64)
    return seq, seq / rate_hz


def test_scale_passes_every_packet_times_level() -> None:
    seq, t = packets(20000)
    factor, delivered, level = stage(model="fejer", apply="scale", period_s=2.0, rate=0.1).decide(seq, t)
    assert delivered.all()
    assert np.array_equal(factor, level)
    assert np.array_equal(level, loss_form("fejer", t, 2.0, 0.1, 20))


def test_drop_passes_packets_unchanged_or_not_at_all() -> None:
    seq, t = packets(20000)
    # The phase puts the window's edges half-way between ticks, so no tick sits on a boundary.
    cfg: dict[str, Any] = {"model": "pulse", "apply": "drop", "period_s": 2.0, "rate": 0.1, "phase_s": 0.0005}
    factor, delivered, level = stage(**cfg).decide(seq, t)
    assert np.all(factor == 1.0)
    assert np.array_equal(delivered, level == 1.0)
    assert (~delivered).sum() == 2000  # 0.2 s of every 2 s at 1 kHz, for 20 s


def test_none_passes_everything() -> None:
    seq, t = packets(1000)
    for apply in ("scale", "drop"):
        factor, delivered, _ = stage(model="none", apply=apply).decide(seq, t)
        assert delivered.all() and np.all(factor == 1.0)


def _binned_delivery(level: F64, delivered: NDArray[np.bool_]) -> list[tuple[float, float, int]]:
    """(mean clip(L), delivered fraction, count) in bins of L."""
    edges = np.linspace(-1.0, 1.5, 26)
    out = []
    idx = np.digitize(level, edges)
    for i in np.unique(idx):
        m = idx == i
        out.append((float(np.clip(level[m], 0.0, 1.0).mean()), float(delivered[m].mean()), int(m.sum())))
    return out


@pytest.mark.parametrize("form", ["paper", "fourier", "fejer"])
def test_drop_delivers_with_probability_clip_level(form: str) -> None:
    """apply = drop: a packet with level L gets through with probability clip(L, 0, 1): never when
    L ≤ 0 (paper), always when L ≥ 1 (fourier's overshoot), else with frequency ≈ L."""
    seq, t = packets(200_000)
    _, delivered, level = stage(model=form, apply="drop", period_s=1.0, rate=0.2, seed=3).decide(seq, t)
    assert not delivered[level <= 0.0].any()
    assert delivered[level >= 1.0].all()
    for p, freq, count in _binned_delivery(level, delivered):
        sigma = math.sqrt(max(p * (1.0 - p), 1e-12) / count)
        assert abs(freq - p) <= 5.0 * sigma + 1e-9, (p, freq, count)
    assert delivered.mean() == pytest.approx(np.clip(level, 0.0, 1.0).mean(), abs=0.005)


def test_drop_statistics_check_fails_without_the_clip() -> None:
    """If delivery followed L itself (not clipped) the fourier overshoot packets would not all pass."""
    seq, t = packets(200_000)
    _, delivered, level = stage(model="fourier", apply="drop", period_s=1.0, rate=0.2).decide(seq, t)
    frac_over = delivered[level > 1.0].mean()
    assert frac_over == 1.0 and frac_over != pytest.approx(level[level > 1.0].mean(), abs=1e-3)


@pytest.mark.parametrize("apply", ["scale", "drop"])
@pytest.mark.parametrize("p", [0.0, 0.1, 0.5, 1.0])
def test_bernoulli_loss_fraction(apply: str, p: float) -> None:
    n = 100_000
    seq, t = packets(n)
    factor, delivered, level = stage(model="bernoulli", apply=apply, p=p, seed=7).decide(seq, t)
    lost = (level == 0.0) if apply == "scale" else ~delivered
    if apply == "scale":
        assert delivered.all() and np.array_equal(factor, level)
    else:
        assert np.all(factor == 1.0) and np.array_equal(delivered, level == 1.0)
    sigma = math.sqrt(p * (1.0 - p) / n)
    assert abs(lost.mean() - p) <= 5.0 * sigma + 1e-12


def _bursts(lost: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Lengths of the runs of consecutive lost packets."""
    x = np.concatenate(([0], lost.astype(np.int8), [0]))
    d = np.diff(x)
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


@pytest.mark.parametrize(("p_gb", "p_bg", "loss_good", "loss_bad"), [(0.02, 0.2, 0.0, 1.0), (0.01, 0.05, 0.05, 0.7)])
def test_gilbert_elliott_mean_loss_is_stationary(p_gb: float, p_bg: float, loss_good: float, loss_bad: float) -> None:
    """Mean loss → π_bad·loss_bad + π_good·loss_good with π_bad = p_gb/(p_gb + p_bg)."""
    seq, t = packets(200_000)
    _, _, level = stage(
        model="gilbert-elliott", p_gb=p_gb, p_bg=p_bg, loss_good=loss_good, loss_bad=loss_bad, seed=11
    ).decide(seq, t)
    pi_bad = p_gb / (p_gb + p_bg)
    expected = pi_bad * loss_bad + (1.0 - pi_bad) * loss_good
    assert (level == 0.0).mean() == pytest.approx(expected, abs=0.01)


def test_gilbert_elliott_bursts_are_longer_than_bernoulli() -> None:
    """Same mean loss, but the Markov chain clusters losses: its mean burst ≈ 1/p_bg (loss_bad = 1,
    loss_good = 0), Bernoulli's ≈ 1/(1 − p)."""
    n = 200_000
    seq, t = packets(n)
    p_gb, p_bg = 0.02, 0.2
    _, _, ge = stage(model="gilbert-elliott", p_gb=p_gb, p_bg=p_bg, loss_good=0.0, loss_bad=1.0, seed=5).decide(seq, t)
    p = p_gb / (p_gb + p_bg)
    _, _, be = stage(model="bernoulli", p=p, seed=5).decide(seq, t)
    ge_bursts, be_bursts = _bursts(ge == 0.0), _bursts(be == 0.0)
    assert (ge == 0.0).mean() == pytest.approx((be == 0.0).mean(), abs=0.01)
    assert ge_bursts.mean() == pytest.approx(1.0 / p_bg, rel=0.1)
    assert be_bursts.mean() == pytest.approx(1.0 / (1.0 - p), rel=0.05)
    assert ge_bursts.mean() > 3.0 * be_bursts.mean()


# ------------------------------------------------------------------ per-packet reproducibility

STAGE_CONFIGS: list[dict[str, Any]] = [
    {"model": "pulse", "apply": "drop", "period_s": 0.5, "rate": 0.1},
    {"model": "fejer", "apply": "drop", "period_s": 0.5, "rate": 0.3},
    {"model": "paper", "apply": "drop", "period_s": 0.5, "rate": 0.02},
    {"model": "fourier", "apply": "scale", "period_s": 0.5, "rate": 0.05},
    {"model": "bernoulli", "apply": "scale", "p": 0.2},
    {"model": "bernoulli", "apply": "drop", "p": 0.2},
    {"model": "gilbert-elliott", "apply": "scale", "p_gb": 0.05, "p_bg": 0.3},
    {"model": "gilbert-elliott", "apply": "drop", "p_gb": 0.05, "p_bg": 0.3, "loss_good": 0.1, "loss_bad": 0.8},
]


@pytest.mark.parametrize("cfg", STAGE_CONFIGS, ids=lambda c: f"{c['model']}-{c['apply']}")
def test_batch_decisions_equal_one_at_a_time(cfg: dict[str, Any]) -> None:
    """The simulator decides all packets in one call, the live relay one packet at a time in its own
    stage: they must agree packet for packet."""
    seq, t = packets(1500)
    batch = stage(seed=42, direction=TO_MASTER, **cfg).decide(seq, t)
    live = stage(seed=42, direction=TO_MASTER, **cfg)
    singles = [live.decide(seq[i : i + 1], t[i : i + 1]) for i in range(seq.size)]
    for j in range(3):
        assert np.array_equal(batch[j], np.concatenate([s[j] for s in singles]))


RANDOM_CONFIGS = [c for c in STAGE_CONFIGS if c["model"] not in ("pulse", "fourier")]


@pytest.mark.parametrize("cfg", RANDOM_CONFIGS, ids=lambda c: f"{c['model']}-{c['apply']}")
def test_seeds_and_directions_differ(cfg: dict[str, Any]) -> None:
    """The reproducibility check above can fail: another seed, or the other direction, gives another
    pattern for every random decision (delivery for fractional drop, the level for the stochastic
    models); the same key gives the same one."""
    seq, t = packets(3000)

    def pattern(seed: int, direction: int) -> NDArray[np.float64]:
        _, delivered, level = stage(seed=seed, direction=direction, **cfg).decide(seq, t)
        return np.concatenate([delivered.astype(np.float64), level])

    base = pattern(1, TO_SLAVE)
    assert np.array_equal(base, pattern(1, TO_SLAVE))
    assert not np.array_equal(base, pattern(2, TO_SLAVE))
    assert not np.array_equal(base, pattern(1, TO_MASTER))


def test_gilbert_elliott_chain_restarts_when_seq_goes_backwards() -> None:
    """A restarted sender (seq back to 0) restarts the chain: the relay then decides as a fresh stage."""
    cfg: dict[str, Any] = {"model": "gilbert-elliott", "p_gb": 0.05, "p_bg": 0.3}
    seq, t = packets(2000)
    live = stage(seed=9, **cfg)
    live.decide(seq, t)
    again = live.decide(seq, t)[2]
    assert np.array_equal(again, stage(seed=9, **cfg).decide(seq, t)[2])


def test_gilbert_elliott_skipped_seqs_advance_the_chain() -> None:
    """Decisions depend on seq, not on which packets the relay happened to see: skipping seqs (packets
    lost before the relay) gives the same decision for the ones it does see."""
    cfg: dict[str, Any] = {"model": "gilbert-elliott", "p_gb": 0.05, "p_bg": 0.3, "loss_good": 0.1, "loss_bad": 0.9}
    seq, t = packets(4000)
    full = stage(seed=4, **cfg).decide(seq, t)[2]
    keep = np.sort(np.random.default_rng(0).choice(seq.size, 1500, replace=False))
    live = stage(seed=4, **cfg)
    seen = np.concatenate([live.decide(seq[k : k + 1], t[k : k + 1])[2] for k in keep])
    assert np.array_equal(seen, full[keep])


def test_gilbert_elliott_chain_at_once_is_the_step_by_step_chain() -> None:
    """The vectorised chain (``ge_chain``) equals stepping bad_j = (u ≥ p_bg) if bad else (u < p_gb)
    one draw at a time, for any start state and both orders of p_gb and p_bg; and a stage deciding one
    long run at once decides exactly what it decides packet by packet."""
    from teleop.shared.core.loss import ge_chain

    rng = np.random.default_rng(3)
    for p_gb, p_bg, bad0 in ((0.05, 0.3, False), (0.3, 0.05, True), (0.5, 0.5, False), (0.9, 0.8, True)):
        u = rng.random(5000)
        ref, bad = [], bad0
        for x in u:
            bad = bool(x >= p_bg) if bad else bool(x < p_gb)
            ref.append(bad)
        assert ge_chain(u, bad0, p_gb, p_bg).tolist() == ref, (p_gb, p_bg, bad0)
    cfg: dict[str, Any] = {"model": "gilbert-elliott", "p_gb": 0.05, "p_bg": 0.3, "loss_good": 0.1, "loss_bad": 0.9}
    seq = np.arange(0, 20000, 3)
    whole = stage(**cfg, seed=4).decide(seq, seq * 1e-3)
    one = stage(**cfg, seed=4)
    singles = [one.decide(np.array([k]), np.array([k * 1e-3])) for k in seq.tolist()]
    for i, part in enumerate(whole):
        assert np.array_equal(part, np.concatenate([sg[i] for sg in singles]))


def test_pulse_windows_are_equal_on_the_tick_grid() -> None:
    """α/T = 0.02 of T = 10 s at 1 kHz: every window is exactly 200 ticks, whatever the phase, and L
    averages 1 − α/T over whole periods (floating mod once made some windows 201 ticks)."""
    k = np.arange(0, 60_000)
    for phase in (0.0, 2.0, 3.7):
        lost = loss_form("pulse", k / 1000, 10.0, 0.02, phase_s=phase) == 0.0
        edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
        full = np.diff(edges)[::2][1:-1] if phase else np.diff(edges)[::2]  # partial windows at the ends
        assert set(full.tolist()) == {200}, (phase, full)
    assert loss_form("pulse", k[:40_000] / 1000, 10.0, 0.02).mean() == pytest.approx(0.98, abs=1e-12)
