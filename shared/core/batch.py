"""Batch simulation: many scenarios that differ only in numbers, optionally on all cores, reduced to
the metrics of a sweep point.

:func:`simulate_many` takes scenarios of the same length, rate and robot model (b, λ, K, masses, loss
rate, period, delay, environment, operator, seeds may all differ). Python prepares the channel's
per-packet decisions (:func:`teleop.shared.core.sim.channel_trace`) and the operator's force once for
each distinct setting (the periodic forms' τ once per period and phase); then, per scenario, three
compiled calls: the simulator's own kernel (:func:`teleop.shared.core.sim.loop_kernel`, with the
argument types :func:`teleop.shared.core.sim.simulate` passes, so the same compiled version and the
same bits), its ledger, and the reduction to the numbers ``teleop sweep`` keeps
(``teleop/analysis/sweep.py:point_metrics``): :func:`teleop.shared.core.summary.summarize_sim` and the
window, settling and force metrics. The reductions repeat numpy's (its pairwise summation included),
so each number equals the one computed from :func:`teleop.shared.core.sim.simulate`'s arrays
(``tests/test_sim_kernels.py``). The per-tick arrays live only in work buffers, one set per worker,
reused from scenario to scenario. ``parallel`` runs the channel's decisions, then the workers (each
takes the next scenario until none is left), on threads: the compiled calls release the GIL, and so
do numpy's loops. Nothing compiles for the batch beyond the metrics: the kernels are the simulator's."""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core import kernels, robots
from teleop.shared.core.config import Scenario
from teleop.shared.core.forces import OperatorForce
from teleop.shared.core.jit import njit, njit_inline
from teleop.shared.core.link import arrival_ticks
from teleop.shared.core.loss import PERIODIC_FORMS, TO_MASTER, TO_SLAVE, form_of_tau, periodic_tau
from teleop.shared.core.sim import (
    ChannelTrace,
    _book,
    _ledgers,
    _ring_size,
    channel_trace,
    loop_kernel,
    same_both_ways,
    watchdog_ticks,
)  # fmt: skip
from teleop.shared.core.step import ENV_FREE, environment_params
from teleop.shared.core.summary import Summary

__all__ = ["PointResult", "simulate_many"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]

# Columns of the compiled call's result, one row per scenario.
_COLUMNS = (
    "rms_error", "max_error", "final_error", "energy_min", "energy_final", "generated", "delivered", "dropped",
    "lost", "diverged_t", "input_end_s", "settled_rms_error", "settled_max_error", "settling_time_s",
    "force_rms_error", "force_max_error", "contact_fraction",
)  # fmt: skip
_N_COLUMNS = len(_COLUMNS)


@dataclass(frozen=True)
class PointResult:
    """One scenario of :func:`simulate_many`: its summary (what ``teleop sim`` prints) and the
    sweep's further metrics (``docs/sweep.md``)."""

    summary: Summary
    input_end_s: float
    settled_rms_error: float
    settled_max_error: float
    settling_time_s: float
    force_rms_error: float
    force_max_error: float
    contact_fraction: float


# ---------------------------------------------------------------- numpy's reductions, compiled


