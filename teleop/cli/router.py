"""``teleop router --listen ENDPOINT``: a Zenoh router for discovery (a Python router session).

Sites and relay find each other through it and then talk peer to peer on their own ``--listen``
endpoints (gossip); it also brokers for peers that cannot reach each other directly, and is the one
endpoint clients (``--mode client``) connect to. Containers use the official ``eclipse/zenoh`` image
instead; the flags are the same as every component's.
"""

from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.shared.runtime.session import add_zenoh_arguments

    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    add_zenoh_arguments(p, default_mode="router")


def _listening(args: argparse.Namespace) -> list[str]:
    """The endpoints it listens on, from its configuration (the file, then the flags), as opened."""
    from teleop.shared.runtime.session import BusSettings, make_config

    try:
        eps = json.loads(make_config(BusSettings.of(args)).get_json("listen/endpoints"))
    except Exception:
        return []
    if isinstance(eps, dict):  # per-mode form: {"router": [...], ...}
        eps = eps.get("router", [])
    return [str(e) for e in eps] if isinstance(eps, list) else []


def run(args: argparse.Namespace) -> int:
    from teleop.shared.runtime.events import say
    from teleop.shared.runtime.session import BusSettings, open_session
    from teleop.shared.runtime.signals import StopFlag

    stop = StopFlag()
    session = open_session(BusSettings.of(args))
    try:
        if not args.quiet:
            where = ", ".join(_listening(args)) or "zenoh's default endpoint (tcp/[::]:7447)"
            say("router", f"{args.mode} listening on {where}; zid {session.zid()}")
        while not stop.wait(0.5):
            pass
        return 0
    finally:
        session.close()
