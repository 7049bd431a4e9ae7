"""``teleop channel SCENARIO``: the relay process between the two sites.

Subscribes to ``master/wave`` and ``slave/wave`` and publishes ``channel/to_slave`` and
``channel/to_master`` after the scenario's loss stage (:mod:`teleop.channel.relay`), ``channel/stats`` at
``live.stats_hz`` and ``channel/settings`` at 1 Hz and on every change.

Packets are handled on arrival (a Zenoh callback): one that is due — with no delay, every packet — is
forwarded at once; a delayed one waits in a heap and goes out at the start of its release tick, from
the relay's own tick loop (plain sleep to absolute deadlines: ±100 µs is well inside the tick of
slack the release time leaves). The loop's other work (stats, settings, epoch) runs every
``rate_hz / stats_hz`` ticks, half a tick after the tick start, away from the moment the sites'
packets arrive; without delay the loop wakes only for that (100 Hz). A lock keeps the callbacks and
the loop apart.

Every payload on the relay's inputs is checked by its length before it is copied out of Zenoh or
decoded: a wave longer than :func:`teleop.shared.core.messages.max_payload_bytes`, an operator message longer
than that for n numbers, a ``channel/set`` request longer than ``SETTINGS_MAX_BYTES``: counted as bad
(a rejected request, for ``channel/set``) and dropped.

Runtime settings: a JSON object on ``teleop/<rig>/channel/set`` (put, or a query whose payload is the
object; the query is answered with the resulting settings) with any of the ``[channel.loss]`` keys,
``delay_s``, ``jitter_s`` and an optional ``id``. The change is validated exactly like the scenario file
(the same parser, on the scenario's own TOML with the change merged in); an invalid one is rejected
with the parser's reason and the old settings stay. Every accepted or rejected change is an event.
"""

from __future__ import annotations

import copy
import functools
import threading
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import msgspec

from teleop.channel.relay import DIRECTIONS, RelayCore
from teleop.shared.core.config import (
    PERIODIC_FORMS,
    ConfigError,
    LossCfg,
    Scenario,
    apply_overrides,
    load_raw,
    parse_scenario,
)
from teleop.shared.core.loss import TO_MASTER, TO_SLAVE
from teleop.shared.core.messages import (
    SETTINGS_MAX_BYTES,
    ChannelSettings,
    LossSettings,
    WavePacket,
    encode,
    max_payload_bytes,
)
from teleop.shared.runtime.bus import Bus
from teleop.shared.runtime.epoch import Epoch, EpochService, EpochWatch, check_not_past, wait_for_epoch
from teleop.shared.runtime.events import say
from teleop.shared.runtime.recorder_ack import wait_for_recorder
from teleop.shared.runtime.session import BusSettings
from teleop.shared.runtime.signals import StopFlag
from teleop.shared.runtime.stamps import send_time_ns
from teleop.shared.runtime.ticker import Ticker, set_realtime, set_timer_slack

__all__ = ["SETTABLE", "RelayNode", "RelayRun", "Settings", "run"]

SETTABLE = {f.name for f in fields(LossCfg)} | {"delay_s", "jitter_s"}
_SOURCES = {TO_SLAVE: "master/wave", TO_MASTER: "slave/wave"}


# The Fourier forms cost one cos and one sin per term and packet (teleop.shared.core.loss.loss_form): 23 µs a
# packet with 500 terms, 0.46 ms with 10 000 (docs/live.md, The relay). The relay evaluates them for
# both directions at the control rate, so the live limit is on terms × rate: 500 terms at 1 kHz is
# ≈ 5 % of a core; 10 000 starved the relay (both sites flapping between gone and resumed).
LIVE_TERMS_HZ = 500_000