@njit_inline
def _pairwise_block(a: F64, lo: int, n: int) -> float:
    """numpy's ``pairwise_sum`` of a[lo : lo + n] for n ≤ 128: sequential below 8, else 8
    accumulators and then the remainder."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit
def _pairwise(a: F64, lo: int, n: int) -> float:
    """Σ a[lo : lo + n] as numpy adds a contiguous float64 array (``pairwise_sum`` in its
    loops_utils: blocks up to 128 elements, above that the sum of two halves, the first a multiple of
    8 long). Its recursion is run on an explicit stack (numba's cache cannot hold a recursive
    function)."""
    if n <= 128:
        return _pairwise_block(a, lo, n)
    st_lo = np.empty(64, dtype=np.int64)
    st_n = np.empty(64, dtype=np.int64)
    st_state = np.empty(64, dtype=np.int64)  # 0: start, 1: left half summed, 2: both
    st_left = np.empty(64)
    st_lo[0], st_n[0], st_state[0] = lo, n, 0
    sp = 1
    val = 0.0
    while sp > 0:
        top = sp - 1
        m = st_n[top]
        if m <= 128 or st_state[top] == 2:
            val = _pairwise_block(a, st_lo[top], m) if m <= 128 else st_left[top] + val
            sp -= 1
            if sp > 0:  # hand the value to the parent
                parent = sp - 1
                if st_state[parent] == 0:
                    st_left[parent] = val
                    st_state[parent] = 1
                else:
                    st_state[parent] = 2
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if st_state[top] == 0:  # the left half first
            st_lo[sp], st_n[sp], st_state[sp] = st_lo[top], n2, 0
        else:  # then the right half
            st_lo[sp], st_n[sp], st_state[sp] = st_lo[top] + n2, m - n2, 0
        sp += 1
    return val


@njit_inline
def _np_sum(a: F64, lo: int, n: int) -> float:
    """``np.sum(a[lo : lo + n])`` (the identity, then the pairwise sum)."""
    return 0.0 + _pairwise(a, lo, n)


# ---------------------------------------------------------------- one scenario's metrics


# The running state of _metrics_tick: first non-finite error, last non-finite error, first tick
# outside the live bounds, max error (all, from i_win, from i_set; NaN aside), NaN seen (all, from
# i_win), min energy, contact ticks, max contact force error.
MetricsState = tuple[int, int, int, float, float, float, bool, bool, float, int, float]
_METRICS_START: MetricsState = (-1, -1, -1, -math.inf, -math.inf, -math.inf, False, False, math.nan, 0, 0.0)


@njit_inline
def _windows(dt: float, f_h: F64, settle_after_s: float) -> tuple[float, int, int]:
    """(t_in, i_win, i_set): ``input_end_s`` (the tick after the last one whose F_h differs from the
    final F_h), the first tick of ``window_error`` (t ≥ t_in + settle_after_s) and of
    ``settling_time_s`` (t ≥ t_in, searchsorted left); n for none. They depend on F_h alone, so they
    are known before the pass over the ticks."""
    n = f_h.shape[0]
    last_changed = -1
    for j in range(n - 1, -1, -1):
        for i in range(f_h.shape[1]):
            if f_h[j, i] != f_h[n - 1, i]:
                last_changed = j
                break
        if last_changed >= 0:
            break
    t_in = 0.0 if last_changed < 0 else min(last_changed + 1, n - 1) * dt
    t_from = t_in + settle_after_s
    i_win = n
    if math.isfinite(t_from):
        for j in range(n):
            if j * dt >= t_from:
                i_win = j
                break
    i_set = n
    for j in range(n):
        if j * dt >= t_in:
            i_set = j
            break
    return t_in, i_win, i_set


@njit_inline
def _metrics_tick(
    j: int, e: float, outside: bool, contact: bool, d_c: float, energy: float, i_win: int, i_set: int,
    st: MetricsState,
) -> MetricsState:  # fmt: skip
    """Tick j of the metrics pass, on scalars: the error |q_m − q_s| ``e``, whether a joint is
    outside the live bounds, whether the tick counts as contact (F_e ≠ 0 with an environment) and
    its |F_h − F_e| ``d_c``, the ledger's energy. The maxima and the minimum follow ``ndarray.max`` /
    ``min``: NaN if any element is NaN, else the extreme value (ties keep the first, which no
    comparison here can tell apart)."""
    diverged_j, last_bad, outside_j, mx, mx_win, mx_set, nan_all, nan_win, e_min, n_c, d_max = st
    if not math.isfinite(e):
        last_bad = j
        if diverged_j < 0:
            diverged_j = j
    if e != e:  # (a NaN from t_in on leaves no settling time: last_bad)
        nan_all = True
        if j >= i_win:
            nan_win = True
    else:
        if e > mx:
            mx = e
        if j >= i_win and e > mx_win:
            mx_win = e
        if j >= i_set and e > mx_set:
            mx_set = e
    if j == 0 or (not math.isnan(e_min) and (energy < e_min or math.isnan(energy))):
        e_min = energy
    if outside_j < 0 and outside:
        outside_j = j
    if contact:
        if n_c == 0 or (not math.isnan(d_max) and (d_c > d_max or math.isnan(d_c))):
            d_max = d_c  # NaN-propagating, as ndarray.max
        n_c += 1
    return diverged_j, last_bad, outside_j, mx, mx_win, mx_set, nan_all, nan_win, e_min, n_c, d_max


@njit
def _metrics_finish(
    dt: float, t_in: float, i_win: int, i_set: int, band: float, err: F64, work: F64, work_c: F64, n: int,
    energy: float, generated: float, delivered: int, dropped: int, lost: int, st: MetricsState, out: F64,
) -> None:  # fmt: skip
    """The numbers of ``_COLUMNS`` into ``out`` after the pass (``err``, ``work`` = err², ``work_c``:
    the contact ticks' |F_h − F_e|², as the pass wrote them; the ledger's totals at the last tick):
    numpy's pairwise sums, the settling search."""
    diverged_j, last_bad, outside_j, mx, mx_win, mx_set, nan_all, nan_win, e_min, n_c, d_max = st
    nan = math.nan
    out[0] = math.sqrt(_np_sum(work, 0, n) / n)
    out[1] = nan if nan_all else mx
    out[2] = err[n - 1]
    out[3] = e_min
    out[4] = energy
    out[5] = generated
    out[6], out[7], out[8] = delivered, dropped, lost
    diverged_t = diverged_j * dt if diverged_j >= 0 else -1.0
    if outside_j >= 0:
        t_out = outside_j * dt
        if diverged_t < 0 or t_out < diverged_t:
            diverged_t = t_out
    out[9] = diverged_t
    out[10] = t_in
    if i_win < n:
        out[11] = math.sqrt(_np_sum(work, i_win, n - i_win) / (n - i_win))
        out[12] = nan if nan_win else mx_win
    else:
        out[11], out[12] = nan, nan
    settle = nan
    if i_set < n and last_bad < i_set:  # every error from t_in on is finite
        limit = band * mx_set
        last = -1
        for j in range(n - 1, i_set - 1, -1):
            if err[j] > limit:
                last = j - i_set
                break
        if last < 0:
            settle = 0.0
        elif last != n - i_set - 1:
            settle = (i_set + last + 1) * dt - t_in
    out[13] = settle
    out[14], out[15], out[16] = nan, nan, 0.0
    if n_c > 0:
        out[14] = math.sqrt(_np_sum(work_c, 0, n_c) / n_c)
        out[15] = d_max
        out[16] = n_c / n


