"""Command-line arguments of the rig's processes, declared here without importing what the
processes run (numba, the control loops), so every ``teleop`` command starts fast."""

from __future__ import annotations

import argparse

from shared.bus import add_zenoh_arguments


def add_scenario_arguments(p: argparse.ArgumentParser, example: str = "channel.loss.rate=0.05") -> None:
    """The positional SCENARIO (a shipped name or a file) and the repeatable ``--set KEY=VALUE``."""
    p.add_argument("scenario", help="scenario TOML file, or the name of a shipped one (e.g. paper_loss2)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help=f"override a scenario field, e.g. --set {example} (repeatable)",
    )


def add_process_arguments(p: argparse.ArgumentParser, what: str) -> None:
    """``--rt-priority N`` (SCHED_FIFO for ``what`` where allowed) and ``--quiet``, as the rig's real-time
    processes (the sites and the relay) take them."""
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help=f"run {what} with SCHED_FIFO priority N if allowed (default 0: normal)",
    )
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")


def add_site_arguments(p: argparse.ArgumentParser, role: str) -> None:
    """``teleop master|slave``."""
    add_scenario_arguments(p, "run.rate_hz=500")
    p.add_argument(
        "--duration", type=float, metavar="S", help="stop by itself at rig time S (default: run until SIGINT/SIGTERM)"
    )
    if role == "master":
        p.add_argument(
            "--start-delay",
            type=float,
            default=1.0,
            metavar="S",
            help="a new rig starts S seconds after the master announces it (default 1)",
        )
    p.add_argument(
        "--spin-us",
        type=float,
        default=50.0,
        metavar="US",
        help="spin this long before each deadline instead of sleeping (default 50)",
    )
    add_process_arguments(p, "the loop")
    add_zenoh_arguments(p)


def add_relay_arguments(p: argparse.ArgumentParser) -> None:
    """``teleop channel``."""
    add_scenario_arguments(p)
    p.add_argument("--duration", type=float, metavar="S", help="stop by itself at rig time S")
    add_process_arguments(p, "the relay")
    add_zenoh_arguments(p)
