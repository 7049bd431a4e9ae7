"""``teleop master SCENARIO``: the master site of the live rig (its operator, its robot, its tick)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import add_site_arguments

    add_site_arguments(p, "master")


def run(args: argparse.Namespace) -> int:
    """The site loop over the master's role (:class:`teleop.master_site.site.MasterSite`)."""
    from teleop.cli.rig_args import run_settings
    from teleop.master_site.site import MasterSite
    from teleop.shared.runtime.live_site import load_live_scenario, run_site

    s = load_live_scenario(args.scenario, list(args.set))
    site = MasterSite(s, str(args.scenario), list(args.set), args.start_delay, args.wait_for)
    return run_site(run_settings(args), site)
