"""The slave as a :class:`teleop.shared.runtime.live_site.Site`: what the one site loop needs from the
slave's role.

- It receives on ``channel/to_slave`` and couples as the slave side (gain k_s, docs/design.md §1);
  its environment (``[environment]``) acts inside the integration, with an msd's mass as added mass.
- It waits for the master's epoch (:func:`teleop.shared.runtime.epoch.wait_for_epoch`) and follows it
  while it runs (:class:`teleop.shared.runtime.epoch.EpochWatch`: a new epoch heard twice re-bases it).
- Its held external force is zero; its state reports F_e
  (:func:`teleop.shared.core.step.slave_env_force`, at the tick's start under its τ, as the simulator
  logs it).
- Of the operator's commands it takes only ``reset``, at most ``operator.commands_max_hz`` a second.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from teleop.shared.core.commands import CommandBucket
from teleop.shared.core.config import Scenario
from teleop.shared.core.step import environment_params
from teleop.shared.runtime.bus import Bus
from teleop.shared.runtime.epoch import Epoch, EpochService, EpochWatch, wait_for_epoch
from teleop.shared.runtime.events import Events
from teleop.shared.runtime.live_site import SiteModel
from teleop.shared.runtime.signals import StopFlag

__all__ = ["SlaveSite"]

F64 = NDArray[np.float64]


class SlaveSite:
    """The slave's role in the site loop."""

    role = "slave"
    rx_key = "channel/to_slave"
    command_kinds = frozenset({"reset"})

    def __init__(self, s: Scenario) -> None:
        self.scenario = s
        env = s.environment
        env_kind, env_p = environment_params(env)
        added = env.mass if env.kind == "msd" else 0.0
        self.model = SiteModel(s, s.slave, s.control.k_s, False, env_kind, env_p, added)
        self._no_force: F64 = np.zeros(self.model.m)  # F_e is applied inside the integration
        self._resets = CommandBucket(s.operator.commands_max_hz)
        self._watch: EpochWatch | None = None
        self._bad_epoch_seen = 0

    def warm_up(self) -> None:
        """Compile the model's step functions."""
        self.model.warm_up()

    def join(self, bus: Bus, stop: StopFlag, events: Events, quiet: bool) -> EpochService | None:
        """Wait for the master's epoch (None if stopped first), serve it and watch it from then on."""
        s = self.scenario
        epoch = wait_for_epoch(bus, stop, s.run.rate_hz, self.model.n, self.role, events=events)
        if epoch is None:
            return None
        service = EpochService(bus, epoch, announce=False)
        self._watch = EpochWatch(bus, epoch)
        return service

    def serve(self) -> None:
        """Nothing besides the epoch."""

    def force(self, k: int, t: float) -> F64:
        """Zero: the environment acts inside the integration."""
        return self._no_force

    def reported_force(self, f_task: F64, q: F64, qd: F64, tau: F64) -> F64:
        """F_e at the tick's start state under its τ."""
        return self.model.env_force(q, qd, tau)

    def apply(self, cmd: dict[str, Any], t: float) -> str | None:
        """A ``reset``, if the bucket has a token."""
        return None if self._resets.take(t) else "more than operator.commands_max_hz resets/s"

    def follow_epoch(self, t: float, events: Events) -> Epoch | None:
        """The master's new epoch once announced twice, else None; bad announcements reported (1/s)."""
        watch = self._watch
        if watch is None:
            return None
        new_epoch = watch.poll()
        if watch.bad != self._bad_epoch_seen and events.rate_limited(t, "bad epoch messages", {"count": watch.bad}):
            self._bad_epoch_seen = watch.bad
        return new_epoch

    def summary(self) -> dict[str, Any]:
        """The bad epoch announcements it saw."""
        return {"bad_epoch": self._watch.bad if self._watch is not None else 0}
