"""The live site: the one control loop the master and the slave run (``teleop master|slave SCENARIO``).

The loop is the same for both roles; what differs is the role's object, a :class:`Site`
(``teleop.master_site.site.MasterSite``, ``teleop.slave_site.site.SlaveSite``): the key it receives on,
how it joins the rig's time axis, its external force, the force its state reports, the operator
commands it takes, what it serves and follows besides the epoch, and its summary fields.

Tick k (rig time t = k·dt, due at the rig's absolute deadline, :mod:`teleop.shared.runtime.ticker`) does what the
simulator's loop does for its site, with the same functions (:mod:`teleop.shared.core.sim` ``_loop``):

1. take the newest wave packet received from the relay without blocking (:class:`Receiver`), then
   :func:`teleop.shared.core.step.receive` (grace ``live.grace_ticks``, then ``channel.on_missing``);
2. the external force (:meth:`Site.force`): the operator's F_h on the master; the slave's environment
   −Jᵀ F_e acts inside the integration, and the state reports F_e from
   :func:`teleop.shared.core.step.slave_env_force` (:meth:`Site.reported_force`);
3. :func:`teleop.shared.core.step.site_step` (one compiled call) → τ, the outgoing wave, r, x, the stored
   energy and the state at t + dt;
4. publish the wave packet ``{seq: k, t, wave}`` first (it is on the critical path), then, at the
   ticks of ``live.state_hz`` (:meth:`teleop.shared.core.config.LiveCfg.state_every`), the state
   (docs/design.md §5 plus ``late_us``, ``rx_age_us``, ``rx_seq``, ``peer``).

Receiver rules (live only): a payload longer than :func:`teleop.shared.core.messages.max_payload_bytes` (dropped by
its length, before it is copied or decoded), a malformed, truncated, wrong-type or non-finite one, or one whose
``t`` does not match its ``seq`` or lies far ahead of the rig clock, is counted and dropped; a packet not
newer (by seq) than the newest seen is stale and dropped; so is a packet the relay put longer than
``live.watchdog_ms`` ago (its wall-clock stamp, ``late``): one that waited in a socket while this process
or the network stalled is from a peer that was gone, not a sign that it is back. A packet made at this
tick or later is held
until the next tick (a packet made at tick k is usable from tick k + 1, as in the simulator, even when
this tick started late). After ``live.watchdog_ms`` without a valid packet the peer is "gone": the
received wave is zero (the robot is only damped locally) until packets return, which resumes the
coupling by itself. Both transitions are events on ``teleop/<rig>/events``.

Operator messages (``teleop/<rig>/operator``) are polled at 100 Hz, dropped by length past
:func:`teleop.shared.core.messages.max_payload_bytes` of the task dimension and parsed by
:func:`teleop.shared.core.commands.parse_command`; the site applies the kinds it takes
(:meth:`Site.apply`): the master all, within the scenario's ``[operator]`` limits
(master_site/operator.py), the slave only ``reset``, through a bucket of the same rate. A site whose
state leaves ``live.q_max`` / ``live.qd_max`` or stops being finite emits ``diverged`` and ends with
one line, exit 2.
"""

from __future__ import annotations

import gc
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core import robots
from teleop.shared.core.commands import BadCommand, parse_command
from teleop.shared.core.config import LiveCfg, Scenario, SiteCfg
from teleop.shared.core.messages import BadPacket, SiteState, WavePacket, check_wave, encode, max_payload_bytes
from teleop.shared.core.step import receive, site_step, slave_env_force
from teleop.shared.runtime.bus import Bus
from teleop.shared.runtime.epoch import Epoch, EpochService, check_not_past
from teleop.shared.runtime.events import Events, say
from teleop.shared.runtime.recorder_ack import wait_for_recorder
from teleop.shared.runtime.session import BusSettings
from teleop.shared.runtime.signals import StopFlag
from teleop.shared.runtime.stamps import send_time_ns
from teleop.shared.runtime.ticker import Ticker, set_realtime, set_timer_slack

__all__ = ["Receiver", "Site", "SiteLoop", "SiteModel", "load_live_scenario", "run_site"]

F64 = NDArray[np.float64]
NS_PER_MS = 1_000_000