@njit
def _metrics(
    dt: float, q_m: F64, qd_m: F64, q_s: F64, qd_s: F64, f_h: F64, f_e: F64, energy: F64, generated: F64,
    delivered: I64, dropped: I64, lost: I64, q_max: float, qd_max: float, settle_after_s: float, band: float,
    contact_env: bool, err: F64, work: F64, work_c: F64, out: F64,
) -> None:  # fmt: skip
    """The numbers of ``_COLUMNS`` for one run's arrays, into ``out`` (``err``, ``work``, ``work_c``:
    scratch of the run's length). The formulas of teleop/shared/core/summary.py (summarize,
    summarize_sim) and of the metrics in teleop/analysis/sweep.py, in their order of operations: one
    pass over the ticks (:func:`_metrics_tick`), then :func:`_metrics_finish`."""
    n = q_m.shape[0]
    nj = q_m.shape[1]
    t_in, i_win, i_set = _windows(dt, f_h, settle_after_s)
    st = _METRICS_START
    for j in range(n):
        d = q_m[j, 0] - q_s[j, 0]
        sq = d * d
        for i in range(1, nj):
            d = q_m[j, i] - q_s[j, i]
            sq += d * d
        e = math.sqrt(sq)  # |q_m − q_s| as np.linalg.norm(axis=-1)
        err[j] = e
        work[j] = e * e
        outside = False
        for i in range(nj):
            if not (abs(q_m[j, i]) <= q_max) or not (abs(qd_m[j, i]) <= qd_max):
                outside = True
            if not (abs(q_s[j, i]) <= q_max) or not (abs(qd_s[j, i]) <= qd_max):
                outside = True
        contact = False
        d_c = 0.0
        if contact_env:  # force tracking over the contact ticks (F_e ≠ 0)
            for i in range(f_e.shape[1]):
                if f_e[j, i] != 0.0:
                    contact = True
            if contact:
                dd = f_h[j, 0] - f_e[j, 0]
                sq = dd * dd
                for i in range(1, f_e.shape[1]):
                    dd = f_h[j, i] - f_e[j, i]
                    sq += dd * dd
                d_c = math.sqrt(sq)
                work_c[st[9]] = d_c * d_c
        st = _metrics_tick(j, e, outside, contact, d_c, energy[j], i_win, i_set, st)
    _metrics_finish(
        dt, t_in, i_win, i_set, band, err, work, work_c, n, energy[n - 1], generated[n - 1], delivered[n - 1],
        dropped[n - 1], lost[n - 1], st, out,
    )  # fmt: skip


