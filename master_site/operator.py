"""The operator's force on the live master: the scenario's F_h(t) plus what the dashboard sends on
``teleop/<rig>/operator`` (docs/contract.md), applied at tick boundaries.

- ``{"kind": "pulse", "amplitude": [..], "width_s": s}``: a force pulse starting now (pulses add up);
- ``{"kind": "handle", "target": [x(, y)], "active": true|false}``: a spring–damper from the hand to the
  end effector, F = K (target − x) − D ẋ with K, D = ``[operator] handle_stiffness, handle_damping``;
- ``{"kind": "reset"}``: handled by the site (both sites return to q0).

The scripted part is evaluated in blocks with the same vectorised :class:`shared.forces.OperatorForce`
the simulator uses (same t grid, same numbers) so a tick costs a row lookup.
"""

from __future__ import annotations

from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from shared.config import OperatorCfg
from shared.forces import OperatorForce
from shared.numbers import finite_float, short_repr

__all__ = ["BadCommand", "OperatorInput", "parse_command"]

F64 = NDArray[np.float64]
BLOCK = 1000
MAX_WIDTH_S = 3600.0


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


class OperatorInput:
    """F_h on the master at tick k: scripted (scenario) + pulses + handle."""

    def __init__(self, cfg: OperatorCfg, base_dir: str, n_task: int, dt: float) -> None:
        self.cfg = cfg
        self.m = n_task
        self.dt = dt
        self._scripted = OperatorForce(cfg, base_dir)
        self._block_k0 = -1
        self._block: F64 = np.zeros((0, n_task))
        self.pulses: list[tuple[float, float, F64]] = []  # (t_start, t_end, amplitude)
        self.handle_target: F64 | None = None

    def warm_up(self) -> None:
        self.scripted(0)

    def scripted(self, k: int) -> F64:
        """The scenario's F_h at tick k (rows of a block evaluated at t = k·dt, as the simulator does)."""
        i = k - self._block_k0
        if self._block_k0 < 0 or not 0 <= i < self._block.shape[0]:
            self._block_k0 = k
            t = np.arange(k, k + BLOCK, dtype=np.float64) * self.dt
            self._block = np.ascontiguousarray(self._scripted(t))
            i = 0
        row: F64 = self._block[i]
        return row

    def apply(self, cmd: dict[str, Any], t: float) -> None:
        if cmd["kind"] == "pulse":
            self.pulses.append((t, t + cmd["width_s"], cmd["amplitude"]))
        elif cmd["kind"] == "handle":
            self.handle_target = cmd["target"] if cmd["active"] else None
        elif cmd["kind"] == "reset":
            self.pulses.clear()
            self.handle_target = None

    @property
    def needs_task_state(self) -> bool:
        return self.handle_target is not None

    def force(self, k: int, t: float, x: F64 | None = None, xd: F64 | None = None) -> F64:
        """F_h(t) in task space; ``x``, ``xd`` (end effector) are needed only while the handle is held."""
        f = self.scripted(k)
        if self.pulses:
            self.pulses = [p for p in self.pulses if t < p[1]]
            for t0, t1, a in self.pulses:
                if t0 <= t < t1:
                    f = f + a
        if self.handle_target is not None:
            assert x is not None and xd is not None
            f = f + self.cfg.handle_stiffness * (self.handle_target - x) - self.cfg.handle_damping * xd
        return np.ascontiguousarray(f, dtype=np.float64)
