"""The live site: the one control loop the master and the slave run (``teleop master|slave SCENARIO``).

Tick k (rig time t = k·dt, due at the rig's absolute deadline, :mod:`teleop.shared.runtime.ticker`) does what the
simulator's loop does for its site, with the same functions (:mod:`teleop.shared.core.sim` ``_loop``):

1. take the newest wave packet received from the relay without blocking (:class:`Receiver`), then
   :func:`teleop.shared.core.step.receive` (grace ``live.grace_ticks``, then ``channel.on_missing``);
2. the external force: the operator's F_h on the master; the slave's environment −Jᵀ F_e acts inside
   the integration, and the state reports F_e from :func:`teleop.shared.core.step.slave_env_force`;
3. :func:`teleop.shared.core.step.site_tick` → τ, the outgoing wave, r, and the state at t + dt;
4. publish the wave packet ``{seq: k, t, wave}`` first (it is on the critical path), then the state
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

Operator messages (``teleop/<rig>/operator``) are polled at 100 Hz and dropped by length past
:func:`teleop.shared.core.messages.max_payload_bytes` of the task dimension; the master applies them within the
scenario's ``[operator]`` limits (:mod:`teleop.master_site.operator`), the slave only ``reset``, through a
bucket of the same rate. A site whose state leaves ``live.q_max`` / ``live.qd_max`` or stops being
finite emits ``diverged`` and ends with one line, exit 2.
"""

from __future__ import annotations

import argparse
import gc
import time
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core import robots
from teleop.shared.core.config import LiveCfg, Scenario
from teleop.shared.core.messages import decode_wave, encode, max_payload_bytes
from teleop.shared.core.step import ENV_FREE, environment_params, receive, site_tick, slave_env_force, stored_energy
from teleop.shared.runtime.bus import Bus, StopFlag, say, send_time_ns
from teleop.shared.runtime.epoch import (
    Epoch,
    EpochService,
    EpochWatch,
    check_not_past,
    resolve_master_epoch,
    wait_for_epoch,
)
from teleop.shared.runtime.scenario_topic import ScenarioService, scenario_message
from teleop.shared.runtime.ticker import Ticker, set_realtime, set_timer_slack

__all__ = ["Receiver", "SiteModel", "run_site"]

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
        self.max_bytes = max_payload_bytes(n)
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
        if self.too_long(len(data)):
            return False
        pkt = decode_wave(data if isinstance(data, bytes) else data.to_bytes(), self.n)
        if pkt is None:
            return self._bad("malformed payload")
        if abs(pkt.t - pkt.seq * self.dt) > 0.5 * self.dt:
            return self._bad(f"t={pkt.t!r} does not match seq={pkt.seq}")
        if pkt.seq > tick + self.max_ahead:
            return self._bad(f"seq={pkt.seq} is far ahead of the rig clock (tick {tick})")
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

    def too_long(self, size: int) -> bool:
        """Whether a payload of ``size`` bytes is longer than any wave packet (then counted as bad)."""
        if size <= self.max_bytes:
            return False
        self._bad(f"payload of {size} bytes is longer than {self.max_bytes}")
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
    """One robot and its coupling: the state and the compiled step functions of :mod:`teleop.shared.core.step`."""

    def __init__(self, s: Scenario, role: str) -> None:
        self.is_master = role == "master"
        site = s.master if self.is_master else s.slave
        self.p = robots.params(site.robot)
        self.q0 = np.array(site.q0, dtype=np.float64)
        self.qd0 = np.array(site.qd0, dtype=np.float64)
        self.q = self.q0.copy()
        self.qd = self.qd0.copy()
        c = s.control
        self.lam, self.b = c.lam, c.b
        self.k = c.k_m if self.is_master else c.k_s
        self.dt = s.run.dt_s
        self.env_kind, self.env_p = environment_params(s.environment)
        self.added = s.environment.mass if (not self.is_master and s.environment.kind == "msd") else 0.0
        self.n = site.robot.n_joints
        self.m = site.robot.n_task

    def reset(self) -> None:
        self.q = self.q0.copy()
        self.qd = self.qd0.copy()

    def env_force(self, q: F64, qd: F64, tau: F64) -> F64:
        """F_e at the state (q, q̇) under the tick's torque τ (slave;
        :func:`teleop.shared.core.step.slave_env_force`)."""
        f: F64 = slave_env_force(self.env_kind, self.env_p, self.p, q, qd, tau, self.added)
        return f

    def task_state(self) -> tuple[F64, F64]:
        x: F64 = robots.forward(self.p, self.q)
        xd: F64 = robots.matvec(robots.jacobian(self.p, self.q), self.qd)
        return x, xd

    def step(self, rx_wave: F64, f_task: F64) -> tuple[F64, F64, F64, F64, float]:
        """(τ, outgoing wave, r, x, stored) at the current state; then the state advances by dt.
        ``f_task``: the master's F_h, held over the tick; the slave's environment is evaluated inside
        the integration (:func:`teleop.shared.core.step.integrate`), so its ``f_task`` is zero."""
        env = self.env_kind if not self.is_master else ENV_FREE
        tau, wave, r, q_n, qd_n = site_tick(
            self.p, self.q, self.qd, rx_wave, f_task, self.added, self.lam, self.b, self.k, self.is_master, self.dt,
            env, self.env_p,
        )  # fmt: skip
        x = robots.forward(self.p, self.q)
        stored = float(stored_energy(self.p, self.q, r))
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


