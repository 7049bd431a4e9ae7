"""``teleop channel SCENARIO``: the relay between the sites (the scenario's loss model, delay, jitter)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import add_relay_arguments

    add_relay_arguments(p)


def run(args: argparse.Namespace) -> int:
    from teleop.channel.node import RelayRun
    from teleop.channel.node import run as run_channel
    from teleop.shared.runtime.session import BusSettings

    return run_channel(
        RelayRun(
            scenario=str(args.scenario),
            overrides=tuple(args.set),
            bus=BusSettings.of(args),
            rt_priority=args.rt_priority,
            duration_s=args.duration,
            quiet=bool(args.quiet),
        )
    )
