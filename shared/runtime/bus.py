"""The live rig's bus: Zenoh configuration and session, publishers, never-blocking subscribers,
events, liveliness, and the stop flag every process loop polls.

Every component takes the same flags (``add_zenoh_arguments``): ``--rig NAME`` (key prefix
``teleop/<rig>/``), ``--connect ENDPOINT`` and ``--listen ENDPOINT`` (repeatable), ``--mode
peer|client|router`` and ``--zenoh-config FILE.json5``. The file is the base configuration (TLS,
authentication, access control, anything Zenoh accepts); the flags are merged on top of it, and
multicast scouting is always off (it does not work in containers and makes loopback tests flaky).

Attachment of every put (little-endian): the sender's wall clock in ns at the put (int64); for a
packet the relay forwards, the origin site's stamp of it (int64); then the publisher's counter:
``b"TLc1"``, the publisher's id (uint64, random per :class:`Publisher`: a restarted process or a
second publisher on one key is another one) and the number of puts before this one (uint64). 28
bytes, or 36 with the origin stamp; 8 and 16 (no counter, older senders) are read as before. The
recorder uses the first stamp as MCAP ``publish_time``, latency is measured from the stamps, and a
gap between two consecutive counters of one publisher is messages it put that did not arrive.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import random
import re
import select
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from teleop.shared.core.errors import UserError
from teleop.shared.core.messages import encode
from teleop.shared.runtime.parent import PARENT_DEATH_SIGNAL

__all__ = [
    "ATTACHMENT",
    "ATTACHMENT_RELAYED",
    "ROLES",
    "Bus",
    "Events",
    "LinkWatch",
    "RingSubscriber",
    "StopFlag",
    "add_zenoh_arguments",
    "connect_endpoints",
    "free_port",
    "make_config",
    "mute_stream",
    "open_session",
    "open_watched",
    "origin_time_ns",
    "put_counter",
    "say",
    "send_time_ns",
]

ROLES = ("master", "slave", "channel", "recorder", "dashboard", "router", "up")
UNIQUE_ROLES = ("master", "slave", "channel")  # one of each per rig (Bus.alive)
DISCOVERY_S = 1.0  # how long after its session opened a process looks for another one in its role
CLAIM_LOOK_S = 0.5  # and how long at least after its own claim (Bus.claim_role), whenever it claims
LINK_WARN_S = 3.0  # a process that connects somewhere and has no link this long after its start says so
_RIG_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
_STAMP = struct.Struct("<q")
_STAMP2 = struct.Struct("<qq")
COUNTER_MAGIC = b"TLc1"
_COUNTER = struct.Struct("<4sQQ")  # magic, publisher id, puts before this one
_ATT1 = struct.Struct("<q4sQQ")  # send stamp + counter
_ATT2 = struct.Struct("<qq4sQQ")  # send stamp, origin stamp + counter
# The two formats of a put's attachment, for a reader that unpacks stamp and counter in one step
# (the recorder's hot path): (send ns, magic, publisher id, counter), with the origin's ns second
# in a relayed packet's.
ATTACHMENT = _ATT1
ATTACHMENT_RELAYED = _ATT2
_STAMP_SIZES = (_STAMP.size, _STAMP2.size, _ATT1.size, _ATT2.size)
TX_QUEUE_BATCHES = 16
# Express (one message per batch) would skip batching, but an idle link sends a batch at once anyway,
# and on a busy machine express messages fill the queue's slots and get dropped: measured, a starved
# rig lost ~15 % of its waves with express, none without (CHANGELOG.md, Earlier). So: batched, unless
# TELEOP_EXPRESS=1 (the benchmark's switch to compare the two).
EXPRESS = os.environ.get("TELEOP_EXPRESS", "0") == "1"


def add_zenoh_arguments(p: argparse.ArgumentParser, default_mode: str = "peer") -> None:
    """The bus flags every component shares (their names are a contract with deploy and dashboard)."""
    g = p.add_argument_group("bus (zenoh)")
    g.add_argument("--rig", default="demo", help="rig name: topics are teleop/<rig>/... (default: demo)")
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable)",
    )
    g.add_argument(
        "--mode",
        choices=("peer", "client", "router"),
        default=default_mode,
        help=f"zenoh mode (default: {default_mode})",
    )
    g.add_argument(
        "--zenoh-config",
        metavar="FILE.json5",
        help="zenoh configuration file (TLS, auth, ...); the flags above are merged on top",
    )


def check_rig(rig: str) -> str:
    if not _RIG_RE.match(rig):
        raise UserError(f"--rig {rig!r}: use letters, digits, '_' and '-' only (it is one key chunk)")
    return rig


def make_config(args: argparse.Namespace) -> zenoh.Config:
    """The session configuration: the file (if any), then mode, endpoints, multicast off."""
    path = getattr(args, "zenoh_config", None)
    if path:
        if not Path(path).is_file():
            raise UserError(f"--zenoh-config {path}: no such file")
        try:
            conf = zenoh.Config.from_file(path)
        except Exception as e:  # zenoh raises ZError with the parser's message
            raise UserError(f"--zenoh-config {path}: {zenoh_message(e)}") from None
    else:
        conf = zenoh.Config()
    try:
        conf.insert_json5("mode", json.dumps(args.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if args.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(args.connect)))
        if args.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(args.listen)))
        # Zenoh queues 2 batches per priority and link; an express (unbatched) 1 kHz stream on a busy
        # machine overflows that and DROP discards packets. Deeper queues, unless the file says otherwise.
        for prio in ("real_time", "data"):
            key = f"transport/link/tx/queue/size/{prio}"
            if json.loads(conf.get_json(key)) == 2:
                conf.insert_json5(key, str(TX_QUEUE_BATCHES))
    except Exception as e:
        raise UserError(f"zenoh configuration: {zenoh_message(e)}") from None
    return conf


def zenoh_message(e: BaseException) -> str:
    """The human part of a Zenoh error: its ``msg``, without the Rust source locations around it."""
    text = str(e)
    m = re.search(r'msg: "(.*?)"', text)
    if m:
        text = m.group(1)
    text = re.sub(r"\s*at /\S+\.rs:\d+(:\d+)?\.?", "", text)
    return " ".join(text.split())  # one line: the JSON5 parser's message spans several


def open_session(args: argparse.Namespace) -> zenoh.Session:
    """Open the session described by the bus flags; a bad endpoint or a taken port is a one-line error."""
    check_rig(args.rig)
    return _open(make_config(args))


def open_watched(args: argparse.Namespace, role: str) -> tuple[zenoh.Session, LinkWatch]:
    """``open_session``, plus the :class:`LinkWatch` for the endpoints its configuration connects to."""
    check_rig(args.rig)
    conf = make_config(args)
    session = _open(conf)
    return session, LinkWatch(session, role, connect_endpoints(conf))


def _open(conf: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except Exception as e:
        raise UserError(f"cannot open the zenoh session: {zenoh_message(e)}") from None


def connect_endpoints(conf: zenoh.Config) -> list[str]:
    """The endpoints a configuration connects to in its mode (``connect/endpoints``: a list, or one
    list per mode, ``{"router": [...], "peer": [...], "client": [...]}``)."""
    try:
        value = json.loads(conf.get_json("connect/endpoints"))
        mode = json.loads(conf.get_json("mode"))
    except Exception:
        return []
    if isinstance(value, dict):
        value = value.get(mode, [])
    return [str(e) for e in value] if isinstance(value, list) else []


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


_HANDED_OUT: set[int] = set()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free now, below the kernel's ephemeral range: a port bound to 0 comes from
    that range, where any outgoing connection may take it before the listener that was meant to get
    it starts (seen: a master starting 5 s after ``teleop up`` chose its port). A port this process
    already handed out is never handed out again: ports chosen for processes that have not started
    yet are still free, and two of them must not get the same one."""
    hi = _ephemeral_low()
    lo = max(1024, hi - 12000)
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(lo, hi) if hi > lo else 0
        if port in _HANDED_OUT:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind((host, port))
            except OSError:
                continue
            port = int(sock.getsockname()[1])
        if port not in _HANDED_OUT:
            _HANDED_OUT.add(port)
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:  # crowded: let the kernel choose
        sock.bind((host, 0))
        port = int(sock.getsockname()[1])
    _HANDED_OUT.add(port)
    return port


