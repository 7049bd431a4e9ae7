"""Command-line arguments of the rig's processes, declared here without importing what the
processes run (numba, the control loops), so every ``teleop`` command starts fast."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TYPE_CHECKING

from teleop.shared.core.numbers import finite_float
from teleop.shared.runtime.session import add_zenoh_arguments

if TYPE_CHECKING:
    from teleop.shared.runtime.live_site import RunSettings


def number(
    lo: float, hi: float, lo_open: bool = False, hi_open: bool = False, integer: bool = False
) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in [lo, hi] (or open at either end), else argparse's
    one-line error naming the option and the range (NaN, ``inf`` and 1e999 included)."""
    lb, rb = "(" if lo_open else "[", ")" if hi_open else "]"

    def parse(text: str) -> float:
        try:
            v: float = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}") from None
        f = finite_float(v)
        if f is None or f < lo or f > hi or (lo_open and f == lo) or (hi_open and f == hi):
            raise argparse.ArgumentTypeError(f"{text!r}: must be in {lb}{lo:g}, {hi:g}{rb}")
        return v

    return parse


POSITIVE = number(0.0, float("inf"), lo_open=True, hi_open=True)
RT_PRIORITY = number(0, 99, integer=True)
SPIN_US = number(0.0, 10_000.0)
PORT = number(1, 65535, integer=True)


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
        type=RT_PRIORITY,
        default=0,
        metavar="N",
        help=f"run {what} with SCHED_FIFO priority N if allowed (default 0: normal)",
    )
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")


WAITABLE_ROLES = ("recorder", "channel", "slave")


def _roles(text: str) -> tuple[str, ...]:
    """``--wait-for``: a comma-separated list of WAITABLE_ROLES."""
    roles = tuple(r.strip() for r in text.split(",") if r.strip())
    bad = [r for r in roles if r not in WAITABLE_ROLES]
    if bad or not roles:
        raise argparse.ArgumentTypeError(f"{text!r}: not a list of {', '.join(WAITABLE_ROLES)}")
    return roles


def add_site_arguments(p: argparse.ArgumentParser, role: str) -> None:
    """``teleop master|slave``."""
    add_scenario_arguments(p, "run.rate_hz=500")
    p.add_argument(
        "--duration",
        type=POSITIVE,
        metavar="S",
        help="stop by itself at rig time S (default: run until SIGINT/SIGTERM)",
    )
    if role == "master":
        p.add_argument(
            "--start-delay",
            type=number(0.0, 60.0, hi_open=True),  # followers ignore an epoch more than 60 s ahead
            default=1.0,
            metavar="S",
            help="a new rig starts S seconds after the master announces it (default 1)",
        )
        p.add_argument(
            "--wait-for",
            type=_roles,
            default=(),
            metavar="ROLES",
            help="start the rig only once these processes are alive on the bus (comma-separated, of "
            "recorder, channel, slave; teleop up starts the master with the others and passes all three)",
        )
    p.add_argument(
        "--spin-us",
        type=SPIN_US,
        default=50.0,
        metavar="US",
        help="spin this long before each deadline instead of sleeping (default 50)",
    )
    add_process_arguments(p, "the loop")
    add_zenoh_arguments(p)


def add_relay_arguments(p: argparse.ArgumentParser) -> None:
    """``teleop channel``."""
    add_scenario_arguments(p)
    p.add_argument("--duration", type=POSITIVE, metavar="S", help="stop by itself at rig time S")
    add_process_arguments(p, "the relay")
    add_zenoh_arguments(p)


def run_settings(args: argparse.Namespace) -> RunSettings:
    """A site's run settings from its flags (:func:`add_site_arguments`)."""
    from teleop.shared.runtime.live_site import RunSettings
    from teleop.shared.runtime.session import BusSettings

    return RunSettings(
        bus=BusSettings.of(args),
        rt_priority=args.rt_priority,
        spin_us=args.spin_us,
        duration_s=args.duration,
        quiet=bool(getattr(args, "quiet", False)),
    )
