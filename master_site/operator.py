"""The operator's force on the live master: the scenario's F_h(t) plus what the dashboard sends on
``teleop/<rig>/operator`` (docs/contract.md), applied at tick boundaries.

- ``{"kind": "pulse", "amplitude": [..], "width_s": s}``: a force pulse starting now (pulses add up);
- ``{"kind": "handle", "target": [x(, y)], "active": true|false}``: a spring–damper from the hand to the
  end effector, F = K (target − x) − D ẋ with K, D = ``[operator] handle_stiffness, handle_damping``;
- ``{"kind": "reset"}``: handled by the site (both sites return to q0).

Commands are parsed, and their rate bounded, by :mod:`teleop.shared.core.commands` (both sites read
them; re-exported here). The scripted part is evaluated in blocks with the same vectorised
:class:`teleop.shared.core.forces.OperatorForce` the simulator uses (same t grid, same numbers) so a
tick costs a row lookup.

Limits (``[operator]``, :class:`teleop.shared.core.config.OperatorCfg`), enforced here, where a command
is applied: the total F_h is saturated to ±``force_limit_n`` per task coordinate every tick (so many
small pulses cannot add up past it); a pulse stronger than the limit or wider than
``pulse_max_width_s``, a pulse beyond ``pulses_max`` pending, and any command but a release of the
handle beyond ``commands_max_hz`` (a token bucket, :class:`CommandBucket`) is rejected and counted,
with the reason and the limit. Pending pulses cost O(1) a tick (:class:`PendingPulses`).
"""

from __future__ import annotations

import heapq
from typing import Any

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.commands import CommandBucket
from teleop.shared.core.config import OperatorCfg
from teleop.shared.core.forces import OperatorForce

__all__ = ["OperatorInput", "PendingPulses"]

F64 = NDArray[np.float64]
BLOCK = 1000


class PendingPulses:
    """The pulses in force: their summed amplitude and a min-heap of their end times, at most
    ``capacity`` of them. A tick that ends none costs one comparison (:meth:`total`); each end
    re-sums the few that remain (exact: no rounding drift from adding and subtracting)."""

    def __init__(self, m: int, capacity: int) -> None:
        self.m = m
        self.capacity = capacity
        self._heap: list[tuple[float, int, F64]] = []  # (t_end, order, amplitude)
        self._order = 0
        self._sum: F64 = np.zeros(m)

    def __len__(self) -> int:
        return len(self._heap)

    def add(self, t_end: float, amplitude: F64) -> bool:
        """A pulse in force until ``t_end`` (exclusive); False (nothing changed) when full."""
        if len(self._heap) >= self.capacity:
            return False
        self._order += 1
        heapq.heappush(self._heap, (t_end, self._order, amplitude))
        self._sum = self._sum + amplitude
        return True

    def total(self, t: float) -> F64:
        """Σ amplitude of the pulses with t < t_end; the ended ones are dropped."""
        h = self._heap
        if h and h[0][0] <= t:
            while h and h[0][0] <= t:
                heapq.heappop(h)
            self._sum = np.sum([a for _, _, a in h], axis=0) if h else np.zeros(self.m)
        return self._sum

    def clear(self) -> None:
        self._heap.clear()
        self._sum = np.zeros(self.m)


class OperatorInput:
    """F_h on the master at tick k: scripted (scenario) + pulses + handle, saturated to
    ±``force_limit_n``; commands pass the scenario's limits first (:meth:`apply`)."""

    def __init__(self, cfg: OperatorCfg, base_dir: str, n_task: int, dt: float) -> None:
        self.cfg = cfg
        self.m = n_task
        self.dt = dt
        self._scripted = OperatorForce(cfg, base_dir)
        self._block_k0 = -1
        self._block: F64 = np.zeros((0, n_task))
        self.pulses = PendingPulses(n_task, cfg.pulses_max)
        self.bucket = CommandBucket(cfg.commands_max_hz)
        self.handle_target: F64 | None = None
        self.limit_n = cfg.force_limit_n
        self.accepted = 0
        self.rejected: dict[str, int] = {}  # reason kind → count
        self.saturated_ticks = 0

    def warm_up(self) -> None:
        self.scripted(0)
        self.force(0, 0.0)
        self.saturated_ticks = 0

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

    def check(self, cmd: dict[str, Any]) -> tuple[str, str] | None:
        """(kind, reason naming the limit) if ``cmd`` breaks a limit other than the rate, else None."""
        c = self.cfg
        if cmd["kind"] == "pulse":
            amp = float(np.max(np.abs(cmd["amplitude"])))
            if amp > c.force_limit_n:
                return "force", f"amplitude {amp:.4g} N is above operator.force_limit_n = {c.force_limit_n:g} N"
            if cmd["width_s"] > c.pulse_max_width_s:
                w = cmd["width_s"]
                return "width", f"width_s {w:.4g} s is above operator.pulse_max_width_s = {c.pulse_max_width_s:g} s"
            if len(self.pulses) >= c.pulses_max:
                return "pending", f"{len(self.pulses)} pulses pending: operator.pulses_max = {c.pulses_max}"
        return None

    def apply(self, cmd: dict[str, Any], t: float) -> str | None:
        """Apply a parsed command at rig time ``t``, or reject it: None if applied, else the reason
        (counted in ``rejected``). Letting go of the handle is never refused (it only removes force)."""
        releases = cmd["kind"] == "handle" and not cmd["active"]
        why = self.check(cmd)
        if why is None and not releases and not self.bucket.take(t):
            why = "rate", f"more than operator.commands_max_hz = {self.cfg.commands_max_hz:g} commands/s"
        if why is not None:
            self.rejected[why[0]] = self.rejected.get(why[0], 0) + 1
            return why[1]
        self.accepted += 1
        if cmd["kind"] == "pulse":
            self.pulses.add(t + cmd["width_s"], cmd["amplitude"])
        elif cmd["kind"] == "handle":
            self.handle_target = cmd["target"] if cmd["active"] else None
        elif cmd["kind"] == "reset":
            self.pulses.clear()
            self.handle_target = None
        return None

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    @property
    def needs_task_state(self) -> bool:
        return self.handle_target is not None

    def force(self, k: int, t: float, x: F64 | None = None, xd: F64 | None = None) -> F64:
        """F_h(t) in task space, each coordinate saturated to ±force_limit_n; ``x``, ``xd`` (end
        effector) are needed only while the handle is held."""
        f = self.scripted(k)
        if not self.pulses and self.handle_target is None:
            return f  # the scenario's alone: within force_limit_n by validation (a trace is clipped when read)
        f = f + self.pulses.total(t)
        if self.handle_target is not None:
            assert x is not None and xd is not None
            with np.errstate(over="ignore", invalid="ignore"):  # a far target: ±inf, saturated below
                f = f + self.cfg.handle_stiffness * (self.handle_target - x) - self.cfg.handle_damping * xd
        lim = self.limit_n
        if np.any(np.abs(f) > lim):
            self.saturated_ticks += 1
            f = np.clip(f, -lim, lim)
        return np.ascontiguousarray(f, dtype=np.float64)
