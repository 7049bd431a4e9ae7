"""The operator's commands on ``teleop/<rig>/operator`` (docs/contract.md), as both live sites read them:
parsed and validated (:func:`parse_command`), and the token bucket that bounds their rate
(:class:`CommandBucket`). What a site does with a command is its own: the master applies every kind
within the scenario's ``[operator]`` limits (master_site/operator.py), the slave only ``reset``
(slave_site/site.py).
"""

from __future__ import annotations

from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.numbers import finite_float, short_repr

__all__ = ["BURST_S", "KINDS", "MAX_WIDTH_S", "BadCommand", "CommandBucket", "parse_command"]

F64 = NDArray[np.float64]
KINDS = frozenset({"pulse", "handle", "reset"})
MAX_WIDTH_S = 3600.0  # what parses at all; the scenario's operator.pulse_max_width_s is what applies
BURST_S = 0.2  # the command bucket holds commands_max_hz · BURST_S commands (at least 1)


class BadCommand(ValueError):
    """An operator message that cannot be applied (the reason is the message)."""


def _vector(v: Any, m: int, name: str) -> F64:
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        raise BadCommand(f"{name}: must be a number or a list of numbers")
    if len(v) == 1 and m > 1:
        v = v * m
    if len(v) != m:
        raise BadCommand(f"{name}: must have {m} entries, got {len(v)}")
    xs = [finite_float(x) for x in v]
    if any(x is None for x in xs):
        raise BadCommand(f"{name}: must be finite")
    return np.array(xs, dtype=np.float64)


def parse_command(data: bytes, m: int) -> dict[str, Any]:
    """A validated command: {"kind": "pulse", "amplitude": F64, "width_s"} | {"kind": "handle",
    "target": F64, "active"} | {"kind": "reset"}; raises :class:`BadCommand`."""
    try:
        d = msgspec.json.decode(data)
    except (msgspec.DecodeError, RecursionError) as e:
        raise BadCommand(f"not JSON: {e}") from None
    if not isinstance(d, dict):
        raise BadCommand("must be a JSON object")
    kind = d.get("kind")
    if kind == "pulse":
        w = d.get("width_s", 1.0)
        wf = finite_float(w)
        if wf is None or not 0 < wf <= MAX_WIDTH_S:
            raise BadCommand(f"width_s: must be in (0, {MAX_WIDTH_S:g}], got {short_repr(w)}")
        return {"kind": "pulse", "amplitude": _vector(d.get("amplitude", 1.0), m, "amplitude"), "width_s": wf}
    if kind == "handle":
        active = d.get("active", True)
        if not isinstance(active, bool):
            raise BadCommand("active: must be true or false")
        target = _vector(d.get("target", [0.0] * m), m, "target") if active or "target" in d else np.zeros(m)
        return {"kind": "handle", "target": target, "active": active}
    if kind == "reset":
        return {"kind": "reset"}
    raise BadCommand(f"kind: must be pulse | handle | reset, got {kind!r}")


class CommandBucket:
    """A token bucket on rig time: ``rate_hz`` commands per second on average, bursts of
    max(1, rate_hz · BURST_S); full at the start."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.size = max(1.0, rate_hz * BURST_S)
        self.tokens = self.size
        self.t_last: float | None = None

    def take(self, t: float) -> bool:
        """One token at rig time ``t`` if there is one."""
        if self.t_last is not None:
            self.tokens = min(self.size, self.tokens + max(0.0, t - self.t_last) * self.rate_hz)
        self.t_last = t
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True
