"""``teleop/<rig>/recorder/ack``: the sources whose ``stopped`` event the recorder has written.

A site or the relay that closes its Zenoh session right after its ``stopped`` event can take with it
what the recorder has not read yet: a recorder starved of CPU (real-time sites holding both cores)
holds hundreds of kB unread in its sockets, and a closing peer's link drops them. So each, after its
``stopped``, asks the recorder (a query, answered from the recorder's loop) until the answer names
it, for at most ``ACK_WAIT_S``; without a recorder on the bus the first query comes back empty at
once and it closes at once.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from teleop.shared.runtime.bus import Bus

__all__ = ["ACK_WAIT_S", "KEY", "ack_payload", "acked", "wait_for_recorder"]

KEY = "recorder/ack"
ACK_WAIT_S = 2.0  # the longest a stopping process keeps its session open for the recorder
_ASK_S = 0.25  # one query's timeout (a recorder that does not answer: ask again until ACK_WAIT_S)


def ack_payload(stopped: Iterable[str]) -> bytes:
    """The recorder's answer: ``{"stopped": [sources…]}``."""
    return json.dumps({"stopped": sorted(stopped)}).encode()


def acked(payload: bytes, source: str) -> bool:
    """Whether an answer names ``source`` (a malformed one does not)."""
    try:
        stopped = json.loads(payload).get("stopped", [])
    except (ValueError, AttributeError):
        return False
    return isinstance(stopped, list) and source in stopped


def wait_for_recorder(bus: Bus, limit_s: float = ACK_WAIT_S) -> bool:
    """Return once the recorder has written the ``stopped`` event of this bus's role (True), at once
    if no recorder answers queries on the bus (False), or after ``limit_s`` (False)."""
    deadline = time.monotonic() + limit_s
    key = bus.key(KEY)
    while (left := deadline - time.monotonic()) > 0:
        replies = list(bus.session.get(key, timeout=min(_ASK_S, left)))
        if not replies:  # nothing on the bus answers this key: no recorder
            return False
        if any(r.ok is not None and acked(r.ok.payload.to_bytes(), bus.role) for r in replies):
            return True
        time.sleep(0.01)
    return False
