"""Which roles of a rig are up: a client session on the rig's liveliness tokens (``teleop up``)."""

from __future__ import annotations

import argparse
from typing import Any

import zenoh

from teleop.shared.core.errors import UserError
from teleop.shared.runtime.bus import make_config, zenoh_message

__all__ = ["watch_alive"]


def watch_alive(router_ep: str, rig: str, zenoh_config: str | None) -> tuple[Any, set[str]]:
    """A client session to ``router_ep`` and the set of roles whose token ``teleop/<rig>/alive/<role>``
    exists, kept current by a liveliness subscriber (with history). Close the session when done."""
    ns = argparse.Namespace(mode="client", connect=[router_ep], listen=[], zenoh_config=zenoh_config)
    try:
        session = zenoh.open(make_config(ns))
    except zenoh.ZError as e:
        raise UserError(f"cannot reach the router {router_ep}: {zenoh_message(e)}") from None
    alive: set[str] = set()

    def on_token(sample: Any) -> None:
        role = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.PUT:
            alive.add(role)
        else:
            alive.discard(role)

    session.liveliness().declare_subscriber(f"teleop/{rig}/alive/*", on_token, history=True)
    return session, alive
