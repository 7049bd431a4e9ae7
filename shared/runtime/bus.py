"""The rig's bus: one object per process (:class:`Bus`) that opens the session, declares what the
process publishes and subscribes, says it is alive, and claims its role (one master, one slave and
one relay per rig).
"""

from __future__ import annotations

import contextlib
import json
import time
from typing import Any

import zenoh

from teleop.shared.core.errors import UserError
from teleop.shared.core.messages import encode
from teleop.shared.runtime.events import Events
from teleop.shared.runtime.pubsub import Publisher, RingQueryable, RingSubscriber
from teleop.shared.runtime.session import BusSettings, check_rig, open_watched

__all__ = ["CLAIM_LOOK_S", "DISCOVERY_S", "UNIQUE_ROLES", "Bus"]


UNIQUE_ROLES = ("master", "slave", "channel")  # one of each per rig (Bus.alive)


DISCOVERY_S = 1.0  # how long after its session opened a process looks for another one in its role


CLAIM_LOOK_S = 0.5  # and how long at least after its own claim (Bus.claim_role), whenever it claims


class Bus:
    """One process's session plus everything it declared, undeclared and closed in ``close()``
    (docs/library-notes.md: a live callback subscriber keeps the interpreter from exiting unless the
    session closes)."""

    def __init__(self, settings: BusSettings, role: str) -> None:
        self.rig = check_rig(settings.rig)
        self.role = role
        self.session, self.link = open_watched(settings, role)
        self.opened_at = time.monotonic()
        self._claimed = False
        self._claim: zenoh.Queryable[None] | None = None
        self._owned: list[Any] = []
        self._events: Events | None = None
        self.token: zenoh.LivelinessToken | None = None

    def key(self, name: str) -> str:
        return f"teleop/{self.rig}/{name}"

    def publisher(self, name: str, realtime: bool = False) -> Publisher:
        p = Publisher(self.session, self.key(name), realtime)
        self._owned.append(p)
        return p

    def ring(self, name: str, capacity: int = 16) -> RingSubscriber:
        s = RingSubscriber(self.session, self.key(name), capacity)
        self._owned.append(s)
        return s

    def queryable(self, name: str, capacity: int = 16) -> RingQueryable:
        q = RingQueryable(self.session, self.key(name), capacity)
        self._owned.append(q)
        return q

    def subscribe(self, name: str, callback: Any) -> zenoh.Subscriber[None]:
        """A callback subscriber on ``teleop/<rig>/<name>`` (runs on Zenoh's threads: keep it short)."""
        sub = self.session.declare_subscriber(self.key(name), callback)
        self._owned.append(sub)
        return sub

    def events(self, quiet: bool = False) -> Events:
        e = Events(self.session, self.rig, self.role, quiet)
        self._owned.append(e)
        self._events = self._events or e
        return e

    def check_links(self, t: float = 0.0) -> None:
        """Poll from the process's loop: ``LinkWatch.poll``."""
        self.link.poll(t, self._events)

    def unlinked(self) -> str | None:
        return self.link.unlinked()

    def running(self, role: str, timeout_s: float = 1.0) -> bool:
        """Whether the rig has a live ``alive/<role>`` token (of a process the session reaches)."""
        replies = self.session.liveliness().get(self.key(f"alive/{role}"), timeout=timeout_s)
        return any(r.ok is not None for r in replies)

    def alive(self) -> None:
        """Declare ``teleop/<rig>/alive/<role>`` (health checks and ``teleop up`` watch it). A rig has
        one master, one slave and one relay: a second one would drive the other side with two robots'
        waves in turn (the relay forwards whichever packet of a seq comes first), so it is refused."""
        if self.token is not None:
            return
        self.claim_role()
        self.token = self.session.liveliness().declare_token(self.key(f"alive/{self.role}"))
        if self._claim is not None:  # the token refuses newcomers from now on (it reaches them first)
            self._claim.undeclare()
            self._owned.remove(self._claim)
            self._claim = None

    def claim_role(self) -> None:
        """UserError if the rig already has a process in this role (master, slave, relay); call it
        before declaring anything others would use (a doomed relay's queryable would not answer).

        Two ways to lose: a live ``alive/<role>`` token (a process that is running), or an earlier
        claim. Each claimant declares a queryable on ``claim/<role>``, then takes its start_ns, and
        from then on answers with ``{"start_ns", "zid"}``; the earliest (start_ns, zid) keeps the role
        (a total order, also across hosts whose clocks differ). It looks until ``DISCOVERY_S`` after
        its session opened and, whenever it began, for at least ``CLAIM_LOOK_S`` after its start, the
        last look beginning after both: of two claimants linked to each other, the later one's last
        look comes after the earlier one's claim was declared and had time to reach it, so it finds
        that claim, or (the claim goes only after the token is declared, ``alive``) the token. Each look
        asks for the claims first and the token second, for the same reason: a claim that is gone
        means a token that is there."""
        if self._claimed or self.role not in UNIQUE_ROLES:
            return
        zid = str(self.session.info.zid())
        key = self.key(f"claim/{self.role}")
        claim: list[bytes] = []  # empty until the start is taken: a query before it is not answered

        def answer(query: zenoh.Query) -> None:
            try:
                if claim:
                    query.reply(key, claim[0])
            finally:
                query.drop()

        # Answered on Zenoh's thread (a query needs no tick), and only until the token is declared.
        self._claim = self.session.declare_queryable(key, answer)
        self._owned.append(self._claim)
        # Taken after the queryable exists: a claimant held between the two (a loaded host) would
        # otherwise answer, after another one had looked and kept the role, with an earlier start.
        mine = (time.time_ns(), zid)
        claim.append(encode({"start_ns": mine[0], "zid": zid}))
        # A peer's declarations reach a new session some time after it opened (≈ 0.5 s on loopback;
        # at once for a client of a router), another claimant's claim a while after it was declared.
        end = max(self.opened_at + DISCOVERY_S, time.monotonic() + CLAIM_LOOK_S)
        while True:
            last = time.monotonic() >= end
            if any(other < mine for other in _claims(self.session, key, zid)):
                raise UserError(
                    f"rig {self.rig!r} already has a {self.role}: another one started at the same time and "
                    "keeps the role; stop one of them, or use another --rig"
                )
            if self.running(self.role, 0.25):
                raise UserError(
                    f"rig {self.rig!r} already has a {self.role} running; stop it, or use another --rig "
                    f"(the token of a {self.role} that was just killed goes within Zenoh's lease, 10 s)"
                )
            if last:
                break
            time.sleep(0.05)
        self._claimed = True

    def close(self) -> None:
        if self.token is not None:
            self.token.undeclare()
            self.token = None
        for o in reversed(self._owned):
            with contextlib.suppress(Exception):  # already gone with the session; closing must never raise
                o.undeclare()
        self._owned.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _claims(session: zenoh.Session, key: str, own_zid: str) -> list[tuple[int, str]]:
    """The other claimants' (start_ns, zid) on ``key`` (Bus.claim_role); what does not parse is ignored."""
    out = []
    # Every claimant answers on the same key: without NONE, Zenoh hands on one reply per key (the last
    # to come), and a later claim, or garbage, would hide the earlier one.
    for reply in session.get(key, timeout=0.25, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            continue
        try:
            d = json.loads(reply.ok.payload.to_bytes())
            start, zid = d["start_ns"], d["zid"]
        except (ValueError, TypeError, KeyError, RecursionError):
            continue
        if type(start) is int and type(zid) is str and zid != own_zid:  # 1e999 is a float (inf), not a claim
            out.append((start, zid))
    return out
