"""Publishers that stamp every put, and subscribers and queryables that never block a callback."""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

import zenoh

from teleop.shared.core.messages import encode
from teleop.shared.runtime.stamps import _ATT1, _ATT2, COUNTER_MAGIC

__all__ = ["EXPRESS", "JSON", "Publisher", "RingQueryable", "RingSubscriber"]


# Express (one message per batch) would skip batching, but an idle link sends a batch at once anyway,
# and on a busy machine express messages fill the queue's slots and get dropped: measured, a starved
# rig lost ~15 % of its waves with express, none without (CHANGELOG.md, Earlier). So: batched, unless
# TELEOP_EXPRESS=1 (the benchmark's switch to compare the two).
EXPRESS = os.environ.get("TELEOP_EXPRESS", "0") == "1"


JSON = zenoh.Encoding.APPLICATION_JSON  # the encoding of every payload on the bus (one JSON object)


class Publisher:
    """A declared publisher that stamps each put with the sender's wall-clock time and its counter
    (module docstring: the attachment). Every put declares its payload's encoding (``encoding``,
    declared once with the publisher): ``application/json`` — every payload of the contract is one
    JSON object — so generic Zenoh tools (``zenoh-cli``) show the JSON instead of base64."""

    def __init__(
        self, session: zenoh.Session, key: str, realtime: bool = False, encoding: zenoh.Encoding = JSON
    ) -> None:
        if realtime:  # the 1 kHz data path: highest priority, drop rather than block the tick
            self._pub = session.declare_publisher(
                key,
                encoding=encoding,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=EXPRESS,
            )
        else:
            self._pub = session.declare_publisher(
                key, encoding=encoding, congestion_control=zenoh.CongestionControl.DROP
            )
        self.key = key
        self.pub_id = int.from_bytes(os.urandom(8), "little")
        self._count = itertools.count()  # next() is atomic: puts from two threads never share a number

    def put(self, payload: bytes, origin_ns: int | None = None) -> None:
        """Put, stamped with now and counted; a relay passes the origin's stamp too, so every hop of a
        packet can be timed from any subscriber."""
        n = next(self._count)
        if origin_ns is None:
            att = _ATT1.pack(time.time_ns(), COUNTER_MAGIC, self.pub_id, n)
        else:
            att = _ATT2.pack(time.time_ns(), origin_ns, COUNTER_MAGIC, self.pub_id, n)
        self._pub.put(payload, attachment=att)

    def put_obj(self, obj: dict[str, Any]) -> None:
        self.put(encode(obj))

    def undeclare(self) -> None:
        self._pub.undeclare()


class RingSubscriber:
    """Keeps the newest ``capacity`` samples in a Rust-side ring; ``drain()`` never blocks and runs no
    Python on Zenoh's threads, so a control tick can poll it: the tick never blocks on the network."""

    def __init__(self, session: zenoh.Session, key: str, capacity: int = 16) -> None:
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self.key = key

    def drain(self) -> Iterator[zenoh.Sample]:
        while True:
            s = self._sub.try_recv()
            if s is None:
                return
            yield s

    def undeclare(self) -> None:
        self._sub.undeclare()


class RingQueryable:
    """A queryable whose queries are polled (``drain``) instead of answered on Zenoh's threads."""

    def __init__(self, session: zenoh.Session, key: str, capacity: int = 16) -> None:
        self._q = session.declare_queryable(key, zenoh.handlers.RingChannel(capacity))
        self.key = key

    def serve(self, answer: Callable[[zenoh.Query], bytes]) -> int:
        """Answer every waiting query with ``answer(query)``, then finalize it (``drop``): Zenoh sends a
        query's final reply only when the query is dropped, and until then the asker's ``get`` waits for
        its whole timeout and ends with a timeout error (a query kept alive by a loop variable, as
        here before). Returns how many were answered."""
        n = 0
        while True:
            q = self._q.try_recv()
            if q is None:
                return n
            try:
                q.reply(self.key, answer(q), encoding=JSON)
            finally:
                q.drop()
            n += 1

    def undeclare(self) -> None:
        self._q.undeclare()
