"""The offline simulator: master, channel and slave in lockstep, calling the same step functions as
the live processes (:func:`teleop.shared.core.step.site_tick`, :func:`teleop.shared.core.step.receive`,
:class:`teleop.shared.core.loss.LossStage`, :mod:`teleop.shared.core.link`).

Timing (docs/design.md §6): tick k is at rig time t = k·dt. At each tick both sites read the newest packet
that has arrived (made at tick ≤ k − 1), compute τ and their outgoing wave, then integrate over dt.
A packet made at tick k arrives for tick k + d. The channel decisions depend only on (seed, seq, t), so
they are made for all packets up front; the closed loop runs compiled, in slices of ticks that write
into arrays allocated here (between slices a stop request is seen; no compiled call hands arrays back,
which is where numba runs Python code that a KeyboardInterrupt breaks, crashing the process).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core import kernels, robots
from teleop.shared.core.config import PERIODIC_FORMS, Scenario
from teleop.shared.core.energy import generated_energy, wave_energy
from teleop.shared.core.forces import OperatorForce
from teleop.shared.core.jit import JIT_ENABLED, njit, njit_inline
from teleop.shared.core.link import arrival_ticks, fifo, new_packet_per_tick
from teleop.shared.core.loss import TO_MASTER, TO_SLAVE, LossStage
from teleop.shared.core.step import ENV_FREE, environment_params, receive, site_tick, slave_env_force, stored_energy

__all__ = ["ChannelTrace", "Interrupted", "SimResult", "simulate", "simulate_reference"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# Ticks per call of the compiled loop: a stop request is seen within one slice (well under a second
# at the simulator's speed), and a signal handler never runs while numba hands back arrays.
LOOP_SLICE_TICKS = 1 << 14


class Interrupted(Exception):
    """A run ended by its ``stop`` request: ``t_s`` of ``duration_s`` of rig time were done (the
    simulation, or the log being written: ``what``)."""

    def __init__(self, t_s: float, duration_s: float, what: str = "simulation") -> None:
        super().__init__(f"{what} interrupted at t = {t_s:.6g} s of {duration_s:g} s")
        self.t_s = t_s
        self.duration_s = duration_s
        self.what = what


@dataclass
class ChannelTrace:
    """One direction of the channel, per packet (index = seq = the tick it was made)."""

    factor: F64  # L applied (scale) or 1 (drop)
    level: F64  # L(t) or the stochastic state, for stats
    delivered: NDArray[np.bool_]
    arrive: I64  # tick from which the receiver can use it
    new_at: I64  # per receiver tick: seq that is new at that tick, or −1


@dataclass
class SimResult:
    scenario: Scenario
    t: F64
    q_m: F64
    qd_m: F64
    r_m: F64
    tau_m: F64
    u_m: F64
    v_m: F64  # what the master used
    rx_seq_m: I64
    f_h: F64
    q_s: F64
    qd_s: F64
    r_s: F64
    tau_s: F64
    v_s: F64
    u_s: F64  # what the slave used
    rx_seq_s: I64
    f_e: F64
    x_m: F64
    x_s: F64
    stored_m: F64
    stored_s: F64
    to_slave: ChannelTrace
    to_master: ChannelTrace
    energy: F64  # channel ledger E_ch at each tick
    generated: F64
    energy_ports: F64  # what the robots' ports put in minus what they got, incl. on_missing
    delivered: I64  # cumulative, both directions
    dropped: I64
    lost: I64  # cumulative: dropped + delivered with L = 0 (both directions)
    wall_s: float = 0.0
    live_rules: bool = False  # the receivers used the live sites' grace and watchdog (simulate())
    extra: dict[str, Any] = field(default_factory=dict)


@njit
def _loop(
    pm: F64,
    ps: F64,
    lam: float,
    b: float,
    k_m: float,
    k_s: float,
    dt: float,
    f_h: F64,
    env_kind: int,
    env_p: F64,
    added_mass: float,
    factor_ms: F64,
    new_s: I64,
    factor_sm: F64,
    new_m: I64,
    hold: bool,
    grace: int,
    watchdog: int,
    lo: int,
    hi: int,
    xs: F64,
    ks: I64,
    q_m: F64,
    qd_m: F64,
    r_m: F64,
    tau_m: F64,
    u_m: F64,
    v_m: F64,
    seq_m: I64,
    q_s: F64,
    qd_s: F64,
    r_s: F64,
    tau_s: F64,
    v_s: F64,
    u_s: F64,
    seq_s: I64,
    f_e: F64,
    st_m: F64,
    st_s: F64,
) -> None:
    """Ticks [lo, hi) of the closed loop, written into the per-tick arrays (rows lo..hi − 1): the
    generic reference, for any n, built from the functions the live sites call. :func:`simulate` runs
    the specialised kernels of :mod:`teleop.shared.core.kernels` instead, which give the same bits. The
    receivers read packets made at earlier ticks from ``u_m`` and ``v_s``. The state carried from one
    call to the next: ``xs`` = (q_m, q̇_m, q_s, q̇_s, held wave at the master, at the slave), ``ks`` =
    (held seq at the master, at the slave, ticks since a new packet at the master, at the slave)."""
    n = xs.shape[1]
    qm, qdm, qs, qds = xs[0].copy(), xs[1].copy(), xs[2].copy(), xs[3].copy()
    held_m, held_s = xs[4].copy(), xs[5].copy()
    held_seq_m, held_seq_s = ks[0], ks[1]
    since_m, since_s = ks[2], ks[3]
    no_force = np.zeros(f_h.shape[1])  # the slave's held task force: none (its environment is in site_tick)
    for j in range(lo, hi):
        # Master receives v_m = L·v_s of the packet that is new at this tick (if any).
        k = new_m[j]
        if k >= 0:
            since_m = 0
            w_new = factor_sm[k] * v_s[k]
        else:
            since_m += 1
            w_new = held_m
        used_m, w_m = receive(k >= 0, k, w_new, held_seq_m, held_m, since_m, grace, hold)
        if k >= 0:
            held_seq_m, held_m = k, w_new
        if watchdog > 0 and since_m >= watchdog:  # the live watchdog: peer gone, zero wave, forget
            used_m, w_m, held_seq_m = -1, np.zeros(n), -1
        # Slave receives u_s = L·u_m.
        k = new_s[j]
        if k >= 0:
            since_s = 0
            w_new = factor_ms[k] * u_m[k]
        else:
            since_s += 1
            w_new = held_s
        used_s, w_s = receive(k >= 0, k, w_new, held_seq_s, held_s, since_s, grace, hold)
        if k >= 0:
            held_seq_s, held_s = k, w_new
        if watchdog > 0 and since_s >= watchdog:
            used_s, w_s, held_seq_s = -1, np.zeros(n), -1

        tau, wave, r, qm_n, qdm_n = site_tick(pm, qm, qdm, w_m, f_h[j], 0.0, lam, b, k_m, True, dt, ENV_FREE, env_p)
        # One statement per array: packing arrays into tuples costs refcount traffic in compiled code.
        q_m[j] = qm
        qd_m[j] = qdm
        r_m[j] = r
        tau_m[j] = tau
        u_m[j] = wave
        v_m[j] = w_m
        seq_m[j] = used_m
        st_m[j] = stored_energy(pm, qm, r)
        tau, wave, r, qs_n, qds_n = site_tick(
            ps, qs, qds, w_s, no_force, added_mass, lam, b, k_s, False, dt, env_kind, env_p
        )  # F_e inside the integration; logged: its value at the tick's start, under this tick's τ
        fe = slave_env_force(env_kind, env_p, ps, qs, qds, tau, added_mass)
        q_s[j] = qs
        qd_s[j] = qds
        r_s[j] = r
        tau_s[j] = tau
        v_s[j] = wave
        u_s[j] = w_s
        seq_s[j] = used_s
        st_s[j] = stored_energy(ps, qs, r)
        f_e[j] = fe
        qm = qm_n
        qdm = qdm_n
        qs = qs_n
        qds = qds_n
    xs[0] = qm
    xs[1] = qdm
    xs[2] = qs
    xs[3] = qds
    xs[4] = held_m
    xs[5] = held_s
    ks[0] = held_seq_m
    ks[1] = held_seq_s
    ks[2] = since_m
    ks[3] = since_s


def channel_trace(s: Scenario, direction: int, tau: F64 | None = None) -> ChannelTrace:
    """All of one direction's per-packet decisions for the run (the live relay makes the same ones);
    ``tau`` as in :meth:`teleop.shared.core.loss.LossStage.decide`."""
    n_ticks = s.run.n_ticks
    seq = np.arange(n_ticks, dtype=np.int64)
    t = seq * s.run.dt_s
    stage = LossStage(s.channel.loss, s.run.seed, direction)
    factor, delivered, level = stage.decide(seq, t, tau)
    arrive = arrival_ticks(s.channel, s.run.seed, direction, seq, s.run.rate_hz)
    if not s.channel.reorder:
        arrive = fifo(arrive, delivered)
    new_at = new_packet_per_tick(seq, arrive, delivered, n_ticks)
    return ChannelTrace(factor=factor, level=level, delivered=delivered, arrive=arrive, new_at=new_at)


def same_both_ways(s: Scenario) -> bool:
    """Whether both directions of the channel make the same decisions for every packet: no draw is
    involved (no loss or a periodic form, applied by scaling) and no jitter (the delay is the same
    constant). One :func:`channel_trace` then serves both."""
    ch = s.channel
    return ch.loss.apply == "scale" and ch.loss.model in ("none", *PERIODIC_FORMS) and ch.jitter_s == 0.0


def watchdog_ticks(s: Scenario) -> int:
    """The live watchdog in ticks: the peer is gone at the tick that has seen no new packet for this
    many ticks (the live site measures ``watchdog_ms`` from the newest packet's arrival, about one
    tick before the tick that uses it)."""
    return max(1, round(s.live.watchdog_ms * s.run.rate_hz / 1000.0))


def _ledger(n_ticks: int, dt: float, sent: F64, tr: ChannelTrace) -> tuple[F64, F64, F64, I64, I64, I64]:
    """Per-tick increments of one direction: energy in, energy out, generated, delivered, dropped, lost.

    In at the tick a packet is made; out at its release tick (arrive − 1, as the live relay does).
    *lost*: the packet's wave did not arrive — dropped, or delivered scaled by L = 0 (``scale`` mode
    delivers those, as zero waves, so they are not *dropped*); counted at the tick it was made."""
    e_in = wave_energy(sent, dt)
    released = tr.delivered & (tr.arrive - 1 < n_ticks)
    at = np.clip(tr.arrive - 1, 0, n_ticks - 1)
    w_out = tr.factor[:, None] * sent
    e_out = _binsum(at[released], wave_energy(w_out, dt)[released], n_ticks)
    gen = _binsum(at[released], generated_energy(sent, tr.factor, dt)[released], n_ticks)
    n_del: I64 = np.bincount(at[released], minlength=n_ticks).astype(np.int64)
    n_drop: I64 = (~tr.delivered).astype(np.int64)
    n_lost: I64 = (~tr.delivered | (tr.factor == 0.0)).astype(np.int64)
    return e_in, e_out, gen, n_del, n_drop, n_lost


@njit_inline
def _wave_energy_row(w: F64, k: int, scale: float, h: float) -> float:
    """h · |scale · w[k]|² (:func:`teleop.shared.core.energy.wave_energy` of one packet, the sum over
    the joints in numpy's order)."""
    x = scale * w[k, 0]
    acc = x * x
    for i in range(1, w.shape[1]):
        x = scale * w[k, i]
        acc += x * x
    return h * acc


@njit_inline
def _book(arrive: int, n_ticks: int, ring: int, factor: float, e_in: float) -> tuple[int, float]:
    """Where a released packet is booked — its release tick arrive − 1 (as :func:`_ledger` does), as
    a bin of a ring of ``ring`` — and what its factor generated: max(0, L² − 1)·e_in, NaN-propagating
    like np.maximum. It is 0·e_in (NaN for an infinite e_in) where L² ≤ 1: adding +0.0 changes no
    bin, all are ≥ +0.0. Scalars in and out: an inlined helper that takes the arrays is
    reference-counted per tick (10× the work)."""
    at = min(max(arrive - 1, 0), n_ticks - 1) & (ring - 1)
    gl = factor * factor - 1.0
    if gl > 0.0 or math.isnan(gl):
        return at, gl * e_in
    return at, 0.0 * e_in


@njit
def _ring_size(arrive: I64, delivered: NDArray[np.bool_]) -> int:
    """The length of the rings of :func:`_ledgers`: a power of two (indexed by a mask) above the most
    ticks between a released packet's making and its release (a packet books at a tick ≥ its own)."""
    n_ticks = arrive.shape[0]
    most = 0
    for k in range(n_ticks):
        if delivered[k] and arrive[k] - 1 < n_ticks:
            most = max(most, min(max(arrive[k] - 1, 0), n_ticks - 1) - k)
    size = 1
    while size <= most:
        size *= 2
    return size


@njit
def _ledgers(
    dt: float, u_m: F64, v_s: F64, u_s: F64, v_m: F64, f_ms: F64, arr_ms: I64, del_ms: NDArray[np.bool_],
    f_sm: F64, arr_sm: I64, del_sm: NDArray[np.bool_], energy: F64, generated: F64, ports: F64, delivered: I64,
    dropped: I64, lost: I64,
) -> None:  # fmt: skip
    """The channel ledger and the port energy of :func:`simulate`, compiled: the same sums as
    :func:`_ledger` and the cumulative sums after it, in the same order (so the same bits), in one
    pass over the ticks. Writes the per-tick running totals into the last six arrays.

    A packet is booked at its release tick, never before the tick it was made, so at tick j every
    packet released at j has been booked once packet j is: the per-tick bins are rings just longer than
    the channel's largest delay, not arrays of the run's length (whose fresh pages cost more than the
    ledger itself)."""
    n = u_m.shape[0]
    h = 0.5 * dt
    r_ms, r_sm = _ring_size(arr_ms, del_ms), _ring_size(arr_sm, del_sm)
    out_ms, gen_ms, out_sm, gen_sm = np.zeros(r_ms), np.zeros(r_ms), np.zeros(r_sm), np.zeros(r_sm)
    del_n_ms, del_n_sm = np.zeros(r_ms, dtype=np.int64), np.zeros(r_sm, dtype=np.int64)
    e = g = w = 0.0
    n_del = n_drop = n_lost = 0
    for j in range(n):
        e_u, e_v = _wave_energy_row(u_m, j, 1.0, h), _wave_energy_row(v_s, j, 1.0, h)  # packet j's energy in
        # Book packet j of each direction at its release tick: its energy out, what its factor
        # generated, one delivery.
        if del_ms[j] and arr_ms[j] - 1 < n:
            at, gen = _book(arr_ms[j], n, r_ms, f_ms[j], e_u)
            out_ms[at] += _wave_energy_row(u_m, j, f_ms[j], h)
            gen_ms[at] += gen
            del_n_ms[at] += 1
        if del_sm[j] and arr_sm[j] - 1 < n:
            at, gen = _book(arr_sm[j], n, r_sm, f_sm[j], e_v)
            out_sm[at] += _wave_energy_row(v_s, j, f_sm[j], h)
            gen_sm[at] += gen
            del_n_sm[at] += 1
        a, b = j & (r_ms - 1), j & (r_sm - 1)
        de = e_u + e_v - out_ms[a] - out_sm[b]
        dg = gen_ms[a] + gen_sm[b]
        dw = e_u + e_v - _wave_energy_row(u_s, j, 1.0, h) - _wave_energy_row(v_m, j, 1.0, h)
        if j == 0:  # numpy's cumsum starts from the first term, not from 0.0 + it
            e, g, w = de, dg, dw
        else:
            e, g, w = e + de, g + dg, w + dw
        energy[j], generated[j], ports[j] = e, g, w
        n_del += del_n_ms[a] + del_n_sm[b]
        n_drop += (not del_ms[j]) + (not del_sm[j])
        n_lost += ((not del_ms[j]) or f_ms[j] == 0.0) + ((not del_sm[j]) or f_sm[j] == 0.0)
        delivered[j], dropped[j], lost[j] = n_del, n_drop, n_lost
        out_ms[a] = gen_ms[a] = out_sm[b] = gen_sm[b] = 0.0  # the bins of tick j are done: reuse them
        del_n_ms[a] = del_n_sm[b] = 0


def _binsum(index: I64, weights: F64, n: int) -> F64:
    """Σ of ``weights`` per tick ``index`` (length n)."""
    out: F64 = np.zeros(n)
    np.add.at(out, index, weights)
    return out


def loop_kernel(pm: F64, ps: F64, reference: bool = False) -> Callable[..., None]:
    """The compiled closed loop for these robots: :func:`teleop.shared.core.kernels.loop_mass` or
    :func:`teleop.shared.core.kernels.loop_2r` (looked up at call time, so a benchmark can wrap them),
    or the generic :func:`_loop` (``reference``, another model, or uncompiled: under
    ``TELEOP_NO_JIT=1`` the kernels gain nothing, and debugging and coverage see the functions the live
    sites call). All take the same arguments."""
    reference = reference or not JIT_ENABLED
    if not reference and pm[0] == ps[0] == robots.MASS:
        return kernels.loop_mass
    if not reference and pm[0] == ps[0] == robots.PLANAR2R:
        return kernels.loop_2r
    return _loop


def simulate_reference(s: Scenario, live_rules: bool = False, operator_force: F64 | None = None) -> SimResult:
    """:func:`simulate` through the generic loop :func:`_loop` (the functions the live sites call) in
    place of the specialised kernels: the reference the kernels are checked against, bit for bit."""
    return _simulate(s, live_rules, None, None, operator_force, reference=True)


def simulate(
    s: Scenario,
    live_rules: bool = False,
    stop: Callable[[], bool] | None = None,
    progress: Callable[[int], None] | None = None,
    operator_force: F64 | None = None,
) -> SimResult:
    """Run a scenario offline; returns every signal of every tick.

    ``live_rules``: the receivers follow the live sites' rules instead of the lockstep ones — the last
    packet is kept for ``live.grace_ticks`` ticks before ``on_missing`` applies, and after
    ``live.watchdog_ms`` without a new packet the peer is gone: zero wave, the held packet forgotten,
    until packets return (:class:`teleop.shared.runtime.live_site.Receiver`). It matters where packets stay away
    for longer than the grace (``drop`` windows, with ``hold`` above all); with the lockstep rules a
    site holds a wave through a whole window that the rig's watchdog cuts off after 50 ms.

    ``stop``: polled between the steps and between slices of ``LOOP_SLICE_TICKS`` ticks of the
    compiled loop; when it returns True the run ends with :class:`Interrupted`. The slices change
    nothing in the result. ``progress``: called at the same points with the ticks done so far.

    ``operator_force``: F_h of every tick, (n_ticks, m), in place of the scenario's ``[operator]``
    (``teleop replay`` drives the master with the force a recorded run applied); used as given.

    The closed loop runs in the kernel :func:`loop_kernel` picks (the specialised one of the model);
    :func:`simulate_reference` runs the generic one, with the same results."""
    return _simulate(s, live_rules, stop, progress, operator_force, reference=False)


def _simulate(
    s: Scenario,
    live_rules: bool,
    stop: Callable[[], bool] | None,
    progress: Callable[[int], None] | None,
    operator_force: F64 | None,
    reference: bool,
) -> SimResult:
    """:func:`simulate`, through the generic loop and numpy's ledger if ``reference`` (and always when
    uncompiled, see :func:`loop_kernel`)."""
    wall0 = time.perf_counter()
    reference = reference or not JIT_ENABLED
    dt = s.run.dt_s
    n_ticks = s.run.n_ticks

    def check(done: int) -> None:
        if progress is not None:
            progress(done)
        if stop is not None and stop():
            raise Interrupted(done * dt, s.run.duration_s)

    t: F64 = np.arange(n_ticks, dtype=np.float64) * dt
    pm, ps = robots.params(s.master.robot), robots.params(s.slave.robot)
    if operator_force is None:
        f_h = OperatorForce(s.operator, s.base_dir)(t)
    else:
        f_h = np.asarray(operator_force, dtype=np.float64)
        if f_h.shape != (n_ticks, len(s.operator.amplitude)):
            raise ValueError(
                f"operator_force: shape {f_h.shape}, the run needs ({n_ticks}, {len(s.operator.amplitude)})"
            )
    check(0)
    env_kind, env_p = environment_params(s.environment)
    added = s.environment.mass if s.environment.kind == "msd" else 0.0
    if not reference and same_both_ways(s):
        ms = sm = channel_trace(s, TO_SLAVE)  # one trace for both directions: nothing writes it
    else:
        ms = channel_trace(s, TO_SLAVE)
        sm = channel_trace(s, TO_MASTER)
    check(0)
    c = s.control
    n, m = len(s.master.q0), f_h.shape[1]
    q_m, qd_m, r_m, tau_m, u_m, v_m, q_s, qd_s, r_s, tau_s, v_s, u_s = (np.empty((n_ticks, n)) for _ in range(12))
    seq_m, seq_s = np.empty(n_ticks, dtype=np.int64), np.empty(n_ticks, dtype=np.int64)
    f_e = np.empty((n_ticks, m))
    st_m, st_s = np.empty(n_ticks), np.empty(n_ticks)
    xs = np.zeros((6, n))  # the loop's state between slices (see _loop)
    xs[0], xs[1], xs[2], xs[3] = s.master.q0, s.master.qd0, s.slave.q0, s.slave.qd0
    ks = np.array([-1, -1, 0, 0], dtype=np.int64)
    f_h_c = np.ascontiguousarray(f_h)
    hold = s.channel.on_missing == "hold"
    grace = s.live.grace_ticks if live_rules else 0
    watchdog = watchdog_ticks(s) if live_rules else 0
    loop = loop_kernel(pm, ps, reference)
    for lo in range(0, n_ticks, LOOP_SLICE_TICKS):
        hi = min(lo + LOOP_SLICE_TICKS, n_ticks)
        loop(
            pm, ps, c.lam, c.b, c.k_m, c.k_s, dt, f_h_c, env_kind, env_p, added,
            ms.factor, ms.new_at, sm.factor, sm.new_at, hold, grace, watchdog, lo, hi, xs, ks,
            q_m, qd_m, r_m, tau_m, u_m, v_m, seq_m, q_s, qd_s, r_s, tau_s, v_s, u_s, seq_s, f_e, st_m, st_s,
        )  # fmt: skip
        check(hi)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged run: NaN, said by its summary
        if reference:
            a = _ledger(n_ticks, dt, u_m, ms)
            b_ = _ledger(n_ticks, dt, v_s, sm)
            energy = np.cumsum(a[0] + b_[0] - a[1] - b_[1])
            generated = np.cumsum(a[2] + b_[2])
            ports = np.cumsum(wave_energy(u_m, dt) + wave_energy(v_s, dt) - wave_energy(u_s, dt) - wave_energy(v_m, dt))
            delivered, dropped, lost = np.cumsum(a[3] + b_[3]), np.cumsum(a[4] + b_[4]), np.cumsum(a[5] + b_[5])
        else:
            energy, generated, ports = np.empty(n_ticks), np.empty(n_ticks), np.empty(n_ticks)
            delivered, dropped, lost = (np.empty(n_ticks, dtype=np.int64) for _ in range(3))
            _ledgers(
                dt, u_m, v_s, u_s, v_m, ms.factor, ms.arrive, ms.delivered, sm.factor, sm.arrive, sm.delivered,
                energy, generated, ports, delivered, dropped, lost,
            )  # fmt: skip
        x_m = _task(pm, q_m, lambda: check(n_ticks))
        x_s = _task(ps, q_s, lambda: check(n_ticks))
    return SimResult(
        scenario=s,
        t=t,
        q_m=q_m,
        qd_m=qd_m,
        r_m=r_m,
        tau_m=tau_m,
        u_m=u_m,
        v_m=v_m,
        rx_seq_m=seq_m,
        f_h=f_h,
        q_s=q_s,
        qd_s=qd_s,
        r_s=r_s,
        tau_s=tau_s,
        v_s=v_s,
        u_s=u_s,
        rx_seq_s=seq_s,
        f_e=f_e,
        x_m=x_m,
        x_s=x_s,
        stored_m=st_m,
        stored_s=st_s,
        to_slave=ms,
        to_master=sm,
        energy=energy,
        generated=generated,
        energy_ports=ports,
        delivered=delivered,
        dropped=dropped,
        lost=lost,
        wall_s=time.perf_counter() - wall0,
        live_rules=live_rules,
    )


def _task(p: F64, q: F64, check: Callable[[], None]) -> F64:
    """Task-space position x(q) at every tick (:func:`teleop.shared.core.robots.forward`), in slices of
    ``LOOP_SLICE_TICKS`` ticks with ``check()`` after each."""
    if p[0] == robots.MASS:
        return q.copy()
    x = np.empty((q.shape[0], 2))
    for lo in range(0, q.shape[0], LOOP_SLICE_TICKS):
        hi = min(lo + LOOP_SLICE_TICKS, q.shape[0])
        _forward_rows(p, q, x, lo, hi)
        check()
    return x


@njit
def _forward_rows(p: F64, q: F64, x: F64, lo: int, hi: int) -> None:
    # Compiled: one call per slice instead of one call from Python per tick (≈ 5 µs each).
    for j in range(lo, hi):
        x[j] = robots.forward(p, q[j])
