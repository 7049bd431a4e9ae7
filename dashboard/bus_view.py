"""The dashboard's view of one rig on the bus: subscribe, keep the newest values, never block anyone.

Every high-rate topic (states and the channel's outputs at the control rate) goes into a zenoh
``RingChannel``: zenoh's own thread pushes without taking the GIL and drops the oldest samples if the
dashboard falls behind, so a slow browser or a busy dashboard can never push back on a publisher.
:meth:`RigView.poll` drains them (and channel/stats, ~100 Hz) once per frame (30 Hz), turning 1 kHz in
into one frame out. Only the liveliness tokens use a Python callback (a handful per run).

Nothing here times the bus against the dashboard's own clock: a thread that wakes at 30 Hz measures its
own scheduling, not the rig. The timing figures come from the sites: ``late_us`` and ``rx_age_us`` in
their states, and the loop rate from their states' seq over their own put stamps.

The dashboard only *writes* ``channel/set`` and ``operator`` (docs/contract.md), through
:meth:`RigView.publish`; it never touches a control loop's state.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import msgspec
import numpy as np

from teleop.dashboard.model import ImpliedMaster, Percentile, RigInfo, slave_received_wave
from teleop.shared.core.messages import ChannelStats, SiteState, WavePacket, encode, lenient
from teleop.shared.core.numbers import finite_float
from teleop.shared.runtime.epoch import MAX_JOINTS, parse_epoch
from teleop.shared.runtime.stamps import send_time_ns

__all__ = ["RigView", "SiteView", "State"]

STALE_S = 1.0  # no data for this long: the rig is stopped, not just slow


# The contract's messages (teleop.shared.core.messages), read leniently: anyone can put on an open bus
# and a replayed log may predate a field, so a missing field takes the value shown for "unknown".
State: Any = lenient(
    SiteState,
    "State",
    {"qd": [], "r": [], "tau": [], "f_ext": [], "x": [], "stored": 0.0, "seq": -1, "late_us": 0.0}
    | {"rx_age_us": -1.0, "rx_seq": -1, "peer": "ok"},
)
Stats: Any = lenient(
    ChannelStats,
    "Stats",
    {"L_to_master": 1.0, "lost": 0, "model": "", "apply": "", "rate": 0.0, "period_s": 0.0, "delay_s": 0.0}
    | {"in_flight": 0},
)


_state_dec = msgspec.json.Decoder(State)
_stats_dec = msgspec.json.Decoder(Stats)
_wave_dec = msgspec.json.Decoder(WavePacket)  # channel/to_slave: its L is not needed
_any_dec = msgspec.json.Decoder()


@dataclass
class SiteView:
    """What the status panel shows about one site (master or slave)."""

    latest: Any = None  # the newest State
    late_us: Percentile = field(default_factory=lambda: Percentile(3000))
    rx_age_us: Percentile = field(default_factory=lambda: Percentile(3000))
    # (when the site put it, s, seq) of the newest state of each frame; the put's stamp, not the arrival
    ticks: deque[tuple[float, int]] = field(default_factory=lambda: deque(maxlen=64))
    count: int = 0
    last_rx: float = -1.0  # monotonic time of its newest state

    def clear(self) -> None:
        self.latest = None
        self.last_rx = -1.0
        self.late_us.clear()
        self.rx_age_us.clear()
        self.ticks.clear()

    def fresh(self, now: float) -> bool:
        """A state arrived within STALE_S (a site that stopped is not shown as running)."""
        return self.last_rx >= 0 and now - self.last_rx < STALE_S

    def loop_rate_hz(self) -> float | None:
        """Ticks per wall-clock second over the last ~2 s: seq deltas over the site's own put stamps
        (arrival times would add the dashboard's 30 Hz frame jitter: 1119 Hz for a 1 kHz site)."""
        if len(self.ticks) < 2:
            return None
        t1, s1 = self.ticks[-1]
        t0, s0 = self.ticks[0]
        for t0, s0 in self.ticks:  # noqa: B007 - the first sample within 2 s is wanted
            if t1 - t0 <= 2.0:
                break
        return (s1 - s0) / (t1 - t0) if t1 > t0 else None


class RigView:
    """Subscriptions for ``teleop/<rig>/**`` and the values derived from them."""

    def __init__(self, session: Any, rig: str, info: RigInfo | None = None) -> None:
        from teleop.shared.runtime.pubsub import RingSubscriber
        from teleop.shared.runtime.rig_watch import watch_tokens

        self.session = session
        self.rig = rig
        self.prefix = f"teleop/{rig}"
        self.fixed_info = info
        self.info = info or RigInfo.guess(1)
        self.master = SiteView()
        self.slave = SiteView()
        self.ghost = ImpliedMaster(self.info)
        self.stats: Any = None  # the newest Stats
        self.stats_prev: Any = None
        self.settings: dict[str, Any] | None = None
        # The relay's recent answers to requests (settings messages with an ``id``), any dashboard's:
        # kept apart from its 1 Hz broadcast, which would otherwise hide them before a frame looks.
        self.replies: deque[dict[str, Any]] = deque(maxlen=16)
        self.epoch: dict[str, Any] | None = None
        self.recorder: dict[str, Any] | None = None
        self.events: deque[dict[str, Any]] = deque(maxlen=6)
        self.bad = 0
        self.seen_any = False
        self.last_data = -1.0  # monotonic time of the newest state of either site
        self.mismatched: tuple[int, float] | None = None  # (joints, when) of states unlike the robot drawn
        self.run_changed = False  # set when a new epoch or model appears; the app rebuilds and clears
        self._lock = threading.Lock()
        self._alive: set[str] = set()

        def ring(name: str, n: int) -> RingSubscriber:
            return RingSubscriber(session, f"{self.prefix}/{name}", n)

        # With the scenario known, the ghost's input is recovered from slave/state
        # (teleop.dashboard.model.slave_received_wave); otherwise it takes every channel/to_slave packet.
        self.ghost_from_states = info is not None and info.p_slave is not None
        self._subs: dict[str, RingSubscriber] = {
            "master/state": ring("master/state", 4096),
            "slave/state": ring("slave/state", 4096),
            "channel/settings": ring("channel/settings", 16),
            "epoch": ring("epoch", 8),
            "events": ring("events", 64),
            "recorder/status": ring("recorder/status", 16),
            "channel/stats": ring("channel/stats", 512),
        }
        if not self.ghost_from_states:
            self._subs["channel/to_slave"] = ring("channel/to_slave", 4096)
        else:  # load the compiled feedback law now, not in the first frame with data (~0.3 s)
            z = [0.0] * self.info.n_joints
            slave_received_wave(self.info, z, z, z, z)
        self._cb_subs = [
            watch_tokens(session, f"{self.prefix}/alive/**", self._on_alive),
        ]
        self._token = session.liveliness().declare_token(f"{self.prefix}/alive/dashboard")

    # ------------------------------------------------------------ callbacks (zenoh threads)

    def _on_alive(self, role: str, present: bool) -> None:
        with self._lock:
            if present:
                self._alive.add(role)
            else:
                self._alive.discard(role)

    # ------------------------------------------------------------ frame work (app thread)

    @property
    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def publish(self, name: str, payload: dict[str, Any]) -> None:
        """Put one of the two topics the dashboard may write: ``channel/set`` or ``operator``."""
        assert name in ("channel/set", "operator"), name
        from teleop.shared.runtime.pubsub import JSON

        self.session.put(f"{self.prefix}/{name}", encode(payload), encoding=JSON)

    def _drain(self, name: str) -> list[bytes]:
        return [data for data, _ in self._drain_stamped(name)]

    def _drain_stamped(self, name: str) -> list[tuple[bytes, int | None]]:
        """Everything queued on ``name``: (payload, the sender's put stamp in wall-clock ns or None)."""
        return [(s.payload.to_bytes(), send_time_ns(s.attachment)) for s in self._subs[name].drain()]

    def _site(
        self, site: SiteView, raw: list[tuple[bytes, int | None]], now: float, ghost: ImpliedMaster | None = None
    ) -> int:
        """Take a site's states; returns the joint count of states of another robot than the one drawn
        (0 if none came)."""
        n = self.info.n_joints
        other = 0
        put_s = now  # a state put without our stamp (not through teleop.shared.runtime.bus): its arrival
        for data, sent_ns in raw:
            try:
                st = _state_dec.decode(data)
            except (msgspec.DecodeError, RecursionError):
                self.bad += 1
                continue
            sizes = {len(v) for v in (st.qd, st.r, st.tau, st.f_ext, st.x) if v}
            if not 1 <= len(st.q) <= MAX_JOINTS or not sizes <= {len(st.q)}:
                self.bad += 1  # vectors of different lengths: not a state any robot makes
                continue
            if len(st.q) != n:  # a consistent state of another robot than the one drawn
                other = len(st.q)
                continue
            if ghost is not None and ghost.started and len(st.q) == len(st.qd) == len(st.r) == len(st.tau) == n:
                ghost.feed(st.t, slave_received_wave(self.info, st.q, st.qd, st.r, st.tau))
            site.latest = st
            put_s = now if sent_ns is None else sent_ns / 1e9
            site.last_rx = now
            site.count += 1
            site.late_us.add(st.late_us)
            if st.rx_age_us >= 0:
                site.rx_age_us.add(st.rx_age_us)
        if site.latest is not None and raw:
            site.ticks.append((put_s, site.latest.seq if site.latest.seq >= 0 else site.count))
        return other

    def _new_run(self) -> None:
        self.master.clear()
        self.slave.clear()
        self.stats = self.stats_prev = None
        self.events.clear()  # their t is the old run's time
        self.ghost = ImpliedMaster(self.info)
        self.run_changed = True

    def poll(self, now: float | None = None) -> None:
        """Drain everything that arrived since the last frame."""
        now = time.monotonic() if now is None else now
        for data in self._drain("epoch"):
            parsed = parse_epoch(data)  # the sites' own check: a garbage epoch changes nothing here
            if parsed is None:
                self.bad += 1
                continue
            ep = {"epoch_ns": parsed.epoch_ns, "rate_hz": parsed.rate_hz, "n_joints": parsed.n_joints}
            if self.epoch is None or ep["epoch_ns"] != self.epoch.get("epoch_ns"):
                self.epoch = ep
                if self.fixed_info is None:
                    self.info = RigInfo.guess(parsed.n_joints, parsed.rate_hz)
                else:  # the epoch's rate is the rig's; the scenario file may predate a --set
                    self.info = replace(self.fixed_info, rate_hz=parsed.rate_hz)
                self._new_run()
            self.epoch = ep
        for name, sink in (("channel/settings", "settings"), ("recorder/status", "recorder")):
            for data in self._drain(name):
                try:
                    d = _any_dec.decode(data)
                except (msgspec.DecodeError, RecursionError):
                    self.bad += 1
                    continue
                if isinstance(d, dict):
                    setattr(self, sink, d)
                    if sink == "settings" and d.get("id"):
                        self.replies.append(d)
        for data in self._drain("events"):
            try:
                ev = _any_dec.decode(data)
            except (msgspec.DecodeError, RecursionError):
                self.bad += 1
                continue
            if not isinstance(ev, dict) or finite_float(ev.get("t")) is None:
                self.bad += 1
                continue
            detail = ev.get("detail")
            kind = detail.get("kind") if ev.get("event") == "operator" and isinstance(detail, dict) else None
            if kind == "reset":  # both sites return to q0: so does the slave's picture of the master
                self.ghost = ImpliedMaster(self.info)
                if len(self.info.q0_m) == self.info.n_joints:
                    self.ghost.reset(self.info.q0_m)
            if kind != "handle":  # the master logs every hand move; the panel lists the other events
                self.events.append(ev)

        m_raw = self._drain_stamped("master/state")
        s_raw = self._drain_stamped("slave/state")
        w_raw = [] if self.ghost_from_states else self._drain("channel/to_slave")
        if not self.ghost.started and self.master.latest is not None:
            self.ghost.reset(self.master.latest.q)
        other = self._site(self.master, m_raw, now)
        other = self._site(self.slave, s_raw, now, self.ghost if self.ghost_from_states else None) or other

        stats_raw = self._drain("channel/stats")
        for data in stats_raw:
            try:
                st = _stats_dec.decode(data)
            except (msgspec.DecodeError, RecursionError):
                self.bad += 1
                continue
            if self.stats_prev is None:
                self.stats_prev = st
            self.stats = st

        if not self.ghost.started and self.master.latest is not None:
            self.ghost.reset(self.master.latest.q)
        if self.ghost.started:  # the fallback path: packets, on the sender's time axis
            for data in w_raw:
                try:
                    w = _wave_dec.decode(data)
                except (msgspec.DecodeError, RecursionError):
                    self.bad += 1
                    continue
                if len(w.wave) == self.info.n_joints:
                    self.ghost.feed(w.t, w.wave)

        if other and self.fixed_info is None:
            # No scenario given: draw the robot the states describe (the epoch's n_joints came later).
            self.info = RigInfo.guess(other, self.info.rate_hz)
            self._new_run()
        elif other:  # a scenario that is not this rig's: said in the status panel
            self.mismatched = (other, now)
        if self.master.fresh(now) or self.slave.fresh(now):
            self.last_data = max(self.master.last_rx, self.slave.last_rx)
            self.seen_any = True
        elif stats_raw or w_raw:
            self.seen_any = True  # the relay is up; the sites are not (yet)

    def take_frame_stats(self) -> tuple[int, int]:
        """(delivered, dropped) since the previous call (for the loss flash and the chart shading)."""
        if self.stats is None or self.stats_prev is None:
            return 0, 0
        d = self.stats.delivered - self.stats_prev.delivered, self.stats.dropped - self.stats_prev.dropped
        self.stats_prev = self.stats
        if d[0] < 0 or d[1] < 0:  # counters reset (operator reset, new run)
            return 0, 0
        return d

    def status(self, now: float | None = None) -> str:
        """``waiting`` (nothing seen yet), ``live`` (data within STALE_S), or ``stopped``."""
        now = time.monotonic() if now is None else now
        if not self.seen_any:
            return "waiting"
        return "live" if now - self.last_data < STALE_S else "stopped"

    def ghost_q(self) -> np.ndarray | None:
        return self.ghost.q if self.ghost.started else None

    def close(self) -> None:
        for s in (*self._subs.values(), *self._cb_subs):
            s.undeclare()
        self._token.undeclare()