# ---------------------------------------------------------------- mass: one compiled loop


@njit
def _run_mass(
    pm: F64, ps: F64, lam: float, b: float, k_m: float, k_s: float, dt: float, f_h: F64, env_kind: int,
    env_p: F64, added_mass: float, factor_ms: F64, new_s: I64, arr_ms: I64, del_ms: B8, factor_sm: F64, new_m: I64,
    arr_sm: I64, del_sm: B8, hold: bool, grace: int, watchdog: int, xs: F64, ks: I64, u_m: F64, v_s: F64,
    q_max: float, qd_max: float, settle_after_s: float, band: float, contact_env: bool, err: F64, work: F64,
    work_c: F64, out: F64,
) -> None:  # fmt: skip
    """One ``mass`` scenario in one loop over the ticks: the simulator's tick
    (:func:`teleop.shared.core.kernels.mass_tick`, the one :func:`teleop.shared.core.kernels.loop_mass`
    runs), the channel ledger of ``teleop.shared.core.sim._ledgers`` written out for one joint (its
    operations in its order; the port energy, which no metric reads, left out) and
    :func:`_metrics_tick`; then :func:`_metrics_finish`. The ledger and the metrics fill the cycles
    the tick's chain of dependent operations leaves idle: this loop takes about the kernel's time
    alone, against kernel + ledger + metrics run one after the other. Only the waves (read back by
    later ticks) and the metrics' scratch are kept per tick; ``tests/test_sim_kernels.py`` checks
    every number against :func:`teleop.shared.core.sim.simulate`'s arrays."""
    n = f_h.shape[0]
    par = kernels.mass_par(pm, ps, lam, b, k_m, k_s, dt, env_kind, env_p, added_mass, hold, grace, watchdog)
    state = kernels.mass_state(xs, ks)
    t_in, i_win, i_set = _windows(dt, f_h, settle_after_s)
    st = _METRICS_START
    h = 0.5 * dt
    r_ms, r_sm = _ring_size(arr_ms, del_ms), _ring_size(arr_sm, del_sm)
    out_ms, gen_ms, out_sm, gen_sm = np.zeros(r_ms), np.zeros(r_ms), np.zeros(r_sm), np.zeros(r_sm)
    del_n_ms, del_n_sm = np.zeros(r_ms, dtype=np.int64), np.zeros(r_sm, dtype=np.int64)
    e = g = 0.0
    n_del = n_drop = n_lost = 0
    for j in range(n):
        state, row = kernels.mass_tick(j, par, state, f_h, factor_ms, new_s, factor_sm, new_m, u_m, v_s)
        qm, qdm, _r_m, _tau_m, um, _v_m, _seq_m, qs, qds, _r_s, _tau_s, vs, _u_s, _seq_s, fe, _st_m, _st_s = row
        u_m[j, 0], v_s[j, 0] = um, vs
        # The ledger: _ledgers with _wave_energy_row of one joint (h · (scale · w)²).
        x = 1.0 * um
        e_u = h * (x * x)
        x = 1.0 * vs
        e_v = h * (x * x)
        if del_ms[j] and arr_ms[j] - 1 < n:
            at, gen = _book(arr_ms[j], n, r_ms, factor_ms[j], e_u)
            x = factor_ms[j] * um
            out_ms[at] += h * (x * x)
            gen_ms[at] += gen
            del_n_ms[at] += 1
        if del_sm[j] and arr_sm[j] - 1 < n:
            at, gen = _book(arr_sm[j], n, r_sm, factor_sm[j], e_v)
            x = factor_sm[j] * vs
            out_sm[at] += h * (x * x)
            gen_sm[at] += gen
            del_n_sm[at] += 1
        a, c = j & (r_ms - 1), j & (r_sm - 1)
        de = e_u + e_v - out_ms[a] - out_sm[c]
        dg = gen_ms[a] + gen_sm[c]
        if j == 0:
            e, g = de, dg
        else:
            e, g = e + de, g + dg
        n_del += del_n_ms[a] + del_n_sm[c]
        n_drop += (not del_ms[j]) + (not del_sm[j])
        n_lost += ((not del_ms[j]) or factor_ms[j] == 0.0) + ((not del_sm[j]) or factor_sm[j] == 0.0)
        out_ms[a] = gen_ms[a] = out_sm[c] = gen_sm[c] = 0.0
        del_n_ms[a] = del_n_sm[c] = 0
        # The metrics: _metrics for one joint.
        d = qm - qs
        err_j = math.sqrt(d * d)
        err[j] = err_j
        work[j] = err_j * err_j
        outside = not (abs(qm) <= q_max) or not (abs(qdm) <= qd_max) or not (abs(qs) <= q_max)
        outside = outside or not (abs(qds) <= qd_max)
        contact = contact_env and fe != 0.0
        d_c = 0.0
        if contact:
            d = f_h[j, 0] - fe
            d_c = math.sqrt(d * d)
            work_c[st[9]] = d_c * d_c
        st = _metrics_tick(j, err_j, outside, contact, d_c, e, i_win, i_set, st)
    _metrics_finish(dt, t_in, i_win, i_set, band, err, work, work_c, n, e, g, n_del, n_drop, n_lost, st, out)


