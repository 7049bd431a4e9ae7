"""``teleop dashboard [--rig NAME] [--port 8080] [--host 127.0.0.1] [--operator-hash FILE]``: the live
Viser dashboard (its controls locked behind the operator password with ``--operator-hash``)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import PORT, POSITIVE, number
    from teleop.shared.runtime.session import add_zenoh_arguments

    p.add_argument("--port", type=PORT, default=8080, help="HTTP port of the page (default: 8080)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (default: 127.0.0.1, this machine only; 0.0.0.0 for all)",
    )
    p.add_argument(
        "--scenario",
        metavar="TOML",
        help="the rig's scenario, for the geometry, gains and environment drawn (default: guessed "
        "from the rig's epoch message)",
    )
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override a field of --scenario, as the rig's processes were (repeatable)",
    )
    p.add_argument("--rate-hz", type=number(0.1, 240.0), default=30.0, help="scene update rate (default: 30)")
    p.add_argument(
        "--chart-hz",
        type=number(0.1, 30.0),
        default=2.0,
        help="chart refresh rate (default: 2; each refresh re-sends the 15 s window, and browsers without a "
        "GPU spend most of their time on it)",
    )
    p.add_argument(
        "--operator-hash",
        metavar="FILE",
        help="lock the page's controls behind the operator password whose hash FILE holds (operator.hash "
        "of `teleop certs`; the password is in operator-password.txt); viewing stays open",
    )
    p.add_argument("--duration", type=POSITIVE, metavar="S", help="exit after this many seconds (for benchmarks)")
    add_zenoh_arguments(p)


def run(args: argparse.Namespace) -> int:
    from teleop.dashboard.app import run as run_dashboard

    return run_dashboard(args)
