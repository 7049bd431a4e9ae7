"""Which roles of a rig are up: a client session on the rig's liveliness tokens (``teleop up``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

from teleop.shared.core.errors import UserError
from teleop.shared.runtime.session import BusSettings, make_config, zenoh_message

__all__ = ["watch_alive", "watch_tokens"]


def watch_tokens(session: zenoh.Session, key: str, changed: Callable[[str, bool], None]) -> Any:
    """A liveliness subscriber (with history) on ``key``: ``changed(name, present)`` for each token put
    or deleted, ``name`` its key's last chunk (the role of ``teleop/<rig>/alive/<role>``). Runs on
    Zenoh's threads. Undeclare the returned subscriber when done."""

    def on_token(sample: Any) -> None:
        changed(str(sample.key_expr).rsplit("/", 1)[-1], sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(key, on_token, history=True)


def watch_alive(router_ep: str, rig: str, zenoh_config: str | None) -> tuple[Any, set[str]]:
    """A client session to ``router_ep`` and the set of roles whose token ``teleop/<rig>/alive/<role>``
    exists, kept current by a liveliness subscriber (with history). Close the session when done."""
    try:
        session = zenoh.open(
            make_config(BusSettings(rig=rig, mode="client", connect=(router_ep,), zenoh_config=zenoh_config))
        )
    except zenoh.ZError as e:
        raise UserError(f"cannot reach the router {router_ep}: {zenoh_message(e)}") from None
    alive: set[str] = set()
    watch_tokens(session, f"teleop/{rig}/alive/*", lambda role, up: alive.add(role) if up else alive.discard(role))
    return session, alive
