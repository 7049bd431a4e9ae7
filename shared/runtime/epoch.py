"""One rig time axis: the epoch protocol.

The epoch is the wall-clock time (ns since the Unix epoch) of rig time t = 0. Tick k of every process
of the rig is due at ``epoch_ns + k / rate_hz`` (:mod:`teleop.shared.runtime.ticker`), so all of them agree on t and on
``seq`` = k, whichever host they run on and in whichever order they start. Hosts need synchronised
wall clocks (NTP/PTP); on one host they share the clock.

Protocol on ``teleop/<rig>/epoch`` (payload ``{"epoch_ns", "rate_hz", "n_joints"}``):

- Every process that follows an epoch serves it: a queryable on the key answers with it. The master
  also puts it at 1 Hz.
- The master, when it starts, first asks (a ``get`` with a short timeout). If anyone answers — a
  slave, a relay, a recorder-less rig that kept running — it re-uses that epoch: a restarted master
  joins the running rig at the current tick and its ``seq`` keeps increasing, so receivers accept its
  packets at once. If nobody answers it starts a new rig: epoch = now + ``start_delay_s`` (default 1 s),
  so the others have time to hear it before t = 0, and announces it at once.
- The slave and the relay wait for the epoch (a subscriber plus a ``get`` every second; they report
  "waiting for master" every few seconds), then join at the current tick (tick 0 if they were waiting
  before t = 0). Because followers serve the epoch too, a restarted relay or slave picks it up even while
  the master is down.
- A follower that hears a different epoch announced twice (the whole rig restarted, or a master came
  back after everyone forgot the old one) re-bases onto it and says so on ``teleop/<rig>/events``.
  Epochs more than 30 days old or more than 60 s ahead are ignored.
- A rate or joint count that differs from the process's own scenario is an error (exit 2): two
  scenarios on one rig cannot share ticks.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import zenoh

from teleop.shared.core.errors import UserError
from teleop.shared.core.messages import Epoch as EpochMessage
from teleop.shared.core.messages import encode
from teleop.shared.core.numbers import finite_float
from teleop.shared.runtime.bus import Bus
from teleop.shared.runtime.events import Events, say
from teleop.shared.runtime.pubsub import Publisher, RingQueryable, RingSubscriber
from teleop.shared.runtime.rig_watch import watch_tokens
from teleop.shared.runtime.signals import StopFlag

__all__ = [
    "Epoch",
    "EpochService",
    "EpochWatch",
    "check_not_past",
    "parse_epoch",
    "resolve_master_epoch",
    "wait_for_epoch",
]


@dataclass(frozen=True)
class Epoch:
    epoch_ns: int
    rate_hz: float
    n_joints: int

    def to_bytes(self) -> bytes:
        return encode(EpochMessage(self.epoch_ns, self.rate_hz, self.n_joints))

    def t_now(self) -> float:
        """Rig time now (s) by this host's wall clock."""
        return (time.time_ns() - self.epoch_ns) / 1e9

    def plausible(self, now_ns: int | None = None) -> bool:
        """Within 30 days before now and 60 s after it (an epoch from 1970 is a forgery or a bug)."""
        now = time.time_ns() if now_ns is None else now_ns
        return now - 30 * 86400 * 10**9 < self.epoch_ns < now + 60 * 10**9

    def check(self, rate_hz: float, n_joints: int, rig: str) -> None:
        if abs(self.rate_hz - rate_hz) > 1e-9 * rate_hz or self.n_joints != n_joints:
            raise UserError(
                f"rig {rig!r} runs at {self.rate_hz:g} Hz with {self.n_joints} joint(s); this scenario has "
                f"{rate_hz:g} Hz and {n_joints} joint(s) (stop the rig or use another --rig)"
            )


MAX_JOINTS = 16  # the robots have 1 or 2; more in an epoch message is garbage


def parse_epoch(data: bytes) -> Epoch | None:
    """A valid epoch message, or None (malformed, wrong types, non-finite or non-positive values)."""
    try:
        d: Any = msgspec.json.decode(data)
    except (msgspec.DecodeError, RecursionError):
        return None
    if not isinstance(d, dict):
        return None
    e, r, n = d.get("epoch_ns"), d.get("rate_hz"), d.get("n_joints")
    if not isinstance(e, int) or isinstance(e, bool) or e <= 0:
        return None
    rf = finite_float(r)
    if rf is None or rf <= 0:
        return None
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_JOINTS:
        return None
    return Epoch(epoch_ns=e, rate_hz=rf, n_joints=n)


