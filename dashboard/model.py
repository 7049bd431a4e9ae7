"""The dashboard's pure part: what it computes from the bus, with no zenoh, viser or clock imports.

- :class:`RigInfo`: the geometry and gains the drawing and the ghost need (from a scenario, or guessed
  from the epoch's ``n_joints`` when no scenario is known).
- :class:`ImpliedMaster`: the ghost, i.e. the master position implied by the waves the slave received.
- :class:`Trace`: a fixed-size rolling buffer of chart samples (the scrolling window).
- :class:`Percentile`: a rolling window of one number (late_us, rx_age_us) for p50/p99.
- :func:`loss_level`: how lossy the channel was over one frame, from channel/stats deltas and L.

The ghost (docs/design.md §1, K_m = b). The master sends u_m = √(b/2) r_m, so a slave that receives u_s
would reconstruct the master's passive output as r_m* = √(2/b) u_s. Since r = q̇ + λq, integrating
q̇* = r* − λ q* recovers the position that r_m* implies. Over an interval with r* held constant the
exact step is q* ← r*/λ + (q* − r*/λ) e^{−λ Δt} (q* ← q* + r* Δt when λ = 0). Without loss or delay,
q* follows the same equation as q_m with the same input, so it is q_m itself; with delay it is q_m
shifted by the delay; under loss (u_s = L u_m) it falls short of q_m, which is exactly the slave's
mistaken picture of the master. With λ > 0 the equation forgets its initial value at rate λ, so a
dashboard that joins a running rig converges to the right ghost within a few 1/λ seconds. For
K_m ≠ b the received wave also carries the reflected v_m and this is only an approximation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core import robots
from teleop.shared.core.config import OperatorCfg, Scenario

__all__ = [
    "ImpliedMaster",
    "Percentile",
    "RigInfo",
    "Trace",
    "loss_level",
    "slave_received_wave",
]

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class RigInfo:
    """What the dashboard needs to draw a rig. ``model`` is ``mass`` or ``planar2r``; lengths in m."""

    model: str = "mass"
    n_joints: int = 1
    l1: float = 1.0
    l2: float = 1.0
    b: float = 1.2
    lam: float = 1.0
    rate_hz: float = 1000.0
    on_missing: str = "zero"
    env_kind: str = "free"
    env_position: tuple[float, ...] = (0.0,)
    env_stiffness: float = 0.0
    env_damping: float = 0.0
    q0_m: tuple[float, ...] = (0.0,)
    q0_s: tuple[float, ...] = (0.0,)
    k_s: float = 1.2
    # teleop.shared.core.robots.params of the slave's robot; known only from a scenario (then the ghost's input
    # comes from slave/state, see :func:`slave_received_wave`)
    p_slave: tuple[float, ...] | None = None
    source: str = "default"
    # the scenario's [operator] limits, for the page's input ranges (the master enforces its own)
    limits: OperatorCfg | None = None

    @property
    def n_task(self) -> int:
        return 1 if self.model == "mass" else 2

    @staticmethod
    def from_scenario(s: Scenario, source: str = "scenario") -> RigInfo:
        r = s.master.robot
        return RigInfo(
            model=r.model,
            n_joints=r.n_joints,
            l1=r.l1,
            l2=r.l2,
            b=s.control.b,
            lam=s.control.lam,
            rate_hz=s.run.rate_hz,
            on_missing=s.channel.on_missing,
            env_kind=s.environment.kind,
            env_position=s.environment.position,
            env_stiffness=s.environment.stiffness,
            env_damping=s.environment.damping,
            q0_m=s.master.q0,
            q0_s=s.slave.q0,
            k_s=s.control.k_s,
            p_slave=tuple(float(x) for x in robots.params(s.slave.robot)),
            source=source,
            limits=s.operator,
        )

    @staticmethod
    def guess(n_joints: int, rate_hz: float = 1000.0) -> RigInfo:
        """Defaults for a rig whose scenario is unknown: 1 joint is ``mass``, 2 is ``planar2r``."""
        if n_joints == 2:
            return RigInfo(
                model="planar2r",
                n_joints=2,
                rate_hz=rate_hz,
                env_position=(0.0, 0.0),
                q0_m=(0.0, 0.0),
                q0_s=(0.0, 0.0),
                source="guessed from n_joints",
            )
        return RigInfo(rate_hz=rate_hz, source="guessed from n_joints")

    def elbow_and_tip(self, q: Vec) -> tuple[tuple[float, float], tuple[float, float]]:
        """planar2r forward kinematics (docs/design.md §4): elbow and end effector in the arm's plane."""
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
        elbow = (self.l1 * c1, self.l1 * s1)
        return elbow, (elbow[0] + self.l2 * c12, elbow[1] + self.l2 * s12)