# ---------------------------------------------------------------- one worker


@dataclass
class _Inputs:
    """What every scenario of a batch reads: one row (or index) per scenario, and the distinct
    operator forces and channel traces those rows point at."""

    kernel: Callable[..., None]
    dt: float
    pm: F64
    ps: F64
    ctrl: F64
    env_kind: I64
    env_p: F64
    added: F64
    hold: B8
    grace: I64
    watchdog: I64
    x0: F64
    bounds: F64
    contact: B8
    settle_after_s: float
    band: float
    f_h: list[F64]
    fh_of: list[int]
    traces: list[ChannelTrace]
    ms_of: list[int]
    sm_of: list[int]
    out: F64


def _run_worker(p: _Inputs, take: Callable[[], int]) -> None:
    """Scenarios ``take()`` gives, one after the other until it gives one past the last, through one
    set of work buffers: the kernel
    :func:`teleop.shared.core.sim.simulate` calls (with the very argument types it passes, so the one
    compiled and cached version runs), the ledger and the metrics. Each of the three compiled calls
    releases the GIL, so workers on threads run in parallel (and one whose core is busy with
    something else takes fewer scenarios)."""
    n = p.f_h[0].shape[0]
    nj = p.x0.shape[2]
    m = p.f_h[0].shape[1]
    q_m, qd_m, r_m, tau_m, u_m, v_m, q_s, qd_s, r_s, tau_s, v_s, u_s = (np.empty((n, nj)) for _ in range(12))
    seq_m, seq_s = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    f_e = np.empty((n, m))
    st_m, st_s = np.empty(n), np.empty(n)
    energy, generated, ports = np.empty(n), np.empty(n), np.empty(n)
    delivered, dropped, lost = (np.empty(n, dtype=np.int64) for _ in range(3))
    err, work, work_c = np.empty(n), np.empty(n), np.empty(n)
    xs = np.empty((6, nj))
    ks = np.empty(4, dtype=np.int64)
    n_s = p.x0.shape[0]
    while (i := take()) < n_s:
        xs[:, :] = p.x0[i]
        ks[:] = (-1, -1, 0, 0)
        ms, sm = p.traces[p.ms_of[i]], p.traces[p.sm_of[i]]
        fh = p.f_h[p.fh_of[i]]
        c = p.ctrl[i]
        if p.kernel is kernels.loop_mass:
            _run_mass(
                p.pm[i], p.ps[i], float(c[0]), float(c[1]), float(c[2]), float(c[3]), p.dt, fh, int(p.env_kind[i]),
                p.env_p[i], float(p.added[i]), ms.factor, ms.new_at, ms.arrive, ms.delivered, sm.factor, sm.new_at,
                sm.arrive, sm.delivered, bool(p.hold[i]), int(p.grace[i]), int(p.watchdog[i]), xs, ks, u_m, v_s,
                float(p.bounds[i, 0]), float(p.bounds[i, 1]), p.settle_after_s, p.band, bool(p.contact[i]), err, work,
                work_c, p.out[i],
            )  # fmt: skip
            continue
        p.kernel(
            p.pm[i], p.ps[i], float(c[0]), float(c[1]), float(c[2]), float(c[3]), p.dt, fh, int(p.env_kind[i]),
            p.env_p[i], float(p.added[i]), ms.factor, ms.new_at, sm.factor, sm.new_at, bool(p.hold[i]),
            int(p.grace[i]), int(p.watchdog[i]), 0, n, xs, ks,
            q_m, qd_m, r_m, tau_m, u_m, v_m, seq_m, q_s, qd_s, r_s, tau_s, v_s, u_s, seq_s, f_e, st_m, st_s,
        )  # fmt: skip
        _ledgers(
            p.dt, u_m, v_s, u_s, v_m, ms.factor, ms.arrive, ms.delivered, sm.factor, sm.arrive, sm.delivered,
            energy, generated, ports, delivered, dropped, lost,
        )  # fmt: skip
        _metrics(
            p.dt, q_m, qd_m, q_s, qd_s, fh, f_e, energy, generated, delivered, dropped, lost,
            float(p.bounds[i, 0]), float(p.bounds[i, 1]), p.settle_after_s, p.band, bool(p.contact[i]), err, work,
            work_c, p.out[i],
        )  # fmt: skip