def _query(bus: Bus, timeout_s: float) -> list[Epoch]:
    out = []
    # Every process's answer (Zenoh's default consolidation would keep one of them: no vote).
    for reply in bus.session.get(bus.key("epoch"), timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            ep = parse_epoch(reply.ok.payload.to_bytes())
            if ep is not None and ep.plausible():
                out.append(ep)
    return out


def _pick(epochs: list[Epoch]) -> Epoch:
    """The epoch most processes follow (ties: the newest)."""
    votes = Counter(epochs)
    return max(votes, key=lambda e: (votes[e], e.epoch_ns))


def wait_for_roles(
    bus: Bus, roles: Sequence[str], stop: StopFlag, report: Callable[[str], None] | None, report_every_s: float = 5.0
) -> bool:
    """Block until each of ``roles`` has a live ``alive/<role>`` token on the bus (True), or until
    ``stop`` (False). ``report`` is told what is still missing, at once and every ``report_every_s``."""
    if not roles:
        return True
    alive: set[str] = set()
    sub = watch_tokens(bus.session, bus.key("alive/*"), lambda role, up: alive.add(role) if up else alive.discard(role))
    try:
        said = -report_every_s
        while missing := [r for r in roles if r not in alive]:
            now = time.monotonic()
            if report is not None and now - said >= report_every_s:
                report(f"waiting for {', '.join(missing)} before starting the rig")
                said = now
            if stop.wait(0.05):
                return False
        return True
    finally:
        sub.undeclare()


def resolve_master_epoch(
    bus: Bus, rate_hz: float, n_joints: int, start_delay_s: float, query_timeout_s: float = 1.0
) -> tuple[Epoch, bool]:
    """(epoch, re-used?): the running rig's epoch if anyone serves one, else a new one."""
    found = _query(bus, query_timeout_s)
    if found:
        ep = _pick(found)
        ep.check(rate_hz, n_joints, bus.rig)
        return ep, True
    return Epoch(epoch_ns=time.time_ns() + round(start_delay_s * 1e9), rate_hz=rate_hz, n_joints=n_joints), False


def wait_for_epoch(
    bus: Bus,
    stop: StopFlag,
    rate_hz: float,
    n_joints: int,
    role: str,
    report_every_s: float = 3.0,
    events: Events | None = None,
) -> Epoch | None:
    """Block (polling, signal-aware) until an epoch is heard; None if stopped first. Every
    ``report_every_s`` it says that it waits, on stderr and (with ``events``) as a ``waiting for
    master`` event (t = 0: there is no rig time yet), so a dashboard can tell waiting from hung."""
    sub = RingSubscriber(bus.session, bus.key("epoch"), 4)
    try:
        t0 = last_report = time.monotonic()
        while not stop:
            for s in sub.drain():
                ep = parse_epoch(s.payload.to_bytes())
                if ep is not None and ep.plausible():
                    ep.check(rate_hz, n_joints, bus.rig)
                    return ep
            found = _query(bus, 0.5)
            if found:
                ep = _pick(found)
                ep.check(rate_hz, n_joints, bus.rig)
                return ep
            bus.check_links()
            now = time.monotonic()
            if now - last_report >= report_every_s:
                why = bus.unlinked()
                if events is None or not events.quiet:  # --quiet: no status lines
                    say(role, f"waiting for master (rig {bus.rig!r}, {now - t0:.0f} s" + (f"; {why})" if why else ")"))
                if events is not None:
                    detail = {"waited_s": round(now - t0, 1)} | ({"why": why} if why else {})
                    events.emit(0.0, "waiting for master", detail, echo=False)
                last_report = now
            stop.wait(0.1)
        return None
    finally:
        sub.undeclare()


def check_not_past(duration_s: float | None, t: float, rig: str) -> None:
    """A process joining a rig that is already past its ``--duration`` would run no tick and exit 0
    as if it had: say so instead (one line, exit 2)."""
    if duration_s is not None and t >= duration_s:
        from teleop.shared.core.errors import UserError

        raise UserError(f"rig {rig!r} is at t = {t:.3f} s, past --duration {duration_s:g}: there is nothing to run")


class EpochService:
    """Serves the epoch this process follows (queryable), and as master also puts it at 1 Hz. Poll
    it from the loop; it costs a non-blocking ring read per call."""

    def __init__(self, bus: Bus, epoch: Epoch, announce: bool, period_s: float = 1.0) -> None:
        self.epoch = epoch
        self._payload = epoch.to_bytes()
        self._q: RingQueryable = bus.queryable("epoch", 8)
        self._pub: Publisher | None = bus.publisher("epoch") if announce else None
        self._period_ns = int(period_s * 1e9)
        self._next_ns = 0
        if self._pub is not None:
            self._pub.put(self._payload)
            self._next_ns = time.monotonic_ns() + self._period_ns

    def set_epoch(self, epoch: Epoch) -> None:
        self.epoch = epoch
        self._payload = epoch.to_bytes()

    def poll(self) -> None:
        self._q.serve(lambda q: self._payload)
        if self._pub is not None:
            now = time.monotonic_ns()
            if now >= self._next_ns:
                self._pub.put(self._payload)
                self._next_ns = now + self._period_ns


class EpochWatch:
    """A follower's view of announcements while it runs: ``poll()`` returns a new epoch once it has been
    announced twice (a single stray message does not re-base a running rig); malformed, implausible or
    mismatching (rate, joints) announcements are counted in ``bad``."""

    def __init__(self, bus: Bus, epoch: Epoch) -> None:
        self.epoch = epoch
        self.bad = 0
        self._candidate: Epoch | None = None
        self._sub = bus.ring("epoch", 4)

    def poll(self) -> Epoch | None:
        for s in self._sub.drain():
            ep = parse_epoch(s.payload.to_bytes())
            if (
                ep is None
                or not ep.plausible()
                or ep.n_joints != self.epoch.n_joints
                or ep.rate_hz != self.epoch.rate_hz
            ):
                self.bad += 1
            elif ep == self.epoch:
                self._candidate = None
            elif ep == self._candidate:
                self.epoch, self._candidate = ep, None
                return ep
            else:
                self._candidate = ep
        return None
