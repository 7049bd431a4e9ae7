"""Benchmark-only: turns ``teleop channel`` into a *null relay* that forwards every wave as it came
(plus ``"L": 1.0``), with no decoding, validation, loss decision, delay or energy booking.

``bench_rig.py --null-relay`` puts this folder on ``PYTHONPATH`` for the rig it starts, so Python
imports this module at start-up in every process of the rig; only the relay's process (``teleop.cli.main
channel``) is changed. It measures the floor of the rig's one-way latency for a relay whose own work
costs nothing: the same processes, sessions, keys, subscribers, scheduling and fan-out as the real
rig, with the relay's per-packet Python removed. Never used outside the benchmark.
"""

from __future__ import annotations

import os
import sys
from typing import Any


def _null_receive(
    self: Any, direction: int, data: Any, now_tick: int, origin_ns: int = 0
) -> list[tuple[int, bytes, int]]:
    """RelayCore.receive replaced: the packet (bytes or the sample's ZBytes) goes out at once, unchanged
    but for the factor L = 1."""
    raw = data if isinstance(data, bytes) else data.to_bytes()
    return [(direction, raw[:-1] + b',"L":1.0}', origin_ns)]


def _install() -> None:
    argv = getattr(sys, "orig_argv", sys.argv)
    if not {"teleop.cli", "teleop.cli.main"} & set(argv) or "channel" not in argv:
        return
    sys.path.insert(0, os.getcwd())  # as ``-m`` will: the repository the rig runs from
    from teleop.channel.relay import RelayCore

    RelayCore.receive = _null_receive  # type: ignore[method-assign]


_install()
