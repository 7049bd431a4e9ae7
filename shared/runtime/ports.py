"""Free TCP ports for the processes a command starts (below the kernel's ephemeral range)."""

from __future__ import annotations

import random
import socket
from pathlib import Path

__all__ = ["free_port", "reserve_port"]


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


_HANDED_OUT: set[int] = set()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free now, below the kernel's ephemeral range: a port bound to 0 comes from
    that range, where any outgoing connection may take it before the listener that was meant to get
    it starts (seen: a master starting 5 s after ``teleop up`` chose its port). A port this process
    already handed out is never handed out again: ports chosen for processes that have not started
    yet are still free, and two of them must not get the same one."""
    hi = _ephemeral_low()
    lo = max(1024, hi - 12000)
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(lo, hi) if hi > lo else 0
        if port in _HANDED_OUT:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind((host, port))
            except OSError:
                continue
            port = int(sock.getsockname()[1])
        if port not in _HANDED_OUT:
            _HANDED_OUT.add(port)
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:  # crowded: let the kernel choose
        sock.bind((host, 0))
        port = int(sock.getsockname()[1])
    _HANDED_OUT.add(port)
    return port


def reserve_port(port: int) -> None:
    """A port chosen elsewhere (a user's ``--router-listen``): :func:`free_port` never returns it."""
    _HANDED_OUT.add(port)