def _scenario_service(bus: Bus, s: Scenario, args: argparse.Namespace) -> ScenarioService:
    """The master's resolved scenario on ``teleop/<rig>/scenario`` (:mod:`teleop.shared.runtime.scenario_topic`):
    what a live log records as the scenario the rig ran."""
    from teleop.shared.core.config import scenario_toml
    from teleop.shared.log.provenance import provenance_fields

    fields = provenance_fields("teleop master", str(args.scenario), list(args.set)) | {"rig": bus.rig}
    return ScenarioService(bus, scenario_message(scenario_toml(s), fields))


def load_live_scenario(args: argparse.Namespace) -> Scenario:
    from teleop.scenarios import path as scenario_path
    from teleop.shared.core.config import load_scenario

    return load_scenario(scenario_path(args.scenario), list(args.set))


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


def run_site(args: argparse.Namespace, role: str) -> int:
    """The process: load, warm up, join the rig's time axis, tick until stopped."""
    from teleop.master_site.operator import BadCommand, CommandBucket, OperatorInput, parse_command

    s = load_live_scenario(args)
    stop = StopFlag()
    quiet = bool(getattr(args, "quiet", False))
    is_master = role == "master"
    model = SiteModel(s, role)
    model.warm_up()  # before the epoch: the first deadline must not wait for numba
    dt = s.run.dt_s
    n = model.n
    opin = OperatorInput(s.operator, s.base_dir, model.m, dt) if is_master else None
    if opin is not None:
        opin.warm_up()
    resets = CommandBucket(s.operator.commands_max_hz)  # the slave's: it applies only reset
    op_max_bytes = max_payload_bytes(model.m)
    rx = Receiver(
        n,
        dt,
        s.live.grace_ticks,
        s.channel.on_missing == "hold",
        s.live.watchdog_ms,
        max_ahead_ticks=max(10, round(s.run.rate_hz)),
    )
    set_timer_slack()
    sched = set_realtime(args.rt_priority)
    bus = Bus(args, role)
    stats = _Stats()
    try:
        bus.claim_role()  # before anything is declared: a second master or slave is refused
        wave_pub = bus.publisher(f"{role}/wave", realtime=True)
        state_pub = bus.publisher(f"{role}/state")
        rx_sub = bus.ring("channel/to_master" if is_master else "channel/to_slave", 64)
        op_sub = bus.ring("operator", 16)
        events = bus.events(quiet=quiet)
        bus.alive()
        if not quiet:
            say(role, f"ready: rig {bus.rig!r}, {s.run.rate_hz:g} Hz, {n} joint(s), {sched}")
        epoch: Epoch | None
        if is_master:
            epoch, reused = resolve_master_epoch(bus, s.run.rate_hz, n, args.start_delay)
            if not quiet:
                say(role, ("joined the running rig" if reused else "new rig") + f", epoch_ns {epoch.epoch_ns}")
        else:
            epoch = wait_for_epoch(bus, stop, s.run.rate_hz, n, role, events=events)
            if epoch is None:
                return 0
        service = EpochService(bus, epoch, announce=is_master)
        scenario_service = _scenario_service(bus, s, args) if is_master else None
        watch = None if is_master else EpochWatch(bus, epoch)
        ticker = Ticker(epoch.epoch_ns, s.run.rate_hz, spin_us=args.spin_us)
        k = ticker.first_tick()
        duration = args.duration
        check_not_past(duration, k * dt, bus.rig)
        events.emit(k * dt, "started", {"tick": k, "epoch_ns": epoch.epoch_ns, "scheduling": sched})
        state_every = s.live.state_every
        poll_every = max(1, round(s.run.rate_hz / 100.0))
        no_force = np.zeros(model.m)
        bad_seen = {"rx": 0, "late": 0, "operator": 0, "epoch": 0}
        op_rejected = 0
        peer_was: bool | None = None
        while not stop and ticker.deadline_mono_ns(k) - time.monotonic_ns() > 1_000_000_000:
            service.poll()  # a long --start-delay: answer epoch queries and watch the links meanwhile
            if scenario_service is not None:
                scenario_service.poll()
            bus.check_links(k * dt)
            stop.wait(0.2)
        gc.collect()
        gc.freeze()  # everything allocated so far is permanent: collections stay short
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
            rare = k % poll_every == 0  # the seldom-used keys are polled at 100 Hz
            for smp in op_sub.drain() if rare else ():
                size = len(smp.payload)
                try:
                    if size > op_max_bytes:
                        raise BadCommand(f"payload of {size} bytes is longer than {op_max_bytes}")
                    cmd = parse_command(smp.payload.to_bytes(), model.m)
                except BadCommand as e:
                    bad_seen["operator"] += 1
                    events.rate_limited(t, "bad operator message", {"count": bad_seen["operator"], "reason": str(e)})
                    continue
                if opin is not None:
                    why = opin.apply(cmd, t)
                elif cmd["kind"] == "reset":
                    why = None if resets.take(t) else "more than operator.commands_max_hz resets/s"
                else:
                    continue  # the slave's business is reset only
                if why is not None:
                    op_rejected += 1
                    events.rate_limited(
                        t, "operator rejected", {"count": op_rejected, "kind": cmd["kind"], "reason": why}, 0.2
                    )
                    continue
                if cmd["kind"] == "reset":
                    model.reset()
                events.emit(
                    t, "operator", {k_: (v.tolist() if isinstance(v, np.ndarray) else v) for k_, v in cmd.items()}
                )
            if is_master:
                assert opin is not None
                if opin.needs_task_state:
                    x0, xd0 = model.task_state()
                    f_ext = opin.force(k, t, x0, xd0)
                else:
                    f_ext = opin.force(k, t)
                f_task = f_ext
            else:
                f_ext = f_task = no_force  # F_e is applied inside the integration
            q, qd = model.q, model.qd
            tau, wave, r, x, stored = model.step(w, f_task)
            wave_pub.put(encode({"seq": k, "t": t, "wave": wave.tolist()}))
            stats.sent(time.monotonic_ns() - now)
            if k % state_every == 0:
                if not is_master:  # F_e at the tick's start under its τ, as the simulator logs it
                    f_ext = model.env_force(q, qd, tau)
                state_pub.put(
                    encode(
                        {
                            "seq": k,
                            "t": t,
                            "q": q.tolist(),
                            "qd": qd.tolist(),
                            "r": r.tolist(),
                            "tau": tau.tolist(),
                            "f_ext": f_ext.tolist(),
                            "x": x.tolist(),
                            "stored": stored,
                            "late_us": late_us,
                            "rx_age_us": (t - used_t) * 1e6 if used >= 0 else -1.0,
                            "rx_seq": used,
                            "peer": "ok" if peer_ok else "gone",
                        }
                    )
                )
            # Housekeeping after the time-critical part.
            if rare:
                service.poll()
                if scenario_service is not None:
                    scenario_service.poll()
                bus.check_links(t)
                if not s.live.in_bounds(model.q, model.qd):
                    _diverged(events, role, t, model.q, model.qd, s.live)
            if peer_ok != peer_was:
                if peer_ok:
                    events.emit(t, "peer ok" if peer_was is None else "peer resumed", {"rx_seq": rx.newest_seen})
                elif peer_was is not None:
                    events.emit(t, "peer gone", {"last_rx_seq": rx.newest_seen, "watchdog_ms": s.live.watchdog_ms})
                if peer_ok or peer_was is not None:
                    peer_was = peer_ok
            if rx.counts["late"] != bad_seen["late"] and events.rate_limited(
                t, "late packets", {"key": rx_sub.key, "count": rx.counts["late"], "transit_ms": rx.last_late_ms}
            ):
                bad_seen["late"] = rx.counts["late"]
            if rx.counts["bad"] != bad_seen["rx"] and events.rate_limited(
                t, "bad packets", {"key": rx_sub.key, "count": rx.counts["bad"], "reason": rx.last_bad}
            ):
                bad_seen["rx"] = rx.counts["bad"]
            if watch is not None and rare:
                new_epoch = watch.poll()
                if watch.bad != bad_seen["epoch"] and events.rate_limited(
                    t, "bad epoch messages", {"count": watch.bad}
                ):
                    bad_seen["epoch"] = watch.bad
                if new_epoch is not None:
                    events.emit(t, "epoch changed", {"epoch_ns": new_epoch.epoch_ns})
                    service.set_epoch(new_epoch)
                    ticker = Ticker(new_epoch.epoch_ns, s.run.rate_hz, spin_us=args.spin_us)
                    rx.reset()
                    peer_was = None
                    k = ticker.first_tick()
                    continue
            k, skipped = ticker.next(k)
            if skipped:
                stats.skipped += skipped
                events.emit(k * dt, "skipped ticks", {"count": skipped, "resume_tick": k, "late_tick_t": t})
        summary = stats.summary() | {
            "rx": dict(rx.counts),
            "bad_operator": bad_seen["operator"],
            "operator_rejected": op_rejected,
            "bad_epoch": watch.bad if watch is not None else 0,
        }
        if opin is not None:
            summary["operator"] = {
                "accepted": opin.accepted,
                "rejected": dict(opin.rejected),
                "saturated_ticks": opin.saturated_ticks,
            }
        events.emit(k * dt, "stopped", summary)
        return 0
    finally:
        bus.close()
