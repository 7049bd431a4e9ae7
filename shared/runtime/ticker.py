"""Absolute-deadline ticks on the rig's time axis.

Tick k is due at ``epoch_ns + k·period`` (wall clock, shared by every process of the rig, see
:mod:`teleop.shared.runtime.epoch`). The epoch is mapped once onto the monotonic clock, so a wall-clock step during
a run does not move the deadlines. Waiting sleeps until ``spin_us`` before the deadline and then
spins: a plain sleep starts ~15–100 µs late here (timer slack shortened to 10 µs), sleep + 50 µs of
spin ≈ 1 µs when the core is free. Spinning longer (200 µs) bought nothing in the whole rig:
two spinning sites took the CPU the relay and recorder need, and misses went up.

A tick is never skipped while the process is less than ``max_behind_s`` (1 s) behind: late ticks run
back to back (so senders' ``seq`` has no gaps and the simulated robot stays on the simulator's grid);
further behind (a suspended or starved process), the ticker jumps to the current tick and reports how
many it skipped.
"""

from __future__ import annotations

import ctypes
import os
import threading
import time

__all__ = ["Ticker", "set_realtime", "set_timer_slack"]

_PR_SET_TIMERSLACK = 29


def set_timer_slack(ns: int = 10_000) -> bool:
    """Shorten the kernel's timer slack (default 50 µs) for this thread so sleeps end closer to their
    target. Linux only; returns False where it is not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_TIMERSLACK, ns, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def set_realtime(priority: int) -> str:
    """Try SCHED_FIFO at ``priority`` (needs CAP_SYS_NICE); returns a one-line outcome for the log."""
    if priority <= 0:
        return "normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        return f"SCHED_FIFO {priority} not available ({e}); normal scheduling"
    return f"SCHED_FIFO priority {priority}"


class Ticker:
    """Deadlines of tick k on the rig axis; ``wait(k)`` returns how late tick k started, in ns."""

    def __init__(self, epoch_ns: int, rate_hz: float, spin_us: float = 50.0, max_behind_s: float = 1.0) -> None:
        self.epoch_ns = epoch_ns
        self.rate_hz = rate_hz
        self.period_ns = 1e9 / rate_hz
        self.spin_ns = int(min(spin_us * 1000, 0.4 * self.period_ns))  # at 4 kHz, no more than 100 µs
        self.max_behind = max(1, int(max_behind_s * rate_hz))
        # wall = mono + offset; take the tightest of a few readings.
        best = None
        for _ in range(5):
            a = time.monotonic_ns()
            w = time.time_ns()
            b = time.monotonic_ns()
            if best is None or b - a < best[0]:
                best = (b - a, w - (a + b) // 2)
        assert best is not None
        self.offset_ns = best[1]
        self.epoch_mono_ns = epoch_ns - self.offset_ns

    def deadline_mono_ns(self, k: int) -> int:
        return self.epoch_mono_ns + round(k * self.period_ns)

    def wall_ns(self, k: int) -> int:
        """Wall-clock ns at which tick k is due."""
        return self.epoch_ns + round(k * self.period_ns)

    def current_tick(self) -> int:
        """The tick whose interval contains now (−1 before the epoch... or earlier)."""
        return int((time.monotonic_ns() - self.epoch_mono_ns) // self.period_ns)

    def first_tick(self) -> int:
        """The first tick not yet due: 0 before the epoch, else the next one."""
        now = time.monotonic_ns() - self.epoch_mono_ns
        if now <= 0:
            return 0
        return int(now // self.period_ns) + 1

    def wait(self, k: int, stop: object = None, phase: float = 0.0) -> int:
        """Sleep (then spin) until tick k (+ ``phase`` of a period) is due; returns lateness in ns
        (≥ 0). ``stop`` (any object with truth value) is checked while sleeping long stretches, e.g.
        before the epoch."""
        deadline = self.deadline_mono_ns(k) + round(phase * self.period_ns)
        while True:
            now = time.monotonic_ns()
            remaining = deadline - now - self.spin_ns
            if remaining <= 0:
                break
            if stop is not None and stop:
                return max(0, now - deadline)
            time.sleep(min(remaining, 200_000_000) / 1e9)
        while (now := time.monotonic_ns()) < deadline:
            pass
        return now - deadline

    def sleep_until(self, k: int, wake: threading.Event, stop: object = None, phase: float = 0.0) -> bool:
        """Sleep until tick k (+ ``phase`` of a period) is due — True — or until ``wake`` is set or
        ``stop`` is true — False. No spin: for a loop that must react to other threads' news."""
        deadline = self.deadline_mono_ns(k) + round(phase * self.period_ns)
        while True:
            remaining = deadline - time.monotonic_ns()
            if remaining <= 0:
                return True
            if stop is not None and stop:
                return False
            if wake.wait(min(remaining, 50_000_000) / 1e9):
                return False

    def next(self, k: int) -> tuple[int, int]:
        """(next tick, ticks skipped): k + 1 unless more than ``max_behind_s`` behind."""
        cur = self.current_tick()
        if cur - (k + 1) > self.max_behind:
            return cur, cur - (k + 1)
        return k + 1, 0