# ---------------------------------------------------------------- the Python side


def _unique(keys: list[object]) -> tuple[list[int], list[int]]:
    """(index of each key's first occurrence among the distinct keys, the position of each key in
    that list)."""
    first: dict[object, int] = {}
    order: list[int] = []
    of = []
    for i, k in enumerate(keys):
        if k not in first:
            first[k] = len(order)
            order.append(i)
        of.append(first[k])
    return order, of


def simulate_many(
    scenarios: Sequence[Scenario],
    parallel: bool = False,
    live_rules: bool = False,
    settle_after_s: float = 5.0,
    settle_band: float = 0.05,
    threads: int | None = None,
) -> list[PointResult]:
    """Run ``scenarios`` (equal run length, rate and robot model) and reduce each to its
    :class:`PointResult`; ``parallel``: the scenarios on ``threads`` threads (default: one
    per core). ``live_rules`` as in
    :func:`teleop.shared.core.sim.simulate`; ``settle_after_s`` and ``settle_band`` as in
    ``teleop sweep`` (``docs/sweep.md``). The numbers equal those computed from
    :func:`teleop.shared.core.sim.simulate`'s arrays. A scenario set that differs in length, rate or
    model is a :class:`ValueError`."""
    if not scenarios:
        return []
    s0 = scenarios[0]
    shape = (s0.run.n_ticks, s0.run.dt_s, s0.master.robot.model, s0.slave.robot.model)
    for k, s in enumerate(scenarios):
        if (s.run.n_ticks, s.run.dt_s, s.master.robot.model, s.slave.robot.model) != shape:
            raise ValueError(
                f"simulate_many: scenario {k} has {s.run.n_ticks} ticks at {s.run.rate_hz:g} Hz with "
                f"{s.master.robot.model}/{s.slave.robot.model}; scenario 0 has {shape[0]} at {s0.run.rate_hz:g} Hz "
                f"with {shape[2]}/{shape[3]}: a batch needs them equal"
            )
    workers = max(1, min(threads or os.cpu_count() or 1, len(scenarios))) if parallel else 1
    with ThreadPoolExecutor(workers, thread_name_prefix="simulate_many") if workers > 1 else nullcontext() as pool:
        return _simulate_many(scenarios, pool, workers, live_rules, settle_after_s, settle_band)


