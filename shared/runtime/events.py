"""What a process says: one line on stderr (``say``) and events on ``teleop/<rig>/events``."""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any

import zenoh

from teleop.shared.core.messages import Event, encode
from teleop.shared.runtime.pubsub import Publisher

__all__ = ["Events", "mute_stream", "say"]


def say(role: str, msg: str) -> None:
    """One status line on stderr (``teleop up`` shows its children's lines as they come). One write
    of the whole line: print() writes the text and its newline separately, and the children of
    ``up`` share one stderr, so two lines could interleave."""
    if sys.stderr is None:  # started with stderr closed (2>&-): nowhere to say it
        return
    try:
        sys.stderr.write(f"[{role}] {msg}\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # its reader went away (EPIPE: `teleop up | head`) or it was closed
        mute_stream(sys.stderr)  # a status line is never worth a control loop


def mute_stream(stream: Any) -> None:
    """Point a standard stream whose reader is gone at /dev/null, so that later writes and the
    interpreter's flush at exit (which would otherwise fail again and make the exit status 120) succeed."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # no file descriptor at all
        pass


class Events:
    """``teleop/<rig>/events``: ``{"t", "source", "event", "detail"}``; each event is also said on stderr.
    ``rate_limited`` events (e.g. bad packets) go out at most once per ``min_interval_s`` per name."""

    def __init__(self, session: zenoh.Session, rig: str, source: str, quiet: bool = False) -> None:
        self._pub = Publisher(session, f"teleop/{rig}/events")
        self.source = source
        self.quiet = quiet
        self._last: dict[str, float] = {}

    def emit(self, t: float, event: str, detail: Any = None, echo: bool = True) -> None:
        self._pub.put(encode(Event(t, self.source, event, detail)))
        if echo and not self.quiet:
            say(self.source, f"t={t:.3f} {event}" + (f": {json.dumps(detail)}" if detail is not None else ""))

    def rate_limited(self, t: float, event: str, detail: Any, min_interval_s: float = 1.0) -> bool:
        now = time.monotonic()
        if now - self._last.get(event, -1e9) < min_interval_s:
            return False
        self._last[event] = now
        self.emit(t, event, detail)
        return True

    def undeclare(self) -> None:
        self._pub.undeclare()