def reserve_port(port: int) -> None:
    """A port chosen elsewhere (a user's ``--router-listen``): :func:`free_port` never returns it."""
    _HANDED_OUT.add(port)


def _att_bytes(attachment: zenoh.ZBytes | bytes | None) -> bytes:
    if attachment is None:
        return b""
    return attachment if isinstance(attachment, bytes) else attachment.to_bytes()


def send_time_ns(attachment: zenoh.ZBytes | bytes | None) -> int | None:
    """The sender's wall-clock ns from a put's attachment, or None if it has none (or a bad one)."""
    b = _att_bytes(attachment)
    if len(b) not in _STAMP_SIZES:
        return None
    ns = int(_STAMP.unpack_from(b)[0])
    return ns if ns > 0 else None  # a stamp before 1970 is garbage (and no MCAP time)


def origin_time_ns(attachment: zenoh.ZBytes | bytes | None) -> int | None:
    """For a packet the relay forwarded: when its origin (the site) sent it (the attachment's second
    stamp), or None."""
    b = _att_bytes(attachment)
    ns = int(_STAMP2.unpack_from(b)[1]) if len(b) in (_STAMP2.size, _ATT2.size) else 0
    return ns if ns > 0 else None


def put_counter(attachment: zenoh.ZBytes | bytes | None) -> tuple[int, int] | None:
    """(publisher id, puts it made before this one) from a put's attachment, or None (an older
    sender, or an attachment that is not one of ours)."""
    b = _att_bytes(attachment)
    if len(b) not in (_ATT1.size, _ATT2.size):
        return None
    magic, pub_id, n = _COUNTER.unpack_from(b, len(b) - _COUNTER.size)
    return (int(pub_id), int(n)) if magic == COUNTER_MAGIC else None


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
        self._pub.put_obj({"t": t, "source": self.source, "event": event, "detail": detail})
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