def _simulate_many(
    scenarios: Sequence[Scenario],
    pool: ThreadPoolExecutor | None,
    workers: int,
    live_rules: bool,
    settle_after_s: float,
    settle_band: float,
) -> list[PointResult]:
    """:func:`simulate_many` with ``workers`` workers on ``pool`` (None: one, here)."""
    s0 = scenarios[0]
    n, dt = s0.run.n_ticks, s0.run.dt_s
    n_s = len(scenarios)
    t: F64 = np.arange(n, dtype=np.float64) * dt

    # The operator's force and the channel's decisions, once per distinct setting.
    fh_order, fh_of = _unique([(s.operator, s.base_dir) for s in scenarios])
    f_h = [np.ascontiguousarray(OperatorForce(scenarios[i].operator, scenarios[i].base_dir)(t)) for i in fh_order]

    def channel_key(s: Scenario, direction: int) -> object:
        return (s.channel, s.run.seed, s.run.rate_hz, n, direction if not same_both_ways(s) else -1)

    def trace(i: int) -> ChannelTrace:
        return _trace(scenarios[i // 2], (TO_SLAVE, TO_MASTER)[i % 2], grid)

    grid = _Grid.of(scenarios, t)
    keys = [channel_key(s, d) for s in scenarios for d in (TO_SLAVE, TO_MASTER)]
    tr_order, tr_of = _unique(keys)
    # numpy's loops release the GIL too: the channel's decisions are made on the threads as well.
    traces = list(pool.map(trace, tr_order) if pool is not None else map(trace, tr_order))

    envs = [environment_params(s.environment) for s in scenarios]
    env_p = np.zeros((n_s, max(len(p) for _, p in envs)))
    for i, (_, p) in enumerate(envs):
        env_p[i, : len(p)] = p
    x0 = np.zeros((n_s, 6, len(s0.master.q0)))
    for i, s in enumerate(scenarios):
        x0[i, 0], x0[i, 1], x0[i, 2], x0[i, 3] = s.master.q0, s.master.qd0, s.slave.q0, s.slave.qd0
    pm = np.stack([robots.params(s.master.robot) for s in scenarios])
    ps = np.stack([robots.params(s.slave.robot) for s in scenarios])
    out = np.empty((n_s, _N_COLUMNS))
    inputs = _Inputs(
        kernel=loop_kernel(pm[0], ps[0]),
        dt=dt,
        pm=pm,
        ps=ps,
        ctrl=np.array([(s.control.lam, s.control.b, s.control.k_m, s.control.k_s) for s in scenarios]),
        env_kind=np.array([k for k, _ in envs], dtype=np.int64),
        env_p=env_p,
        added=np.array([s.environment.mass if s.environment.kind == "msd" else 0.0 for s in scenarios]),
        hold=np.array([s.channel.on_missing == "hold" for s in scenarios]),
        grace=np.array([s.live.grace_ticks if live_rules else 0 for s in scenarios], dtype=np.int64),
        watchdog=np.array([watchdog_ticks(s) if live_rules else 0 for s in scenarios], dtype=np.int64),
        x0=x0,
        bounds=np.array([(s.live.q_max, s.live.qd_max) for s in scenarios]),
        contact=np.array([envs[i][0] != ENV_FREE for i in range(n_s)]),
        settle_after_s=float(settle_after_s),
        band=float(settle_band),
        f_h=f_h,
        fh_of=fh_of,
        traces=traces,
        ms_of=tr_of[0::2],
        sm_of=tr_of[1::2],
        out=out,
    )
    # The next scenario's index: next() on a count is atomic under the GIL.
    take = itertools.count().__next__
    if pool is None:
        _run_worker(inputs, take)
    else:
        for f in [pool.submit(_run_worker, inputs, take) for _ in range(workers)]:
            f.result()
    return [_point(s, out[i], n, dt) for i, s in enumerate(scenarios)]


@dataclass(frozen=True)
class _Grid:
    """What the channel traces of a batch share (read-only): the ticks and their times, τ of the
    periodic forms per period and phase (the rate, the form, the seed and the delay do not change it),
    and, per delay in ticks, the timing of a link that delivers every packet after that delay."""

    seq: I64
    t: F64
    taus: dict[tuple[float, float], F64]
    links: dict[int, tuple[I64, I64]]  # d: (arrive, new_at)
    every: B8  # every packet delivered
    ones: F64  # L = 1 for every packet

    @staticmethod
    def of(scenarios: Sequence[Scenario], t: F64) -> _Grid:
        n = t.shape[0]
        seq = np.arange(n, dtype=np.int64)
        periodic = {key for key in map(_tau_key, scenarios) if key is not None}
        links = {}
        for d in {_delay_ticks(s) for s in scenarios if same_both_ways(s)}:
            # Packet k arrives at k + d; the packet new at tick j is j − d (what
            # teleop.shared.core.link.new_packet_per_tick finds for such a link).
            links[d] = (seq + d, np.where(seq >= d, seq - d, -1))
        taus = {key: periodic_tau(t, *key) for key in periodic}
        return _Grid(seq=seq, t=t, taus=taus, links=links, every=np.ones(n, dtype=bool), ones=np.ones(n))

    def tau(self, s: Scenario) -> F64 | None:
        key = _tau_key(s)
        return None if key is None else self.taus[key]


def _tau_key(s: Scenario) -> tuple[float, float] | None:
    loss = s.channel.loss
    return (loss.period_s, loss.phase_s) if loss.model in PERIODIC_FORMS else None


def _delay_ticks(s: Scenario) -> int:
    """The ticks from a packet's making to its arrival on a link without jitter (packet 0's)."""
    return int(arrival_ticks(s.channel, s.run.seed, TO_SLAVE, np.zeros(1, dtype=np.int64), s.run.rate_hz)[0])


def _trace(s: Scenario, direction: int, grid: _Grid) -> ChannelTrace:
    """:func:`teleop.shared.core.sim.channel_trace`. Where both directions decide alike
    (:func:`teleop.shared.core.sim.same_both_ways`: L scales every packet, no draw, the same constant
    delay) the decisions are :meth:`teleop.shared.core.loss.LossStage.decide`'s for ``scale``
    (factor = level = L, every packet delivered) with the timing of ``grid``: one array of this
    scenario's own."""
    if not same_both_ways(s):
        return channel_trace(s, direction, grid.tau(s))
    loss = s.channel.loss
    tau = grid.tau(s)
    level = grid.ones if tau is None else form_of_tau(loss.model, tau, loss.period_s, loss.rate, loss.terms)
    arrive, new_at = grid.links[_delay_ticks(s)]
    return ChannelTrace(factor=level, level=level, delivered=grid.every, arrive=arrive, new_at=new_at)


def _point(s: Scenario, row: F64, n: int, dt: float) -> PointResult:
    """A row of the compiled call as the summary and metrics :func:`simulate_many` returns."""
    v = dict(zip(_COLUMNS, row.tolist(), strict=True))
    delivered, dropped, lost = int(v["delivered"]), int(v["dropped"]), int(v["lost"])
    total = delivered + dropped
    summary = Summary(
        duration_s=float((n - 1) * dt - 0.0) if n else 0.0,
        ticks=n,
        rms_error=v["rms_error"],
        max_error=v["max_error"],
        final_error=v["final_error"],
        energy_min=v["energy_min"],
        energy_final=v["energy_final"],
        generated=v["generated"],
        delivered=delivered,
        dropped=dropped,
        drop_fraction=dropped / total if total else 0.0,
        lost=lost,
        lost_fraction=lost / total if total else 0.0,
        diverged_t=v["diverged_t"],
    )
    return PointResult(
        summary=summary,
        input_end_s=v["input_end_s"],
        settled_rms_error=v["settled_rms_error"],
        settled_max_error=v["settled_max_error"],
        settling_time_s=v["settling_time_s"],
        force_rms_error=v["force_rms_error"],
        force_max_error=v["force_max_error"],
        contact_fraction=v["contact_fraction"],
    )