def slave_received_wave(
    info: RigInfo, q: list[float], qd: list[float], r: list[float], tau: list[float]
) -> list[float]:
    """The wave u_s the slave used at a tick, recovered from its published state (docs/design.md §1).

    The slave's torque is τ = −λMq̇ − λCq + g + τ̄_s (``teleop.shared.core.robots.feedback_torque`` is the first
    part) with τ̄_s = F_sd = K_s (r_sd − r_s), and its coupling solves r_sd = (√(2b) u_s + K_s r_s)/(K_s + b).
    So F_sd = τ − feedback_torque(q, q̇), r_sd = r_s + F_sd/K_s and u_s = ((K_s + b) r_sd − K_s r_s)/√(2b):
    exactly the wave the slave acted on, after its grace period and ``on_missing`` policy, for any K_s.
    This lets the dashboard follow the ghost from ``slave/state`` alone instead of also taking every
    ``channel/to_slave`` packet.
    """
    assert info.p_slave is not None
    fb = robots.feedback_torque(np.asarray(info.p_slave), np.asarray(q), np.asarray(qd), info.lam)
    k, b = info.k_s, info.b
    s2b = math.sqrt(2.0 * b)
    out = []
    for i in range(len(q)):
        r_sd = r[i] + (tau[i] - float(fb[i])) / k
        out.append(((k + b) * r_sd - k * r[i]) / s2b)
    return out


class ImpliedMaster:
    """The ghost: q* with q̇* = r* − λ q*, r* = √(2/b) u_s, integrated over the packets the slave got.

    ``feed`` takes every delivered ``channel/to_slave`` packet in order. A gap between packets (seq
    jumps: dropped in ``drop`` mode, or lost on the way to the dashboard) is filled the way the
    slave's ``on_missing`` policy fills it: ``zero`` uses r* = 0 after one tick, ``hold`` keeps the
    last r*. Plain floats, not numpy: it runs once per packet (1 kHz) on one or two joints.
    """

    def __init__(self, info: RigInfo) -> None:
        self.b = info.b
        self.lam = info.lam
        self.dt_s = 1.0 / info.rate_hz
        self.hold = info.on_missing == "hold"
        self.scale = math.sqrt(2.0 / info.b)
        self._q = [0.0] * info.n_joints
        self._r = [0.0] * info.n_joints
        self.t: float | None = None  # rig time of the last packet fed
        self.ready = False  # has a starting position
        self._decay_dt = math.exp(-self.lam * self.dt_s)

    def reset(self, q: Vec | tuple[float, ...] | list[float]) -> None:
        """Start again from ``q`` (the master's position when the dashboard first sees it)."""
        self._q = [float(x) for x in q]
        self._r = [0.0] * len(self._q)
        self.t = None
        self.ready = True

    @property
    def q(self) -> Vec:
        return np.array(self._q)

    @property
    def started(self) -> bool:
        return self.ready

    def _advance(self, r: list[float], dt: float) -> None:
        if dt <= 0.0:
            return
        if self.lam > 0.0:
            # exact for r constant over dt: q ← r/λ + (q − r/λ) e^{−λ dt}
            e = self._decay_dt if abs(dt - self.dt_s) < 1e-9 else math.exp(-self.lam * dt)
            lam = self.lam
            self._q = [ri / lam + (qi - ri / lam) * e for qi, ri in zip(self._q, r, strict=True)]
        else:
            self._q = [qi + ri * dt for qi, ri in zip(self._q, r, strict=True)]

    def advance_to(self, t: float) -> None:
        """Integrate up to rig time ``t`` with no new packet (what the slave does meanwhile)."""
        if self.t is None or t <= self.t:
            return
        gap = t - self.t
        first = min(gap, self.dt_s)
        self._advance(self._r, first)
        if gap > first + 1e-9:
            if not self.hold:
                self._r = [0.0] * len(self._r)
            self._advance(self._r, gap - first)
        self.t = t

    def feed(self, t: float, u_s: list[float] | Vec) -> None:
        """One delivered packet made at rig time ``t`` carrying u_s."""
        if self.t is not None and t < self.t - 1.0:
            self.t = None  # time went back by more than a second: a new run
        if self.t is None:
            self.t = t
        else:
            self.advance_to(t)
        k = self.scale
        self._r = [k * float(u) for u in u_s]


