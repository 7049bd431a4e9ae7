"""The stop flag every process loop polls: SIGINT, SIGTERM, SIGHUP and the parent-death signal."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import time
from types import FrameType

from teleop.shared.runtime.parent import PARENT_DEATH_SIGNAL

__all__ = ["StopFlag"]


class StopFlag:
    """SIGINT/SIGTERM set a flag the loops poll, so every ``finally`` runs (sessions close, MCAP
    files finish) and the process exits 0. A second SIGINT/SIGTERM while stopping exits at once
    (status 1). SIGHUP (the terminal went away; left alone when ignored, as under ``nohup``) and
    ``teleop.shared.runtime.parent.PARENT_DEATH_SIGNAL`` only ever stop cleanly: the kernel sends the
    parent-death signal once per
    exiting thread of a multi-threaded parent, so repeats must not count as a second Ctrl-C.

    The handlers take no lock: a Python signal handler runs on the main thread between two bytecodes,
    so one that took a lock (``threading.Event.set`` does) deadlocks when the signal lands while the
    main thread holds it — seen as a process that never stopped after two quick signals. ``wait``
    sleeps on a self-pipe the handler writes to (``os.write`` is safe there) instead, in slices of at
    most ``_SLICE_S`` (a signal that lands just before the ``select`` call is seen by the next slice)."""

    _SLICE_S = 0.05

    def __init__(self) -> None:
        self._flag = False
        self.signal: int | None = None
        self._r, self._w = os.pipe()  # not inheritable: children never see it
        os.set_blocking(self._w, False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)
        signal.signal(PARENT_DEATH_SIGNAL, self._on_gone)
        if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
            signal.signal(signal.SIGHUP, self._on_gone)

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self._flag:
            raise SystemExit(1)
        self.signal = signum
        self.set()

    def _on_gone(self, signum: int, frame: FrameType | None) -> None:
        if not self._flag:
            self.signal = signum
        self.set()

    def set(self) -> None:
        self._flag = True
        with contextlib.suppress(OSError):  # full (already set) or closed
            os.write(self._w, b"x")

    def __bool__(self) -> bool:
        return self._flag

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s``; True if stopping (wakes early on a signal or ``set()``)."""
        deadline = time.monotonic() + timeout_s
        while not self._flag:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            select.select([self._r], [], [], min(left, self._SLICE_S))
        return self._flag
