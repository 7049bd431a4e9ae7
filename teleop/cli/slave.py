"""``teleop slave SCENARIO``: the slave site of the live rig (its robot, its environment, its tick)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import add_site_arguments

    add_site_arguments(p, "slave")


def run(args: argparse.Namespace) -> int:
    from teleop.shared.runtime.live_site import run_site

    return run_site(args, "slave")
