"""``teleop record --log PATH``: write every message of one rig (``teleop/<rig>/**``) to MCAP.

It also says, at 1 Hz on ``teleop/<rig>/recorder/status``, which file it writes and how many messages
it has written and lost (``{"t", "path", "writing", "messages", "bad", "lost"}``). A file that cannot
be written (disk full, an I/O error) ends it: a ``log write failed`` event, a last status with
``writing`` false and the ``error``, and one line on stderr naming the file for ``teleop recover``.
A file another writer holds (its lock, :mod:`teleop.shared.log.mcaplog`) is refused in one line, untouched.

Loss (:class:`teleop.recorder.node.LossCount`): messages the rig's publishers put that never reached the
file are counted per topic, said in the status (``lost``) and as ``recorder lost messages`` events
(at most one every 5 s, while the count grows), written into the log (the ``recorder`` metadata
record), and in its end line — ``wrote N messages on K topics to PATH; LOST M (master/state: k, …)``
— with exit status 3 (``EXIT_LOST``). Ticks a site put after the last one that arrived show no
gap: they are counted from the site's ``stopped`` event (its last tick), or, without it, said as a
topic that went silent with its end unknown (also exit 3). On a stop it first goes on writing what
is still arriving until it has caught up (a message sent after the stop), nothing came for
``DRAIN_IDLE_S``, or ``--drain-s`` passed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from teleop.shared.core.messages import UNSET, RecorderStatus, encode
from teleop.shared.runtime.recorder_ack import KEY as ACK_KEY
from teleop.shared.runtime.recorder_ack import ack_payload

if TYPE_CHECKING:
    from teleop.recorder.node import Recorder
    from teleop.shared.runtime.bus import Bus
    from teleop.shared.runtime.events import Events
    from teleop.shared.runtime.pubsub import Publisher, RingQueryable, RingSubscriber
    from teleop.shared.runtime.scenario_topic import ScenarioQuery
    from teleop.shared.runtime.signals import StopFlag

EXIT_LOST = 3  # the recording is finished and readable, but messages put on the bus are not in it
RING = 1 << 16  # samples held between two takes: ~10 s of a 1 kHz rig
DRAIN_IDLE_S = 0.3  # at a stop, nothing arriving for this long: nothing is left to write
LOST_EVENT_S = 5.0  # at most one `recorder lost messages` event per this


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.shared.runtime.session import add_zenoh_arguments

    g = p.add_mutually_exclusive_group()
    g.add_argument("--log", metavar="PATH", help="the MCAP file to write")
    g.add_argument("--out", metavar="DIR", help="write DIR/<rig>-<YYYYmmdd-HHMMSS>.mcap (default DIR: runs)")
    p.add_argument(
        "--flush-s",
        type=float,
        default=0.5,
        metavar="S",
        help="close and write the open chunk at least this often (default 0.5)",
    )
    p.add_argument(
        "--drain-s",
        type=float,
        default=5.0,
        metavar="S",
        help="on a stop, go on writing what is still arriving for at most S s (default 5)",
    )
    p.add_argument("--ring", type=int, default=RING, help=argparse.SUPPRESS)  # tests: a ring that overflows
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr (a loss is still said)")
    add_zenoh_arguments(p)


def log_path(args: argparse.Namespace) -> Path:
    if args.log:
        return Path(args.log)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(args.out or "runs") / f"{args.rig}-{stamp}.mcap"


def run(args: argparse.Namespace) -> int:
    from teleop.recorder.node import Recorder
    from teleop.shared.core.errors import UserError
    from teleop.shared.log.mcaplog import LogBusy, log_writer_of
    from teleop.shared.runtime.bus import Bus
    from teleop.shared.runtime.events import say
    from teleop.shared.runtime.session import BusSettings, check_rig
    from teleop.shared.runtime.signals import StopFlag

    check_rig(args.rig)
    if not 0 < args.flush_s <= 1.0:
        raise UserError(f"--flush-s {args.flush_s}: must be in (0, 1]")
    if not 0 <= args.drain_s <= 60.0:
        raise UserError(f"--drain-s {args.drain_s}: must be in [0, 60]")
    if not 1 <= args.ring <= 1 << 24:
        raise UserError(f"--ring {args.ring}: must be in [1, {1 << 24}]")
    path = log_path(args)
    busy = log_writer_of(path)
    if busy is not None:  # before the bus too: one line, the file untouched
        raise UserError(f"{path}: is being written by {busy}; refusing to write it too")
    stop = StopFlag()
    bus = Bus(BusSettings.of(args), "recorder")  # first: a bus that cannot open must not cost an existing file
    try:
        rec = Recorder(
            path,
            metadata={"source": "teleop record", "rig": args.rig, "started_ns": str(time.time_ns())},
            flush_s=args.flush_s,
        )
    except LogBusy as e:
        bus.close()
        raise UserError(str(e)) from None
    except OSError as e:
        bus.close()
        raise UserError(f"cannot write {path}: {e}") from None
    failed: OSError | None = None  # the file could not be written (disk full, I/O error)
    problem: str | None = None  # the file was deleted, moved or replaced while being written
    try:
        sub = bus.ring("**", args.ring)
        ack = bus.queryable(ACK_KEY)  # the sources whose `stopped` is written (shared/runtime/recorder_ack.py)
        events = bus.events(quiet=args.quiet)
        status = bus.publisher("recorder/status")
        bus.alive()
        if not args.quiet:
            say("recorder", f"recording teleop/{args.rig}/** to {path}")
        try:
            problem = _record(rec, sub, ack, stop, events, status, path, bus)
            _drain(rec, sub, ack, args.drain_s)
            rec.tail(time.time_ns())
        except OSError as e:
            failed = e
            error, written = e.strerror or str(e), sum(rec.counts.values())
            detail = {"path": str(path), "error": error, "messages": written}
            status.put(
                encode(
                    RecorderStatus(
                        t=rec.rig_time(),
                        path=str(path),
                        writing=False,
                        messages=written,
                        error=error,
                    )
                )
            )
            events.emit(rec.rig_time(), "log write failed", detail, echo=False)
        sub.undeclare()
    finally:
        try:
            rec.close()
        except OSError as e:  # finishing the file hit the same wall
            failed = failed or e
        finally:
            bus.close()
    total = sum(rec.counts.values())
    if failed is not None:
        raise UserError(
            f"{path}: cannot write: {failed.strerror or failed} after {total} messages; the file holds what "
            f"was flushed before (teleop recover {path} -o FIXED.mcap)"
        )
    if problem == "deleted":
        raise UserError(f"{path}: was deleted while recording; the {total} messages written to it are lost")
    if problem is not None:
        raise UserError(
            f"{path}: was moved or replaced while recording; the {total} messages went to the moved file, not to "
            f"what {path} is now"
        )
    lost = rec.loss.total
    if not args.quiet or lost or rec.silent:
        say(
            "recorder",
            f"wrote {total} messages on {len(rec.counts)} topics to {path}"
            + (f"; dropped {sum(rec.bad.values())} non-JSON payloads" if rec.bad else "")
            + (f"; LOST {lost} ({rec.loss.text()})" if lost else "")
            + (f"; went silent with no stopped event, end unknown: {rec.silent_text()}" if rec.silent else ""),
        )
    return EXIT_LOST if lost or rec.silent else 0


def _drain(rec: Recorder, sub: RingSubscriber, ack: RingQueryable, drain_s: float) -> None:
    """After a stop: write what is still arriving until caught up (a message sent after the stop was
    taken; this process sends nothing meanwhile), nothing came for ``DRAIN_IDLE_S``, or ``drain_s``
    passed."""
    stop_ns = time.time_ns()
    now = time.monotonic()
    deadline = now + drain_s
    idle_since = now
    while True:
        if rec.pump(sub.drain()):
            idle_since = time.monotonic()
        _answer(ack, rec)
        now = time.monotonic()
        if rec.newest_ns >= stop_ns or now - idle_since >= DRAIN_IDLE_S or now >= deadline:
            return
        time.sleep(0.005)


def _answer(ack: RingQueryable, rec: Recorder) -> None:
    """Answer ``recorder/ack`` queries: the sources whose ``stopped`` event is written."""
    ack.serve(lambda q: ack_payload(rec.stopped_seen))


class _ScenarioAsk:
    """A recorder started after the master missed its scenario put: once the rig's epoch has gone by
    and no scenario came, it asks the master for it (one ``get``, polled, :mod:`teleop.shared.runtime.scenario_topic`);
    it asks again at most every ``retry_s`` while none has come (a master that starts later)."""

    def __init__(self, bus: Bus, retry_s: float = 5.0) -> None:
        self._bus = bus
        self._retry_s = retry_s
        self._query: ScenarioQuery | None = None
        self._next = 0.0

    def poll(self, rec: Recorder) -> None:
        from teleop.shared.runtime.scenario_topic import ScenarioQuery

        if rec.scenario_fields is not None or rec.epoch_ns is None:
            return
        if self._query is None or self._query.done:
            if time.monotonic() < self._next:
                return
            self._next = time.monotonic() + self._retry_s
            self._query = ScenarioQuery(self._bus)
        data = self._query.poll()
        if data is not None:
            rec.take_scenario(data, time.time_ns())


def _record(
    rec: Recorder,
    sub: RingSubscriber,
    ack: RingQueryable,
    stop: StopFlag,
    events: Events,
    status: Publisher,
    path: Path,
    bus: Bus,
) -> str | None:
    """The recording loop, until a stop: drain the ring into the file, status at 1 Hz, bad payloads
    and lost messages as rate-limited events. Returns what happened to the file's path, if anything (checked at 1 Hz:
    deleted, or moved or replaced; said once as a ``log file lost`` event)."""
    reported = reported_lost = 0
    next_status = 0.0
    problem: str | None = None
    ask = _ScenarioAsk(bus)
    while not stop.wait(0.005):
        rec.pump(sub.drain())
        _answer(ack, rec)
        ask.poll(rec)
        if time.monotonic() >= next_status:  # 1 Hz, for the dashboard: which file, how much
            next_status = time.monotonic() + 1.0
            bus.check_links(rec.rig_time())
            if problem is None:
                problem = rec.path_problem()
                if problem is not None:
                    events.emit(rec.rig_time(), "log file lost", {"path": str(path), "what": problem})
            status.put(
                encode(
                    RecorderStatus(
                        t=rec.rig_time(),
                        path=str(path.resolve()),
                        writing=True,
                        messages=sum(rec.counts.values()),
                        bad=sum(rec.bad.values()),
                        lost=rec.loss.total,
                        error=f"the log file was {problem}" if problem else UNSET,
                    )
                )
            )
        n_bad = sum(rec.bad.values())
        if n_bad != reported and events.rate_limited(
            rec.rig_time(), "bad payloads", {"count": n_bad, "topics": dict(rec.bad)}
        ):
            reported = n_bad
        lost = rec.loss.total
        if lost != reported_lost and events.rate_limited(
            rec.rig_time(), "recorder lost messages", {"lost": lost, "topics": rec.loss.by_topic()}, LOST_EVENT_S
        ):
            reported_lost = lost
    return problem or rec.path_problem()
