"""The master as a :class:`teleop.shared.runtime.live_site.Site`: what the one site loop needs from the
master's role.

- It receives on ``channel/to_master`` and couples as the master side (gain k_m, docs/design.md §1),
  its robot free of any environment.
- It founds or joins the rig's time axis: the running rig's epoch if anyone serves one, else a new one
  ``--start-delay`` ahead (:func:`teleop.shared.runtime.epoch.resolve_master_epoch`), announced at 1 Hz;
  with ``--wait-for``, only once those processes are alive (``teleop up`` starts the master with them).
- Its external force is the operator's F_h (:class:`teleop.master_site.operator.OperatorInput`), the
  force its state reports; it takes every operator command, within the scenario's ``[operator]`` limits.
- It serves the resolved scenario with its provenance on ``teleop/<rig>/scenario``
  (:mod:`teleop.shared.runtime.scenario_topic`): what a live log records as the scenario the rig ran.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from teleop.master_site.operator import OperatorInput
from teleop.shared.core.commands import KINDS
from teleop.shared.core.config import Scenario, scenario_toml
from teleop.shared.core.step import ENV_FREE, environment_params
from teleop.shared.log.provenance import provenance_fields
from teleop.shared.runtime.bus import Bus
from teleop.shared.runtime.epoch import Epoch, EpochService, resolve_master_epoch, wait_for_roles
from teleop.shared.runtime.events import Events, say
from teleop.shared.runtime.live_site import SiteModel
from teleop.shared.runtime.scenario_topic import ScenarioService, scenario_message
from teleop.shared.runtime.signals import StopFlag

__all__ = ["MasterSite"]

F64 = NDArray[np.float64]


class MasterSite:
    """The master's role in the site loop. ``scenario_name`` and ``overrides`` (``--set``) are what the
    scenario's provenance names; ``start_delay_s``: how far ahead a new rig's epoch lies;
    ``wait_for``: the roles that must be alive on the bus before the master takes an epoch."""

    role = "master"
    rx_key = "channel/to_master"
    command_kinds = KINDS

    def __init__(
        self, s: Scenario, scenario_name: str, overrides: list[str], start_delay_s: float, wait_for: Sequence[str] = ()
    ) -> None:
        self.scenario = s
        self.wait_for = tuple(wait_for)
        self.scenario_name = scenario_name
        self.overrides = list(overrides)
        self.start_delay_s = start_delay_s
        _, env_p = environment_params(s.environment)  # unused under ENV_FREE; the simulator passes the same
        self.model = SiteModel(s, s.master, s.control.k_m, True, ENV_FREE, env_p, 0.0)
        self.operator = OperatorInput(s.operator, s.base_dir, self.model.m, s.run.dt_s)
        self._scenario_service: ScenarioService | None = None

    def warm_up(self) -> None:
        """Compile the model's step functions and evaluate the operator's first block."""
        self.model.warm_up()
        self.operator.warm_up()

    def join(self, bus: Bus, stop: StopFlag, events: Events, quiet: bool) -> EpochService | None:
        """The running rig's epoch or a new one, announced from now on; the scenario put and served
        (None: stopped while waiting for ``wait_for``)."""
        s = self.scenario
        if not wait_for_roles(bus, self.wait_for, stop, None if quiet else lambda m: say(self.role, m)):
            return None
        epoch, reused = resolve_master_epoch(bus, s.run.rate_hz, self.model.n, self.start_delay_s)
        if not quiet:
            say(self.role, ("joined the running rig" if reused else "new rig") + f", epoch_ns {epoch.epoch_ns}")
        service = EpochService(bus, epoch, announce=True)
        fields = provenance_fields("teleop master", self.scenario_name, self.overrides) | {"rig": bus.rig}
        self._scenario_service = ScenarioService(bus, scenario_message(scenario_toml(s), fields))
        return service

    def serve(self) -> None:
        """Answer the queries for the scenario."""
        if self._scenario_service is not None:
            self._scenario_service.poll()

    def force(self, k: int, t: float) -> F64:
        """F_h at tick k: scripted + pulses + handle (the handle needs the end effector's x, ẋ)."""
        opin = self.operator
        if opin.needs_task_state:
            x, xd = self.model.task_state()
            return opin.force(k, t, x, xd)
        return opin.force(k, t)

    def reported_force(self, f_task: F64, q: F64, qd: F64, tau: F64) -> F64:
        """F_h, the force of the tick."""
        return f_task

    def apply(self, cmd: dict[str, Any], t: float) -> str | None:
        """Every kind, within the scenario's ``[operator]`` limits (:meth:`OperatorInput.apply`)."""
        return self.operator.apply(cmd, t)

    def follow_epoch(self, t: float, events: Events) -> Epoch | None:
        """None: the master's epoch is the rig's (it announces it, it follows no one's)."""
        return None

    def summary(self) -> dict[str, Any]:
        """No bad epoch messages (it watches none), and what the operator did."""
        opin = self.operator
        return {
            "bad_epoch": 0,
            "operator": {
                "accepted": opin.accepted,
                "rejected": dict(opin.rejected),
                "saturated_ticks": opin.saturated_ticks,
            },
        }
