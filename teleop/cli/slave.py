"""``teleop slave SCENARIO``: the slave site of the live rig (its robot, its environment, its tick)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import add_site_arguments

    add_site_arguments(p, "slave")


def run(args: argparse.Namespace) -> int:
    """The site loop over the slave's role (:class:`teleop.slave_site.site.SlaveSite`)."""
    from teleop.cli.rig_args import run_settings
    from teleop.shared.runtime.live_site import load_live_scenario, run_site
    from teleop.slave_site.site import SlaveSite

    return run_site(run_settings(args), SlaveSite(load_live_scenario(args.scenario, list(args.set))))