class Receiver:
    """What a site does with the wave packets it receives (module docstring), one tick at a time."""

    def __init__(
        self, n: int, dt: float, grace_ticks: int, hold: bool, watchdog_ms: float, max_ahead_ticks: int
    ) -> None:
        self.n = n
        self.dt = dt
        self.grace = grace_ticks
        self.hold = hold
        self.watchdog_ns = int(watchdog_ms * NS_PER_MS)
        self.max_ahead = max_ahead_ticks
        self.counts = {"received": 0, "bad": 0, "stale": 0, "late": 0}
        self.last_late_ms = 0.0  # how long the latest late packet had been in transit
        self.last_bad = ""
        self.reset()

    def reset(self) -> None:
        """Forget every packet (a new epoch: seqs start again)."""
        self.pending: deque[tuple[int, float, F64]] = deque()
        self.newest_seen = -1
        self.held_seq = -1
        self.held_t = -1.0
        self.held_wave: F64 = np.zeros(self.n)
        self.since = 0
        self.last_rx_ns: int | None = None
        self.peer_ok = False

    def offer(self, data: Any, tick: int, now_ns: int, sent_ns: int | None = None, wall_ns: int | None = None) -> bool:
        """Take one received payload (bytes, or a Zenoh ZBytes: measured by its length before it is
        copied out); False if it was dropped (bad, stale or late). ``sent_ns``: the relay's wall-clock
        stamp of the put, ``wall_ns``: this process's wall clock now (no age check without both)."""
        try:
            pkt = check_wave(data, self.n, self.dt, tick, self.max_ahead)
        except BadPacket as e:
            return self._bad(str(e))
        if sent_ns is not None and wall_ns is not None and wall_ns - sent_ns > self.watchdog_ns:
            self.counts["late"] += 1
            self.last_late_ms = (wall_ns - sent_ns) / NS_PER_MS
            return False
        if pkt.seq <= self.newest_seen:
            self.counts["stale"] += 1
            return False
        self.newest_seen = pkt.seq
        self.pending.append((pkt.seq, pkt.t, np.array(pkt.wave, dtype=np.float64)))
        self.last_rx_ns = now_ns
        self.counts["received"] += 1
        return True

    def _bad(self, why: str) -> bool:
        self.counts["bad"] += 1
        self.last_bad = why
        return False

    def take(self, tick: int, now_ns: int) -> tuple[int, float, F64, bool]:
        """(seq used or −1, its t or −1, wave to use, peer ok) for tick ``tick``."""
        new = None
        while self.pending and self.pending[0][0] <= tick - 1:
            new = self.pending.popleft()
        has_new = new is not None
        self.since = 0 if has_new else self.since + 1
        if new is not None:
            seq, t_new, w_new = new
        else:
            seq, t_new, w_new = -1, -1.0, self.held_wave
        used, wave = receive(has_new, seq, w_new, self.held_seq, self.held_wave, self.since, self.grace, self.hold)
        used_t = t_new if (has_new and used == seq) else (self.held_t if used >= 0 else -1.0)
        if new is not None:
            self.held_seq, self.held_t, self.held_wave = seq, t_new, w_new
        self.peer_ok = self.last_rx_ns is not None and now_ns - self.last_rx_ns <= self.watchdog_ns
        if not self.peer_ok:
            # Gone: zero wave (passive), and forget the held packet so nothing stale is reused later.
            self.held_seq, self.held_t = -1, -1.0
            return -1, -1.0, np.zeros(self.n), False
        return int(used), used_t, wave, True


