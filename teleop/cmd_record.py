"""``teleop record --log PATH``: write every message of one rig (``teleop/<rig>/**``) to MCAP.

It also says, at 1 Hz on ``teleop/<rig>/recorder/status``, which file it writes and how many messages
it has written (``{"t", "path", "writing", "messages", "bad"}``). A file that cannot be written (disk
full, an I/O error) ends it: a ``log write failed`` event, a last status with ``writing`` false and the
``error``, and one line on stderr naming the file for ``teleop recover``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shared.bus import Bus, Events, Publisher, RingSubscriber, StopFlag
    from teleop.recorder import Recorder


def add_arguments(p: argparse.ArgumentParser) -> None:
    from shared.bus import add_zenoh_arguments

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
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    add_zenoh_arguments(p)


RING = 1 << 16  # samples held between two takes: ~10 s of a 1 kHz rig


def log_path(args: argparse.Namespace) -> Path:
    if args.log:
        return Path(args.log)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(args.out or "runs") / f"{args.rig}-{stamp}.mcap"


def run(args: argparse.Namespace) -> int:
    from shared.bus import Bus, StopFlag, check_rig, say
    from teleop.errors import UserError
    from teleop.recorder import Recorder

    check_rig(args.rig)
    if not 0 < args.flush_s <= 1.0:
        raise UserError(f"--flush-s {args.flush_s}: must be in (0, 1]")
    path = log_path(args)
    stop = StopFlag()
    bus = Bus(args, "recorder")  # first: a bus that cannot open must not cost an existing file
    try:
        rec = Recorder(
            path,
            metadata={"source": "teleop record", "rig": args.rig, "started_ns": str(time.time_ns())},
            flush_s=args.flush_s,
        )
    except OSError as e:
        bus.close()
        raise UserError(f"cannot write {path}: {e}") from None
    failed: OSError | None = None  # the file could not be written (disk full, I/O error)
    problem: str | None = None  # the file was deleted, moved or replaced while being written
    try:
        sub = bus.ring("**", RING)
        events = bus.events(quiet=args.quiet)
        status = bus.publisher("recorder/status")
        bus.alive()
        if not args.quiet:
            say("recorder", f"recording teleop/{args.rig}/** to {path}")
        try:
            problem = _record(rec, sub, stop, events, status, path, bus)
        except OSError as e:
            failed = e
            detail = {"path": str(path), "error": e.strerror or str(e), "messages": sum(rec.counts.values())}
            status.put_obj({"t": rec.rig_time(), "path": str(path.resolve()), "writing": False} | detail)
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
    if not args.quiet:
        say(
            "recorder",
            f"wrote {total} messages on {len(rec.counts)} topics to {path}"
            + (f"; dropped {sum(rec.bad.values())} non-JSON payloads" if rec.bad else ""),
        )
    return 0


def _record(
    rec: Recorder, sub: RingSubscriber, stop: StopFlag, events: Events, status: Publisher, path: Path, bus: Bus
) -> str | None:
    """The recording loop, until a stop: drain the ring into the file, status at 1 Hz, bad payloads
    as rate-limited events. Returns what happened to the file's path, if anything (checked at 1 Hz:
    deleted, or moved or replaced; said once as a ``log file lost`` event)."""
    reported = 0
    next_status = 0.0
    problem: str | None = None
    while not stop.wait(0.005):
        rec.pump(sub.drain())
        if time.monotonic() >= next_status:  # 1 Hz, for the dashboard: which file, how much
            next_status = time.monotonic() + 1.0
            bus.check_links(rec.rig_time())
            if problem is None:
                problem = rec.path_problem()
                if problem is not None:
                    events.emit(rec.rig_time(), "log file lost", {"path": str(path), "what": problem})
            status.put_obj(
                {
                    "t": rec.rig_time(),
                    "path": str(path.resolve()),
                    "writing": True,
                    "messages": sum(rec.counts.values()),
                    "bad": sum(rec.bad.values()),
                }
                | ({"error": f"the log file was {problem}"} if problem else {})
            )
        n_bad = sum(rec.bad.values())
        if n_bad != reported and events.rate_limited(
            rec.rig_time(), "bad payloads", {"count": n_bad, "topics": dict(rec.bad)}
        ):
            reported = n_bad
    rec.pump(sub.drain())  # what arrived before the stop
    return problem or rec.path_problem()
