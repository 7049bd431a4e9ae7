"""``teleop channel SCENARIO``: the relay between the sites (the scenario's loss model, delay, jitter)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import add_relay_arguments

    add_relay_arguments(p)


def run(args: argparse.Namespace) -> int:
    from teleop.channel.node import run as run_channel

    return run_channel(args)