class Trace:
    """A rolling buffer of ``n_series`` values per sample over the last ``window_s`` of rig time."""

    def __init__(self, n_series: int, capacity: int) -> None:
        self.capacity = capacity
        self.t = np.zeros(capacity)
        self.y = np.zeros((n_series, capacity))
        self.n = 0
        self.head = 0

    def clear(self) -> None:
        self.n = 0
        self.head = 0

    def append(self, t: float, values: list[float] | tuple[float, ...] | Vec) -> None:
        i = self.head
        self.t[i] = t
        self.y[:, i] = values
        self.head = (i + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)

    @property
    def last_t(self) -> float | None:
        return None if self.n == 0 else float(self.t[(self.head - 1) % self.capacity])

    def arrays(self, window_s: float) -> tuple[Vec, Vec]:
        """(t, y) in time order, only samples within ``window_s`` of the newest."""
        if self.n == 0:
            return np.zeros(0), np.zeros((self.y.shape[0], 0))
        start = (self.head - self.n) % self.capacity
        idx = (start + np.arange(self.n)) % self.capacity
        t = self.t[idx]
        keep = t >= t[-1] - window_s
        return t[keep], self.y[:, idx[keep]]


class Percentile:
    """The last ``size`` values of one quantity (a numpy ring); p(q) over them (None when empty)."""

    def __init__(self, size: int) -> None:
        self._buf = np.zeros(size)
        self._n = 0
        self._i = 0

    def add(self, v: float) -> None:
        self._buf[self._i] = v
        self._i = (self._i + 1) % self._buf.size
        self._n = min(self._n + 1, self._buf.size)

    def clear(self) -> None:
        self._n = self._i = 0

    @property
    def size(self) -> int:
        """How many of the newest values p() is over, at most."""
        return int(self._buf.size)

    def p(self, q: float) -> float | None:
        if self._n == 0:
            return None
        return float(np.percentile(self._buf[: self._n], q))


def loss_level(d_delivered: int, d_dropped: int, level: float, level_to_master: float) -> float:
    """How much of the channel was lost over one frame, in [0, 1].

    ``drop`` mode: the fraction of packets dropped since the last frame (from the cumulative
    counts). ``scale`` mode: packets all pass but carry L·wave, so 1 − clip(L, 0, 1) of the weaker
    direction counts as lost (a negative L, as in the ``paper`` form, counts as fully lost).
    """
    total = d_delivered + d_dropped
    dropped = d_dropped / total if total > 0 else 0.0
    scaled = 1.0 - min(max(min(level, level_to_master), 0.0), 1.0)
    return max(dropped, scaled)
