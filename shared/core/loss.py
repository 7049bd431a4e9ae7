"""The loss model (docs/design.md §2): L(t) in its four periodic forms, stochastic loss, and the per-packet
decision of the loss stage shared by the offline simulator and the live relay.

Periodic forms, with τ = (t − phase) mod T, ω₀ = 2π/T, a = α/T (the loss rate) and N terms:

- ``pulse``:   L = 0 for τ < α, else 1 (the loss itself);
- ``paper``:   eq. [2] verbatim, Σₙ aₙ cos nω₀τ + bₙ sin nω₀τ with aₙ = −sin(2πna)/(πn),
               bₙ = (cos(2πna) − (−1)ⁿ)/(πn) and no constant term (mean 0: passes nothing on average);
- ``fourier``: the true N-term series of ``pulse``,
               (1 − a) + Σₙ aₙ cos nω₀τ − (1 − cos 2πna)/(πn) sin nω₀τ (overshoots 1: Gibbs);
- ``fejer``:   ``fourier`` with Fejér weights (1 − n/(N + 1)); stays in [0, 1], so the channel is passive.

The channel's outputs are u_s = L u_m and v_m = L v_s [10] (``apply = "scale"``), or, with
``apply = "drop"``, the packet is delivered unchanged with probability clip(L, 0, 1).
Stochastic models give each packet L ∈ {0, 1}: ``bernoulli`` (loss probability p) and
``gilbert-elliott`` (a two-state Markov chain over packets: good → bad with p_gb, bad → good with
p_bg, loss probability loss_good / loss_bad in each state).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop.shared.core.config import PERIODIC_FORMS, LossCfg
from teleop.shared.core.rng import STREAM_DROP, STREAM_GE_LOSS, STREAM_GE_TRANSITION, uniform

__all__ = ["PERIODIC_FORMS", "TO_MASTER", "TO_SLAVE", "LossStage", "form_of_tau", "loss_form", "periodic_tau"]

TO_SLAVE = 0
TO_MASTER = 1
_CHUNK_CELLS = 1 << 18  # rows × terms evaluated at once in loss_form (a few MB)
F64 = NDArray[np.float64]


def loss_form(form: str, t: ArrayLike, period_s: float, rate: float, terms: int = 20, phase_s: float = 0.0) -> F64:
    """L(t) for one of the periodic forms (module docstring); vectorised over t."""
    return form_of_tau(form, periodic_tau(t, period_s, phase_s), period_s, rate, terms)


def periodic_tau(t: ArrayLike, period_s: float, phase_s: float = 0.0) -> F64:
    """τ = (t − phase) mod T, the argument of every periodic form."""
    tau: F64 = np.mod(np.asarray(t, dtype=np.float64) - phase_s, period_s)
    return tau


def form_of_tau(form: str, tau: F64, period_s: float, rate: float, terms: int = 20) -> F64:
    """L as a function of τ = :func:`periodic_tau` (what :func:`loss_form` evaluates): scenarios that
    differ only in the rate or the form share their τ."""
    if form == "pulse":
        # The window is [0, α): on a tick grid, mod() of t = k·dt lands a hair below α at some window
        # ends (10.2 mod 10 = 0.19999…), which made some windows one tick longer than others.
        return np.where(tau < rate * period_s - 1e-9 * period_s, 0.0, 1.0)
    n = np.arange(1, terms + 1, dtype=np.float64)
    arg = 2.0 * np.pi * n * rate
    a_n = -np.sin(arg) / (np.pi * n)
    if form == "paper":
        b_n = (np.cos(arg) - (-1.0) ** n) / (np.pi * n)
        dc = 0.0
    elif form in ("fourier", "fejer"):
        b_n = -(1.0 - np.cos(arg)) / (np.pi * n)
        dc = 1.0 - rate
        if form == "fejer":
            w = 1.0 - n / (terms + 1.0)
            a_n, b_n = a_n * w, b_n * w
    else:
        raise ValueError(f"unknown loss form {form!r}")
    # Row-wise sums, not a matrix product: BLAS rounds differently for one row than for many, and the
    # live relay (one packet per call) must get the same L as the simulator (all packets at once).
    # In chunks of rows (each row's sum is the same however many rows there are): a whole run times
    # `terms` at once was gigabytes (40 s at 1 kHz with 10 000 terms: 9.6 GB).
    w = tau * (2.0 * np.pi / period_s)
    flat = np.atleast_1d(w).reshape(-1)
    out = np.empty(flat.shape[0])
    step = max(1, _CHUNK_CELLS // terms)
    for i in range(0, flat.shape[0], step):
        phase = np.multiply.outer(flat[i : i + step], n)
        out[i : i + step] = dc + np.sum(np.cos(phase) * a_n, axis=-1) + np.sum(np.sin(phase) * b_n, axis=-1)
    res: F64 = out.reshape(np.shape(w))
    return res


GE_RESTART_GAP = 1_000_000  # a jump of more seqs than this restarts the chain (a new sender)


def ge_chain(u: F64, bad0: bool, p_gb: float, p_bg: float) -> NDArray[np.bool_]:
    """The Gilbert–Elliott states after each transition draw u_1..u_n from state ``bad0``:
    bad_j = (u_j ≥ p_bg) if bad_{j−1} else (u_j < p_gb), without a Python loop. Each draw either sets
    the state whatever it was (bad if p_bg ≤ u < p_gb, good if p_gb ≤ u < p_bg), toggles it (u below
    both) or keeps it (u at or above both); so bad_j is the value of the last setting draw up to j (or
    bad0), flipped once per toggle since."""
    to_bad = u < p_gb  # what a good state does
    stay_bad = u >= p_bg  # what a bad state does
    sets = to_bad == stay_bad  # both go the same way: the draw sets the state
    toggles = to_bad & ~stay_bad
    idx = np.arange(u.shape[0])
    last_set = np.maximum.accumulate(np.where(sets, idx, -1))
    n_toggles = np.cumsum(toggles)
    had_set = last_set >= 0
    at = np.maximum(last_set, 0)
    base = np.where(had_set, to_bad[at], bad0)
    since: NDArray[np.int64] = n_toggles - np.where(had_set, n_toggles[at], 0)
    out: NDArray[np.bool_] = base ^ (since % 2 == 1)
    return out


class LossStage:
    """The loss stage of one direction of the channel: per packet, the factor L applied and whether
    the packet is delivered.

    Decisions depend only on (config, seed, direction, seq, t) — through counter-based draws — so the
    simulator (all packets at once) and the live relay (one packet at a time) agree packet for
    packet. Only ``gilbert-elliott`` carries state: its chain is advanced through every seq in order
    (a seq that goes backwards, e.g. a restarted sender, restarts the chain).
    """

    def __init__(self, cfg: LossCfg, seed: int, direction: int) -> None:
        self.cfg = cfg
        self.seed = seed
        self.direction = direction
        self._ge_seq = -1
        self._ge_bad = False

    @property
    def stateful(self) -> bool:
        """Whether a decision moves the stage (the Gilbert–Elliott chain); the other models are pure."""
        return self.cfg.model == "gilbert-elliott"

    def decide(self, seq: ArrayLike, t: ArrayLike, tau: F64 | None = None) -> tuple[F64, NDArray[np.bool_], F64]:
        """(factor applied, delivered, level L) for packets ``seq`` made at rig times ``t``
        (ascending seq). ``level`` is L(t), or 0/1 for the stochastic models. ``tau``: the periodic
        forms' :func:`periodic_tau` of ``t`` if it is at hand."""
        c = self.cfg
        s = np.atleast_1d(np.asarray(seq, dtype=np.int64))
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if c.model == "none":
            level = np.ones(s.shape[0])
        elif c.model in PERIODIC_FORMS:
            if tau is None:
                tau = periodic_tau(tt, c.period_s, c.phase_s)
            level = form_of_tau(c.model, tau, c.period_s, c.rate, c.terms)
        elif c.model == "bernoulli":
            level = np.where(uniform(self.seed, self.direction, STREAM_GE_LOSS, s) < c.p, 0.0, 1.0)
        elif c.model == "gilbert-elliott":
            level = self._gilbert_elliott(s)
        else:
            raise ValueError(f"unknown loss model {c.model!r}")
        if c.apply == "scale":
            return level, np.ones(s.shape[0], dtype=bool), level
        p_deliver = np.clip(level, 0.0, 1.0)
        delivered = uniform(self.seed, self.direction, STREAM_DROP, s) < p_deliver
        # Exact 0/1 levels need no draw; this keeps pulse+drop deterministic whatever the seed.
        delivered = np.where(p_deliver >= 1.0, True, np.where(p_deliver <= 0.0, False, delivered))
        return np.ones(s.shape[0]), delivered, level

    def _gilbert_elliott(self, s: NDArray[np.int64]) -> F64:
        """Step the chain through every seq (good → bad w.p. p_gb, bad → good w.p. p_bg), then lose
        the packet with the state's probability."""
        c = self.cfg
        u_loss = uniform(self.seed, self.direction, STREAM_GE_LOSS, s)
        steps = np.diff(s)
        if s.size and 0 < s[0] - self._ge_seq <= GE_RESTART_GAP and np.all((steps > 0) & (steps <= GE_RESTART_GAP)):
            # One ascending run (the simulator's whole run, a relay's block): the chain at once.
            lo = self._ge_seq + 1
            u_tr = uniform(self.seed, self.direction, STREAM_GE_TRANSITION, np.arange(lo, int(s[-1]) + 1))
            chain = ge_chain(u_tr, self._ge_bad, c.p_gb, c.p_bg)
            bad_at = chain[s - lo]
            self._ge_seq, self._ge_bad = int(s[-1]), bool(chain[-1])
            return np.where(u_loss < np.where(bad_at, c.loss_bad, c.loss_good), 0.0, 1.0)
        out = np.empty(s.shape[0])
        # Anything else (seqs that go back or jump far: restarts), one packet at a time.
        lo = self._ge_seq + 1 if s.size and s[0] > self._ge_seq else int(s.min(initial=0))
        u_tr = uniform(self.seed, self.direction, STREAM_GE_TRANSITION, np.arange(lo, int(s.max(initial=0)) + 1))
        for i, k in enumerate(s.tolist()):
            if k <= self._ge_seq or k - self._ge_seq > GE_RESTART_GAP:
                self._ge_seq, self._ge_bad = k - 1, False  # a restarted sender restarts the chain
            bad = self._ge_bad
            for j in range(self._ge_seq + 1, k + 1):
                u = (
                    u_tr[j - lo]
                    if 0 <= j - lo < u_tr.shape[0]
                    else uniform(self.seed, self.direction, STREAM_GE_TRANSITION, j)[0]
                )
                bad = (u >= c.p_bg) if bad else (u < c.p_gb)
            self._ge_seq, self._ge_bad = k, bad
            out[i] = 0.0 if u_loss[i] < (c.loss_bad if bad else c.loss_good) else 1.0
        return out