class SiteModel:
    """One robot and its coupling: the state and the compiled step functions of :mod:`teleop.shared.core.step`.

    The role gives what differs between the sites: its robot and initial state (``site``: the
    scenario's ``[master]`` or ``[slave]``), its coupling gain ``k`` (k_m | k_s) and side of the
    coupling law (``master_side``, docs/design.md §1), the environment inside its integration
    (``env_kind``, ``env_p``: ``ENV_FREE`` on the master) and the environment's ``added_mass``."""

    def __init__(
        self,
        s: Scenario,
        site: SiteCfg,
        k: float,
        master_side: bool,
        env_kind: int,
        env_p: F64,
        added_mass: float,
    ) -> None:
        self.p = robots.params(site.robot)
        self.q0 = np.array(site.q0, dtype=np.float64)
        self.qd0 = np.array(site.qd0, dtype=np.float64)
        self.q = self.q0.copy()
        self.qd = self.qd0.copy()
        self.lam, self.b = s.control.lam, s.control.b
        self.k = k
        self.master_side = master_side
        self.dt = s.run.dt_s
        self.env_kind, self.env_p = env_kind, env_p
        self.added = added_mass
        self.n = site.robot.n_joints
        self.m = site.robot.n_task

    def reset(self) -> None:
        """Back to the initial state (q0, q̇0)."""
        self.q = self.q0.copy()
        self.qd = self.qd0.copy()

    def env_force(self, q: F64, qd: F64, tau: F64) -> F64:
        """F_e at the state (q, q̇) under the tick's torque τ
        (:func:`teleop.shared.core.step.slave_env_force`; zero under ``ENV_FREE``)."""
        f: F64 = slave_env_force(self.env_kind, self.env_p, self.p, q, qd, tau, self.added)
        return f

    def task_state(self) -> tuple[F64, F64]:
        """(x, ẋ) of the end effector at the current state."""
        x: F64 = robots.forward(self.p, self.q)
        xd: F64 = robots.matvec(robots.jacobian(self.p, self.q), self.qd)
        return x, xd

    def step(self, rx_wave: F64, f_task: F64) -> tuple[F64, F64, F64, F64, float]:
        """(τ, outgoing wave, r, x, stored) at the current state; then the state advances by dt.
        ``f_task``: the master's F_h, held over the tick; the slave's environment is evaluated inside
        the integration (:func:`teleop.shared.core.step.integrate`), so its ``f_task`` is zero."""
        tau, wave, r, x, q_n, qd_n, stored = site_step(
            self.p, self.q, self.qd, rx_wave, f_task, self.added, self.lam, self.b, self.k, self.master_side,
            self.dt, self.env_kind, self.env_p,
        )  # fmt: skip
        self.q, self.qd = q_n, qd_n
        return tau, wave, r, x, stored

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) every function the tick calls, with the tick's types."""
        q, qd = self.q.copy(), self.qd.copy()
        z = np.zeros(self.n)
        receive(True, 0, z, -1, z, 0, 3, False)
        receive(False, -1, z, -1, z, 1, 3, True)
        self.env_force(q, qd, z)
        self.task_state()
        self.step(z, np.zeros(self.m))
        self.q, self.qd = q, qd


@runtime_checkable
class Site(Protocol):
    """What the loop needs from a role; the role's differences live in its class
    (master_site/site.py, slave_site/site.py), the loop asks no role questions."""

    role: str  # "master" | "slave": its keys <role>/wave, <role>/state and its liveliness token
    rx_key: str  # the key its waves arrive on: "channel/to_master" | "channel/to_slave"
    command_kinds: frozenset[str]  # the operator commands it takes (the others are not its business)
    scenario: Scenario
    model: SiteModel

    def warm_up(self) -> None:
        """Compile everything the tick calls (before the epoch: the first deadline must not wait)."""
        ...

    def join(self, bus: Bus, stop: StopFlag, events: Events, quiet: bool) -> EpochService | None:
        """Join the rig's time axis: the epoch served from now on, or None if stopped before there was one."""
        ...

    def serve(self) -> None:
        """Answer what the site serves besides the epoch (while waiting for the first tick and at 100 Hz)."""
        ...

    def force(self, k: int, t: float) -> F64:
        """The task-space force held over tick ``k`` (at rig time ``t``, before the step)."""
        ...

    def reported_force(self, f_task: F64, q: F64, qd: F64, tau: F64) -> F64:
        """``f_ext`` of the state message: the tick's force, at its start state (q, q̇) under τ."""
        ...

    def apply(self, cmd: dict[str, Any], t: float) -> str | None:
        """Apply a parsed operator command of a kind in ``command_kinds`` at rig time ``t``: None if
        applied, else why it is rejected (the loop resets the model on an applied ``reset``)."""
        ...

    def follow_epoch(self, t: float, events: Events) -> Epoch | None:
        """Watch the rig's epoch (at 100 Hz, after the tick's events): a new epoch to re-base on, or None."""
        ...

    def summary(self) -> dict[str, Any]:
        """The site's own fields of the ``stopped`` event."""
        ...