def check_live(s: Scenario) -> None:
    """ConfigError for a channel setting the simulator can run but the live relay cannot keep up with."""
    loss = s.channel.loss
    if loss.model in PERIODIC_FORMS and loss.model != "pulse" and loss.terms * s.run.rate_hz > LIVE_TERMS_HZ:
        most = int(LIVE_TERMS_HZ // s.run.rate_hz)
        raise ConfigError(
            "channel.loss.terms",
            f"{loss.terms} terms at {s.run.rate_hz:g} Hz is more than the live relay can evaluate in time "
            f"(at most {most} at this rate; teleop sim has no such limit)",
        )


class Settings:
    """The relay's scenario as raw TOML plus the validated tree; ``change()`` merges and re-validates."""

    def __init__(self, raw: dict[str, Any], base_dir: str) -> None:
        self.raw = raw
        self.base_dir = base_dir
        self.scenario: Scenario = parse_scenario(copy.deepcopy(raw), base_dir)
        check_live(self.scenario)
        self.rejected = 0

    def change(self, d: Any) -> tuple[bool, str, Any]:
        """(accepted, error, id): apply a ``channel/set`` request or reject it."""
        if not isinstance(d, dict):
            return False, "must be a JSON object", None
        req_id = d.get("id")
        if req_id is not None and type(req_id) not in (str, int, float):  # echoed in the settings (ChannelSettings.id)
            return False, "id: must be a string, a number or null", None
        keys = set(d) - {"id"}
        unknown = keys - SETTABLE
        if unknown:
            return False, f"{sorted(unknown)[0]}: unknown key (allowed: {', '.join(sorted(SETTABLE))}, id)", req_id
        if not keys:
            return False, "nothing to change", req_id
        raw = copy.deepcopy(self.raw)
        ch = raw.setdefault("channel", {})
        if not isinstance(ch, dict):
            return False, "channel: is not a table", req_id
        loss = ch.setdefault("loss", {})
        for k in keys:
            (ch if k in ("delay_s", "jitter_s") else loss)[k] = d[k]
        try:
            s = parse_scenario(copy.deepcopy(raw), self.base_dir)
            check_live(s)
        except ConfigError as e:
            return False, str(e), req_id
        self.raw, self.scenario = raw, s
        return True, "", req_id

    def message(self, t: float, ok: bool, error: str, req_id: Any) -> ChannelSettings:
        """The ``channel/settings`` message: the settings now, answering request ``req_id`` (or None)."""
        ch = self.scenario.channel
        return ChannelSettings(t, ok, error, req_id, LossSettings(**asdict(ch.loss)), ch.delay_s, ch.jitter_s)


def _decode(data: bytes) -> Any:
    try:
        return msgspec.json.decode(data)
    except (msgspec.DecodeError, RecursionError) as e:
        return _Invalid(f"not JSON: {e}")


def _decode_payload(payload: Any, max_bytes: int) -> Any:
    """:func:`_decode` of a Zenoh payload, or :class:`_Invalid` if it is longer than ``max_bytes``
    (checked before the payload is copied: ``len`` of a ZBytes copies nothing)."""
    size = len(payload)
    if size > max_bytes:
        return _Invalid(f"payload of {size} bytes is longer than {max_bytes}")
    return _decode(payload.to_bytes())


class _Invalid:
    def __init__(self, why: str) -> None:
        self.why = why


@dataclass(frozen=True)
class RelayRun:
    """How the relay process runs (``teleop channel`` flags): the scenario (a shipped name or a file)
    and its ``--set`` overrides, its bus, SCHED_FIFO priority (0: none), the rig time to stop at (None:
    until stopped), quiet."""

    scenario: str
    overrides: tuple[str, ...] = ()
    bus: BusSettings = field(default_factory=BusSettings)
    rt_priority: int = 0
    duration_s: float | None = None
    quiet: bool = False


class RelayNode:
    """The relay process: what its Zenoh callback (packets in; due ones out at once) and its own loop
    (held packets at their release tick, stats, settings, operator resets, the epoch) share, under
    ``lock``."""

    def __init__(self, run: RelayRun) -> None:
        from teleop.scenarios import path as scenario_path

        path = scenario_path(run.scenario)
        self.run_cfg = run
        self.settings = Settings(apply_overrides(load_raw(path), list(run.overrides)), str(Path(path).resolve().parent))
        s = self.scenario = self.settings.scenario
        self.dt = s.run.dt_s
        self.core = RelayCore(
            s.channel, s.run.seed, s.run.rate_hz, s.n_joints, late_after_s=s.live.watchdog_ms / 1000.0
        )
        self.lock = threading.Lock()
        # The loop sleeps until the next tick it has work for; a callback that holds a packet due
        # before that tick wakes it (delay, jitter, or a sender whose clock runs ahead of ours).
        self.woken = threading.Event()
        self.wake_before = 0
        self.stats_every = max(1, round(s.run.rate_hz / s.live.stats_hz))
        self.settings_every = max(1, round(s.run.rate_hz))
        self.op_max_bytes = max_payload_bytes(s.master.robot.n_task)
        self.reported_bad = 0
        self.reported_late = 0
        self.last_settings = -1

    def open(self, bus: Bus, sched: str) -> None:
        """Claim the role, declare what the relay publishes and reads, say it is ready."""
        s = self.scenario
        self.bus = bus
        bus.claim_role()  # before anything is declared: a second relay's channel/set would never answer
        self.pubs = {d: bus.publisher(name, realtime=True) for d, name in DIRECTIONS.items()}
        self.stats_pub = bus.publisher("channel/stats")
        self.settings_pub = bus.publisher("channel/settings")
        self.set_sub = bus.ring("channel/set", 16)
        self.set_q = bus.queryable("channel/set", 16)
        self.op_sub = bus.ring("operator", 16)
        self.events = bus.events(quiet=self.run_cfg.quiet)
        self.direction_of = {bus.key(name): d for d, name in _SOURCES.items()}
        bus.alive()
        if not self.run_cfg.quiet:
            say(
                "channel",
                f"ready: rig {bus.rig!r}, {s.run.rate_hz:g} Hz, loss {s.channel.loss.model}/"
                f"{s.channel.loss.apply}, delay {s.channel.delay_s:g} s, {sched}",
            )

    def start(self, epoch: Epoch, sched: str) -> int:
        """Serve the epoch, take packets from now on; returns the first tick."""
        bus, s = self.bus, self.scenario
        self.service = EpochService(bus, epoch, announce=False)
        self.watch = EpochWatch(bus, epoch)
        self.ticker = Ticker(epoch.epoch_ns, s.run.rate_hz, spin_us=0.0)
        self.core.prepare(self.ticker.current_tick())  # before the first packet, not in its callback
        # One subscriber for both sites' waves: zenoh-python gives each callback subscriber its own
        # Python thread, and two of them arriving together fought over the interpreter lock (measured:
        # relay CPU 42–49 % → 35–38 %, one-way p50 and p99 lower, docs/live.md).
        bus.subscribe("*/wave", self.on_wave)
        k = self.ticker.first_tick()
        check_not_past(self.run_cfg.duration_s, k * self.dt, bus.rig)
        self.events.emit(k * self.dt, "started", {"tick": k, "epoch_ns": epoch.epoch_ns, "scheduling": sched})
        return k

    def on_wave(self, sample: Any) -> None:
        """A site's wave (Zenoh's thread): through the loss stage; what is due goes out now."""
        direction = self.direction_of.get(str(sample.key_expr))
        if direction is None:  # some other */wave key: not ours
            return
        origin = send_time_ns(sample.attachment) or 0
        tick = self.ticker.current_tick()
        with self.lock:  # the payload is measured before it is copied out of Zenoh (check_wave)
            for d, payload, t0 in self.core.receive(direction, sample.payload, tick, origin):
                self.pubs[d].put(payload, t0 or None)
            if self.core.heap and self.core.heap[0].release < self.wake_before:
                self.woken.set()  # held, and due before the loop would wake: wake it

    def _sleep_until_housekeeping(self, k: int, stop: StopFlag) -> int:
        """Wake only when needed: at the start of each tick that has a held packet due (none without
        delay), releasing it, and every ``stats_every`` ticks, half a tick after the tick start (away
        from when the sites' packets arrive and their callbacks need the interpreter), for the rest.
        Returns that housekeeping tick (≥ k)."""
        core, ticker = self.core, self.ticker
        h = -(-k // self.stats_every) * self.stats_every
        while not stop:
            with self.lock:
                nxt = core.heap[0].release if core.heap and core.heap[0].release <= h else None
                self.wake_before = h + 1 if nxt is None else nxt
                self.woken.clear()
            if nxt is None:
                if ticker.sleep_until(h, self.woken, stop, phase=0.5):
                    break
                continue  # a packet due before h came in
            if ticker.sleep_until(nxt, self.woken, stop):
                with self.lock:
                    for d, payload, t0 in core.due(max(nxt, ticker.current_tick())):
                        self.pubs[d].put(payload, t0 or None)
        return h

    def _housekeeping(self, h: int) -> Epoch | None:
        """Tick ``h``'s work besides packets: due packets, stats, settings requests and broadcast,
        operator resets, the epoch (a new one to re-base on, or None), the counters' events."""
        core, lock, events, t = self.core, self.lock, self.events, h * self.dt
        with lock:
            for d, payload, t0 in core.due(h):
                self.pubs[d].put(payload, t0 or None)
            stats = core.stats(t)
        core.prefetch(lock)
        self.bus.check_links(t)
        self.stats_pub.put(encode(stats))
        # Settings, operator, epoch: between packets, applied from the next one on.
        for smp in self.set_sub.drain():
            self._apply(_decode_payload(smp.payload, SETTINGS_MAX_BYTES), t)

        self.set_q.serve(functools.partial(self._answer, t=t))
        if h // self.settings_every != self.last_settings:
            self.last_settings = h // self.settings_every
            self.settings_pub.put(encode(self.settings.message(t, True, "", None)))
        for smp in self.op_sub.drain():
            d_ = _decode_payload(smp.payload, self.op_max_bytes)
            if isinstance(d_, dict) and d_.get("kind") == "reset":
                with lock:
                    core.reset_ledger()
                events.emit(t, "ledger reset", None)
        self.service.poll()
        new_epoch = self.watch.poll()
        if new_epoch is not None:
            return new_epoch
        if core.late != self.reported_late and events.rate_limited(t, "late packets", {"count": core.late}):
            self.reported_late = core.late
        bad = core.bad + self.watch.bad
        if bad != self.reported_bad and events.rate_limited(t, "bad packets", {"count": bad, "reason": core.last_bad}):
            self.reported_bad = bad
        return None

    def _answer(self, query: Any, t: float) -> bytes:
        """The reply to a ``channel/set`` query: the settings after its request (in its payload)."""
        pl = query.payload
        return encode(self._apply(_decode_payload(pl, SETTINGS_MAX_BYTES) if pl is not None else None, t))

    def _apply(self, d: Any, t: float) -> ChannelSettings:
        return _apply(self.settings, self.core, self.lock, d, t, self.settings_pub, self.events)

    def _rebase(self, t: float, epoch: Epoch) -> int:
        """A new epoch (the master restarted): serve it, restart the channel; returns the first tick."""
        self.events.emit(t, "epoch changed", {"epoch_ns": epoch.epoch_ns})
        self.service.set_epoch(epoch)
        with self.lock:
            self.core.restart()
            self.ticker = Ticker(epoch.epoch_ns, self.scenario.run.rate_hz, spin_us=0.0)
        return self.ticker.first_tick()

    def loop(self, k: int, stop: StopFlag) -> None:
        """From tick ``k`` until stopped or the duration is reached."""
        duration = self.run_cfg.duration_s
        while not stop:
            h = self._sleep_until_housekeeping(k, stop)
            if stop:
                break
            t = h * self.dt
            if duration is not None and t >= duration:
                break
            new_epoch = self._housekeeping(h)
            if new_epoch is not None:
                k = self._rebase(t, new_epoch)
                continue
            k = max(h + 1, self.ticker.current_tick())  # a relay that fell behind just carries on

    def stopped(self) -> None:
        """The last stats (a log's then hold the run's totals) and the ``stopped`` event."""
        core = self.core
        with self.lock:
            core.settle()
            t = self.ticker.current_tick() * self.dt
            final = core.stats(t)
            summary = {
                "delivered": core.delivered,
                "dropped": core.dropped,
                "lost": core.lost,
                "bad": core.bad + self.watch.bad,
                "stale": core.stale,
                "late": core.late,
                "in_flight": len(core.heap),
                "energy": core.energy,
            }
        self.stats_pub.put(encode(final))
        self.events.emit(t, "stopped", summary)


def run(run: RelayRun) -> int:
    """The relay process: warm up, open the bus, wait for the rig's epoch, relay until stopped (0)."""
    node = RelayNode(run)
    s = node.scenario
    stop = StopFlag()
    _warm_up(s)
    set_timer_slack()
    sched = set_realtime(run.rt_priority)
    bus = Bus(run.bus, "channel")
    try:
        node.open(bus, sched)
        epoch = wait_for_epoch(bus, stop, s.run.rate_hz, s.n_joints, "channel", events=node.events)
        if epoch is None:
            return 0
        k = node.start(epoch, sched)
        node.loop(k, stop)
        node.stopped()
        wait_for_recorder(bus)  # its session open until the recorder has its last messages
        return 0
    finally:
        bus.close()


def _apply(
    settings: Settings, core: RelayCore, lock: threading.Lock, d: Any, t: float, pub: Any, events: Any
) -> ChannelSettings:
    if isinstance(d, _Invalid):
        ok, err, rid = False, d.why, None
    else:
        ok, err, rid = settings.change(d)
    if ok:
        ready = core.precompute(settings.scenario.channel)  # off the lock: the packets keep flowing
        with lock:
            core.reconfigure(settings.scenario.channel, ready)
    msg = settings.message(t, ok, err, rid)
    pub.put(encode(msg))
    detail = {
        "request": d if not isinstance(d, _Invalid) else None,
        "error": err,
        "loss": msgspec.structs.asdict(msg.loss),
        "delay_s": msg.delay_s,
        "jitter_s": msg.jitter_s,
    }
    if ok:
        events.emit(t, "settings changed", detail)
    else:  # every rejection is answered (reply, channel/settings); a flood of them is logged at 5 Hz
        settings.rejected += 1
        events.rate_limited(t, "settings rejected", detail | {"count": settings.rejected}, 0.2)
    return msg


def _warm_up(s: Scenario) -> None:
    """Run the per-packet path once on a throwaway core (numpy's first calls are slow)."""
    core = RelayCore(s.channel, s.run.seed, s.run.rate_hz, s.n_joints)
    pkt = encode(WavePacket(0, 0.0, [0.0] * s.n_joints))
    core.receive(TO_SLAVE, pkt, 0)
    core.prefetch()
    core.due(10)
