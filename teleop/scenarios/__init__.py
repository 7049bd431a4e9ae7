"""Scenario files shipped with teleop (the paper's settings and a few more)."""

from __future__ import annotations

import argparse
from pathlib import Path

DIR = Path(__file__).resolve().parent


def path(name: str) -> Path:
    """A shipped scenario by name (``paper_loss2``) or a path to a file."""
    p = DIR / f"{name}.toml"
    return p if p.is_file() else Path(name)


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
