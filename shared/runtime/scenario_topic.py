"""The scenario a live rig runs, on ``teleop/<rig>/scenario``: how a live log learns it.

The master holds the resolved scenario (after its ``--set`` overrides). Once it has its epoch it puts
``{"toml": …, "provenance": {…}}`` on the key — ``toml`` is :func:`teleop.shared.core.config.scenario_toml` of the
scenario, ``provenance`` the string fields of :mod:`teleop.shared.log.provenance` (source ``teleop master``,
scenario name, overrides, versions, host, start time) — and from then on answers queries on it
(:class:`ScenarioService`, polled from its loop at 100 Hz). A recorder that was running before the
master sees the put; one that starts later asks once it has seen the rig's epoch
(:class:`ScenarioQuery`, a ``get`` whose replies are polled, never waited for).
"""

from __future__ import annotations

from typing import Any

import msgspec
import zenoh

from teleop.shared.core.messages import Scenario as ScenarioMessage
from teleop.shared.runtime.bus import Bus
from teleop.shared.runtime.pubsub import Publisher, RingQueryable

__all__ = ["KEY", "ScenarioQuery", "ScenarioService", "parse_scenario_message", "scenario_message"]

KEY = "scenario"  # teleop/<rig>/scenario
MAX_BYTES = 1 << 20  # a scenario's TOML is about 1 kB; anything near this is not one


def scenario_message(toml: str, provenance: dict[str, str]) -> bytes:
    """The payload on ``teleop/<rig>/scenario``."""
    return msgspec.json.encode(ScenarioMessage(toml=toml, provenance=provenance))


def parse_scenario_message(data: bytes) -> tuple[str, dict[str, str]] | None:
    """(toml, provenance fields) of a scenario payload, or None if it is not one."""
    if len(data) > MAX_BYTES:
        return None
    try:
        m = msgspec.json.decode(data, type=ScenarioMessage)
    except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
        return None
    return m.toml, m.provenance


class ScenarioService:
    """The master's side: the payload put once (now) and served to every query after that."""

    def __init__(self, bus: Bus, payload: bytes) -> None:
        self._payload = payload
        self._q: RingQueryable = bus.queryable(KEY, 8)
        self._pub: Publisher = bus.publisher(KEY)
        self._pub.put(payload)

    def poll(self) -> None:
        """Answer the queries waiting (a non-blocking ring read when there are none)."""
        self._q.serve(lambda q: self._payload)


class ScenarioQuery:
    """The recorder's side: one ``get`` on the key, its replies polled (``poll`` never blocks)."""

    def __init__(self, bus: Bus, timeout_s: float = 5.0) -> None:
        self._replies: Any = bus.session.get(bus.key(KEY), timeout=timeout_s)
        self.done = False

    def poll(self) -> bytes | None:
        """The first good reply's payload once it is there, else None (``done`` once the get ended)."""
        while not self.done:
            try:
                r = self._replies.try_recv()
            except zenoh.ZError:  # the get is over: every reply came, or its timeout passed
                self.done = True
                return None
            if r is None:
                return None
            if r.ok is not None:
                self.done = True
                return bytes(r.ok.payload.to_bytes())
        return None