def _diverged(events: Any, role: str, t: float, q: F64, qd: F64, live: LiveCfg) -> None:
    """The simulated robot's state left its physical bounds (``live.q_max``, ``live.qd_max``) or
    stopped being finite (a numerically unstable setting): publishing such states and waves for ever
    helps no one. Said on the bus, then one line, exit 2."""
    from teleop.shared.core.errors import UserError

    if np.isfinite(q).all() and np.isfinite(qd).all():
        q_abs, qd_abs = float(np.max(np.abs(q))), float(np.max(np.abs(qd)))
        what = (
            f"|q| = {q_abs:.4g} > live.q_max = {live.q_max:g}"
            if q_abs > live.q_max
            else f"|qd| = {qd_abs:.4g} > live.qd_max = {live.qd_max:g}"
        )
        events.emit(t, "diverged", {"reason": f"the state left its bounds: {what}", "q": q.tolist(), "qd": qd.tolist()})
        raise UserError(
            f"the {role}'s state is out of bounds from t = {t:.3f} s: {what} (a numerically unstable "
            "setting, e.g. control.b·dt/M above ~2, or a workspace larger than live.q_max)"
        )
    events.emit(t, "diverged", {"reason": "the state is not finite"})
    raise UserError(
        f"the {role}'s state is not finite from t = {t:.3f} s: a numerically unstable setting (e.g. "
        "control.b·dt/M above ~2, or a stiff environment at this run.rate_hz); teleop sim shows the same"
    )


def load_live_scenario(scenario: str, overrides: list[str]) -> Scenario:
    """The scenario a site runs: a shipped name or a file, with its ``--set`` overrides."""
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario

    return load_scenario(scenario_path(scenario), overrides)


class _Stats:
    """Late-start statistics of the loop (kept for the exit summary; the log has every tick)."""

    def __init__(self, size: int = 1 << 17) -> None:
        self.late = np.zeros(size)
        self.to_send = np.zeros(size)  # µs from the tick's start to its wave's put returning
        self.n = 0
        self.misses = 0
        self.skipped = 0

    def add(self, late_us: float) -> None:
        self.late[self.n % self.late.shape[0]] = late_us
        self.n += 1
        if late_us >= 1000.0:
            self.misses += 1

    def sent(self, ns: int) -> None:
        self.to_send[(self.n - 1) % self.to_send.shape[0]] = ns / 1000.0

    def summary(self) -> dict[str, Any]:
        a = self.late[: min(self.n, self.late.shape[0])]
        b = self.to_send[: a.size]
        if a.size == 0:
            return {"ticks": 0}
        return {
            "ticks": self.n,
            "late_p50_us": round(float(np.percentile(a, 50)), 1),
            "late_p99_us": round(float(np.percentile(a, 99)), 1),
            "misses": self.misses,
            "skipped": self.skipped,
            "wave_sent_p50_us": round(float(np.percentile(b, 50)), 1),
            "wave_sent_p99_us": round(float(np.percentile(b, 99)), 1),
            "cpu_s": round(time.process_time(), 3),
        }