class Bus:
    """One process's session plus everything it declared, undeclared and closed in ``close()``
    (docs/library-notes.md: a live callback subscriber keeps the interpreter from exiting unless the
    session closes)."""

    def __init__(self, args: argparse.Namespace, role: str) -> None:
        self.rig = check_rig(args.rig)
        self.role = role
        self.session, self.link = open_watched(args, role)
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


class StopFlag:
    """SIGINT/SIGTERM set a flag the loops poll, so every ``finally`` runs (sessions close, MCAP
    files finish) and the process exits 0. A second SIGINT/SIGTERM while stopping exits at once
    (status 1). SIGHUP (the terminal went away; left alone when ignored, as under ``nohup``) and
    ``teleop.shared.runtime.parent.PARENT_DEATH_SIGNAL`` only ever stop cleanly: the kernel sends the
    parent-death signal once per
    exiting thread of a multi-threaded parent, so repeats must not count as a second Ctrl-C.

    The handlers take no lock: a Python signal handler runs on the main thread between two bytecodes,
    so one that took a lock (``threading.Event.set`` does) deadlocks when the signal lands while the
    main thread holds it — seen as a process that never stopped after two quick signals. ``wait``
    sleeps on a self-pipe the handler writes to (``os.write`` is safe there) instead, in slices of at
    most ``_SLICE_S`` (a signal that lands just before the ``select`` call is seen by the next slice)."""

    _SLICE_S = 0.05

    def __init__(self) -> None:
        self._flag = False
        self.signal: int | None = None
        self._r, self._w = os.pipe()  # not inheritable: children never see it
        os.set_blocking(self._w, False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)
        signal.signal(PARENT_DEATH_SIGNAL, self._on_gone)
        if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
            signal.signal(signal.SIGHUP, self._on_gone)

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self._flag:
            raise SystemExit(1)
        self.signal = signum
        self.set()

    def _on_gone(self, signum: int, frame: FrameType | None) -> None:
        if not self._flag:
            self.signal = signum
        self.set()

    def set(self) -> None:
        self._flag = True
        with contextlib.suppress(OSError):  # full (already set) or closed
            os.write(self._w, b"x")

    def __bool__(self) -> bool:
        return self._flag

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s``; True if stopping (wakes early on a signal or ``set()``)."""
        deadline = time.monotonic() + timeout_s
        while not self._flag:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            select.select([self._r], [], [], min(left, self._SLICE_S))
        return self._flag
