"""The signal a child of ``teleop up`` gets when ``up`` dies (``teleop.cli.main.die_with_parent`` arms it;
``teleop.shared.runtime.signals.StopFlag`` turns it into a clean stop)."""

from __future__ import annotations

import signal

__all__ = ["PARENT_DEATH_SIGNAL"]

PARENT_DEATH_SIGNAL = signal.SIGUSR1