class SiteLoop:
    """One site's loop on an open bus (module docstring): its ports, its receiver, its ticks and the
    events they cause. Built before the epoch (:meth:`__init__` claims the role and declares the
    keys), started on it (:meth:`start`), run until stopped (:meth:`run`), then :meth:`stopped`."""

    def __init__(self, site: Site, bus: Bus, quiet: bool) -> None:
        s = site.scenario
        self.site, self.bus, self.model = site, bus, site.model
        self.dt = s.run.dt_s
        self.rate_hz = s.run.rate_hz
        self.live = s.live
        self.rx = Receiver(
            self.model.n,
            self.dt,
            s.live.grace_ticks,
            s.channel.on_missing == "hold",
            s.live.watchdog_ms,
            max_ahead_ticks=max(10, round(s.run.rate_hz)),
        )
        self.op_max_bytes = max_payload_bytes(self.model.m)
        self.poll_every = max(1, round(s.run.rate_hz / 100.0))  # the seldom-used keys are polled at 100 Hz
        self.stats = _Stats()
        self.bad_rx_seen = 0  # counts already reported in rate-limited events
        self.late_seen = 0
        self.bad_operator = 0
        self.op_rejected = 0
        self.peer_was: bool | None = None
        bus.claim_role()  # before anything is declared: a second master or slave is refused
        self.wave_pub = bus.publisher(f"{site.role}/wave", realtime=True)
        self.state_pub = bus.publisher(f"{site.role}/state")
        self.rx_sub = bus.ring(site.rx_key, 64)
        self.op_sub = bus.ring("operator", 16)
        self.events = bus.events(quiet=quiet)
        bus.alive()

    def start(self, service: EpochService, spin_us: float, duration_s: float | None, sched: str) -> None:
        """Put the loop on the epoch ``service`` serves: the first tick is the current one."""
        self.service = service
        self.spin_us = spin_us
        self.duration_s = duration_s
        self.ticker = Ticker(service.epoch.epoch_ns, self.rate_hz, spin_us=spin_us)
        self.k = self.ticker.first_tick()
        check_not_past(duration_s, self.k * self.dt, self.bus.rig)
        self.events.emit(
            self.k * self.dt, "started", {"tick": self.k, "epoch_ns": service.epoch.epoch_ns, "scheduling": sched}
        )

    def wait_for_start(self, stop: StopFlag) -> None:
        """A long ``--start-delay``: answer epoch queries and watch the links until ~1 s before the first tick."""
        while not stop and self.ticker.deadline_mono_ns(self.k) - time.monotonic_ns() > 1_000_000_000:
            self.service.poll()
            self.site.serve()
            self.bus.check_links(self.k * self.dt)
            stop.wait(0.2)

    def run(self, stop: StopFlag) -> None:
        """Tick until stopped or at ``--duration``."""
        site, model, rx, stats, ticker = self.site, self.model, self.rx, self.stats, self.ticker
        wave_pub, state_pub, rx_sub = self.wave_pub, self.state_pub, self.rx_sub
        dt, duration, poll_every = self.dt, self.duration_s, self.poll_every
        state_every = self.live.state_every(self.rate_hz)
        k = self.k
        while not stop:
            late_ns = ticker.wait(k, stop)
            if stop:
                break
            now = time.monotonic_ns()
            t = k * dt
            if duration is not None and t >= duration:
                break
            late_us = late_ns / 1000.0
            stats.add(late_us)
            wall = time.time_ns()
            for smp in rx_sub.drain():
                rx.offer(smp.payload, k, now, send_time_ns(smp.attachment), wall)
            used, used_t, w, peer_ok = rx.take(k, now)
            rare = k % poll_every == 0
            if rare:
                self._commands(t)
            f_task = site.force(k, t)
            q, qd = model.q, model.qd
            tau, wave, r, x, stored = model.step(w, f_task)
            wave_pub.put(encode(WavePacket(k, t, wave.tolist())))
            stats.sent(time.monotonic_ns() - now)
            if k % state_every == 0:
                f_ext = site.reported_force(f_task, q, qd, tau)
                state_pub.put(
                    encode(
                        SiteState(
                            seq=k,
                            t=t,
                            q=q.tolist(),
                            qd=qd.tolist(),
                            r=r.tolist(),
                            tau=tau.tolist(),
                            f_ext=f_ext.tolist(),
                            x=x.tolist(),
                            stored=stored,
                            late_us=late_us,
                            rx_age_us=(t - used_t) * 1e6 if used >= 0 else -1.0,
                            rx_seq=used,
                            peer="ok" if peer_ok else "gone",
                        )
                    )
                )
            # Housekeeping after the time-critical part.
            if rare:
                self._housekeeping(t)
            self._report(t, peer_ok)
            if rare:
                new_epoch = site.follow_epoch(t, self.events)
                if new_epoch is not None:
                    k = self._rebase(t, new_epoch)
                    ticker = self.ticker
                    continue
            k, skipped = ticker.next(k)
            if skipped:
                stats.skipped += skipped
                self.events.emit(k * dt, "skipped ticks", {"count": skipped, "resume_tick": k, "late_tick_t": t})
        self.k = k

    def _commands(self, t: float) -> None:
        """The operator messages waiting: parsed, applied by the site if it takes their kind, reported."""
        events, model = self.events, self.model
        for smp in self.op_sub.drain():
            size = len(smp.payload)
            try:
                if size > self.op_max_bytes:
                    raise BadCommand(f"payload of {size} bytes is longer than {self.op_max_bytes}")
                cmd = parse_command(smp.payload.to_bytes(), model.m)
            except BadCommand as e:
                self.bad_operator += 1
                events.rate_limited(t, "bad operator message", {"count": self.bad_operator, "reason": str(e)})
                continue
            if cmd["kind"] not in self.site.command_kinds:
                continue
            why = self.site.apply(cmd, t)
            if why is not None:
                self.op_rejected += 1
                events.rate_limited(
                    t, "operator rejected", {"count": self.op_rejected, "kind": cmd["kind"], "reason": why}, 0.2
                )
                continue
            if cmd["kind"] == "reset":
                model.reset()
            events.emit(t, "operator", {k_: (v.tolist() if isinstance(v, np.ndarray) else v) for k_, v in cmd.items()})

    def _housekeeping(self, t: float) -> None:
        """At 100 Hz: serve the epoch and the site's own keys, watch the links and the state's bounds."""
        self.service.poll()
        self.site.serve()
        self.bus.check_links(t)
        model = self.model
        if not self.live.in_bounds(model.q, model.qd):
            _diverged(self.events, self.site.role, t, model.q, model.qd, self.live)

    def _report(self, t: float, peer_ok: bool) -> None:
        """Events for the peer's transitions, and rate-limited ones for late and bad packets."""
        rx, events = self.rx, self.events
        if peer_ok != self.peer_was:
            if peer_ok:
                events.emit(t, "peer ok" if self.peer_was is None else "peer resumed", {"rx_seq": rx.newest_seen})
            elif self.peer_was is not None:
                events.emit(t, "peer gone", {"last_rx_seq": rx.newest_seen, "watchdog_ms": self.live.watchdog_ms})
            if peer_ok or self.peer_was is not None:
                self.peer_was = peer_ok
        if rx.counts["late"] != self.late_seen and events.rate_limited(
            t, "late packets", {"key": self.rx_sub.key, "count": rx.counts["late"], "transit_ms": rx.last_late_ms}
        ):
            self.late_seen = rx.counts["late"]
        if rx.counts["bad"] != self.bad_rx_seen and events.rate_limited(
            t, "bad packets", {"key": self.rx_sub.key, "count": rx.counts["bad"], "reason": rx.last_bad}
        ):
            self.bad_rx_seen = rx.counts["bad"]

    def _rebase(self, t: float, epoch: Epoch) -> int:
        """Move to a new epoch (seqs start again): the first tick on it."""
        self.events.emit(t, "epoch changed", {"epoch_ns": epoch.epoch_ns})
        self.service.set_epoch(epoch)
        self.ticker = Ticker(epoch.epoch_ns, self.rate_hz, spin_us=self.spin_us)
        self.rx.reset()
        self.peer_was = None
        return self.ticker.first_tick()

    def stopped(self) -> None:
        """The ``stopped`` event: the loop's statistics, the receiver's counts and the site's fields."""
        summary = (
            self.stats.summary()
            | {"rx": dict(self.rx.counts), "bad_operator": self.bad_operator, "operator_rejected": self.op_rejected}
            | self.site.summary()
        )
        self.events.emit(self.k * self.dt, "stopped", summary)


