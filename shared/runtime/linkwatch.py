"""Whether a process's session has the links it asked for; said once when it has none."""

from __future__ import annotations

import time

import zenoh

from teleop.shared.runtime.events import Events, say

__all__ = ["LINK_WARN_S", "LinkWatch"]


LINK_WARN_S = 3.0  # a process that connects somewhere and has no link this long after its start says so


class LinkWatch:
    """Whether a session that connects somewhere has any Zenoh link. Zenoh retries a ``--connect``
    that nothing answers for ever, silently: a process given a wrong address, a port a firewall
    blocks, or a router that is not up yet, otherwise only waits, as if its peers were missing."""

    def __init__(self, session: zenoh.Session, role: str, connect: list[str]) -> None:
        self.session = session
        self.role = role
        self.connect = connect
        self.opened_at = time.monotonic()
        self._next = 0.0
        self._ever_linked = False
        self._unlinked_since: float | None = self.opened_at
        self._said = False

    def links(self) -> tuple[int, int]:
        """How many Zenoh peers and routers the session has a link to now (≈ 8 µs)."""
        info = self.session.info
        return len(list(info.peers_zid())), len(list(info.routers_zid()))

    def unlinked(self) -> str | None:
        """Why this process hears nobody, when it connects somewhere and has no link at all; else None."""
        if not self.connect or any(self.links()):
            return None
        return f"no Zenoh link: nothing answers at {', '.join(self.connect)}"

    def poll(self, t: float = 0.0, events: Events | None = None) -> None:
        """Call from the process's loop (it looks at most once a second). After ``LINK_WARN_S``
        without any link — from the start, or after the last link was lost (a router that stopped)
        — say so once on stderr and as a ``no link`` event (which reaches nobody yet; a recorder logs
        its own), and ``linked`` when a link comes back."""
        now = time.monotonic()
        if now < self._next or not self.connect:
            return
        self._next = now + 1.0
        peers, routers = self.links()
        quiet = events is not None and events.quiet
        if peers or routers:
            self._unlinked_since = None
            if self._said:
                self._said = False
                if not quiet:
                    say(self.role, f"linked: {peers} peer(s), {routers} router(s)")
                if events is not None:
                    events.emit(t, "linked", {"peers": peers, "routers": routers}, echo=False)
            self._ever_linked = True
            return
        if self._unlinked_since is None:
            self._unlinked_since = now
        if self._said or now - self._unlinked_since < LINK_WARN_S:
            return
        self._said = True
        where = ", ".join(self.connect)
        if self._ever_linked:
            since = round(now - self._unlinked_since)
            line = f"lost every Zenoh link {since} s ago: nothing answers at {where} any more (still trying)"
            detail = {"connect": self.connect, "lost": True, "for_s": since}
        else:
            after = round(now - self.opened_at)
            line = (
                f"no Zenoh link {after} s after start: nothing answers at {where} "
                "(still trying; check the address and port, a firewall, and that the peer or router is up)"
            )
            detail = {"connect": self.connect, "lost": False, "after_s": after}
        if not quiet:
            say(self.role, line)
        if events is not None:
            events.emit(t, "no link", detail, echo=False)
