"""Zenoh session set-up from the bus flags every component shares (``add_zenoh_arguments``):
``--rig NAME`` (key prefix ``teleop/<rig>/``), ``--connect`` / ``--listen ENDPOINT`` (repeatable),
``--mode peer|client|router`` and ``--zenoh-config FILE.json5``. The file is the base configuration
(TLS, authentication, access control, anything Zenoh accepts); the flags are merged on top of it,
and multicast scouting is always off (it does not work in containers and makes loopback tests flaky).
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from teleop.shared.core.errors import UserError
from teleop.shared.runtime.linkwatch import LinkWatch

__all__ = [
    "TX_QUEUE_BATCHES",
    "add_zenoh_arguments",
    "check_rig",
    "connect_endpoints",
    "make_config",
    "open_session",
    "open_watched",
    "zenoh_message",
]


_RIG_RE = re.compile(r"^[A-Za-z0-9_\-]+$")


TX_QUEUE_BATCHES = 16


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


@dataclass(frozen=True)
class BusSettings:
    """Where a process's session goes (the bus flags of :func:`add_zenoh_arguments`, typed): the rig
    (key prefix ``teleop/<rig>/``), the Zenoh mode, endpoints to connect to and listen on, and a
    Zenoh configuration file to start from."""

    rig: str = "demo"
    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    zenoh_config: str | None = None

    @staticmethod
    def of(flags: Any) -> BusSettings:
        """From parsed bus flags (the ``argparse.Namespace`` of :func:`add_zenoh_arguments`; absent
        ones take the defaults)."""
        return BusSettings(
            rig=getattr(flags, "rig", "demo"),
            mode=getattr(flags, "mode", "peer"),
            connect=tuple(getattr(flags, "connect", None) or ()),
            listen=tuple(getattr(flags, "listen", None) or ()),
            zenoh_config=getattr(flags, "zenoh_config", None),
        )


def check_rig(rig: str) -> str:
    if not _RIG_RE.match(rig):
        raise UserError(f"--rig {rig!r}: use letters, digits, '_' and '-' only (it is one key chunk)")
    return rig


def make_config(bus: BusSettings) -> zenoh.Config:
    """The session configuration: the file (if any), then mode, endpoints, multicast off."""
    path = bus.zenoh_config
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
        conf.insert_json5("mode", json.dumps(bus.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if bus.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
        if bus.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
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


def open_session(bus: BusSettings) -> zenoh.Session:
    """Open the session ``bus`` describes; a bad endpoint or a taken port is a one-line error."""
    check_rig(bus.rig)
    return _open(make_config(bus))


def open_watched(bus: BusSettings, role: str) -> tuple[zenoh.Session, LinkWatch]:
    """``open_session``, plus the :class:`LinkWatch` for the endpoints its configuration connects to."""
    check_rig(bus.rig)
    conf = make_config(bus)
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