@dataclass(frozen=True)
class RunSettings:
    """How a site process runs (``teleop master|slave`` flags): its bus, SCHED_FIFO priority (0: none),
    the busy-wait before each deadline (µs), rig time to stop at (None: until stopped), quiet."""

    bus: BusSettings
    rt_priority: int = 0
    spin_us: float = 0.0
    duration_s: float | None = None
    quiet: bool = False


def run_site(run: RunSettings, site: Site) -> int:
    """The process: warm up, open the bus, join the rig's time axis, tick until stopped (0; also when
    stopped before the rig had an epoch)."""
    stop = StopFlag()
    quiet = run.quiet
    site.warm_up()  # before the epoch: the first deadline must not wait for numba
    set_timer_slack()
    sched = set_realtime(run.rt_priority)
    bus = Bus(run.bus, site.role)
    try:
        loop = SiteLoop(site, bus, quiet)
        if not quiet:
            s = site.scenario
            say(site.role, f"ready: rig {bus.rig!r}, {s.run.rate_hz:g} Hz, {site.model.n} joint(s), {sched}")
        service = site.join(bus, stop, loop.events, quiet)
        if service is None:
            return 0
        loop.start(service, run.spin_us, run.duration_s, sched)
        loop.wait_for_start(stop)
        gc.collect()
        gc.freeze()  # everything allocated so far is permanent: collections stay short
        loop.run(stop)
        loop.stopped()
        wait_for_recorder(bus)  # its session open until the recorder has its last messages
        return 0
    finally:
        bus.close()
