"""``teleop scenarios``: the shipped scenarios, one line each (name and title); ``-v`` adds each one's
description and file."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-v", "--verbose", action="store_true", help="also each scenario's description and file")


def run(args: argparse.Namespace) -> int:
    from teleop.scenarios import shipped
    from teleop.shared.core.config import load_scenario

    rows = [(name, load_scenario(path, [])) for name, path in shipped()]
    width = max(len(name) for name, _ in rows)
    for (name, s), (_, path) in zip(rows, shipped(), strict=True):
        print(f"{name:<{width}}  {s.title or '(no title)'}")
        if args.verbose:
            for line in s.description.strip().splitlines():
                print(f"{'':<{width}}    {line.strip()}")
            print(f"{'':<{width}}    file: {path}")
    return 0
