"""``teleop``: one entry point, one subcommand per task.

Each subcommand lives in its own module with ``add_arguments(parser)`` and ``run(args) -> int``;
modules import their heavy dependencies inside ``run`` so ``teleop --help`` stays fast.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib
import os
import signal
import sys
from typing import NoReturn

from teleop.cli import interrupted
from teleop.shared.core.config import ConfigError
from teleop.shared.core.errors import UserError
from teleop.shared.runtime.parent import PARENT_DEATH_SIGNAL

# name → (module, one-line help). The order is the order of ``teleop --help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "scenarios": ("teleop.cli.scenarios", "list the shipped scenarios, one line each"),
    "sim": ("teleop.cli.sim", "simulate a scenario offline (lockstep) and write its MCAP log"),
    "sweep": ("teleop.cli.sweep", "run a scenario over a grid or sample of its fields: metrics table and figures"),
    "certs": ("teleop.cli.certs", "make the secure bus: a CA, certificates, passwords, access control"),
    "inspect": ("teleop.cli.inspect", "summarise an MCAP log: topics, rates, tracking, channel energy, seq gaps"),
    "plot": ("teleop.cli.plot", "plot an MCAP log: positions, tracking error, waves, L(t), channel energy"),
    "replay": ("teleop.cli.replay", "re-run a recorded run with its operator force, the same or a changed channel"),
    "figures": ("teleop.cli.figures", "regenerate the paper's simulation figures (and the L(t) forms) as PNGs"),
    "dashboard": ("teleop.cli.dashboard", "live Viser dashboard: watch and drive a rig from a browser"),
    "master": ("teleop.cli.master", "live rig: the master site (operator side), one process at run.rate_hz"),
    "slave": ("teleop.cli.slave", "live rig: the slave site (environment side), one process at run.rate_hz"),
    "channel": ("teleop.cli.channel", "live rig: the relay between the sites (loss model, delay, jitter)"),
    "record": ("teleop.cli.record", "live rig: record every topic of a rig to MCAP"),
    "recover": ("teleop.cli.recover", "rebuild an MCAP log whose writer was killed"),
    "router": ("teleop.cli.router", "live rig: a Zenoh router for discovery"),
    "up": ("teleop.cli.up", "the whole live rig: router, relay, sites, recorder (and dashboard); Ctrl-C stops it"),
}


PARENT_ENV = "TELEOP_PARENT_PID"  # set by ``teleop up`` for its children
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> bool:
    """A child of ``teleop up`` (``TELEOP_PARENT_PID`` set): have the kernel send
    ``PARENT_DEATH_SIGNAL`` (SIGUSR1) when ``up`` dies, however it dies, so a SIGKILLed
    ``up`` leaves no rig running (each child then stops cleanly, see ``teleop.shared.runtime.signals.StopFlag``: the
    recorder finishes its file). Linux only; returns whether it was armed."""
    pid = os.environ.pop(PARENT_ENV, None)  # not inherited further
    if not pid or not pid.isdigit():
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if int(libc.prctl(_PR_SET_PDEATHSIG, int(PARENT_DEATH_SIGNAL), 0, 0, 0)) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != int(pid):  # up died before the request was in place
        os.kill(os.getpid(), PARENT_DEATH_SIGNAL)
    return True


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line (the usage block it prints first made a bad option
    several lines, where every other bad input is one): ``teleop sim: error: … (see teleop sim --help)``."""

    def error(self, message: str) -> NoReturn:
        name = self.prog if self.prog.startswith("teleop") else f"teleop {self.prog}"
        self.exit(2, f"{name}: error: {message} (see {name} --help)\n")


class _Version(argparse.Action):
    """``--version``: asks git for the commit only when used (``teleop`` starts without a subprocess)."""

    def __init__(self, option_strings: list[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        from teleop.shared.core.version import version_line

        print(version_line())
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="teleop",
        description="Bilateral teleoperation with wave variables under data loss "
        "(Bakhshi et al.): offline simulator, live Zenoh rig, MCAP logs, Viser dashboard.",
    )
    p.add_argument("--version", action=_Version, help="print the version (and git commit) and exit")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (mod, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        importlib.import_module(mod).add_arguments(sp)
        sp.set_defaults(_module=mod)
    return p


PATH_DESTS = ("log", "out", "zenoh_config", "scenario")  # argparse dests that name files


def _check_no_empty_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """`--log ''` (an unset shell variable) once meant the default path: an empty path is an error,
    named as the command spells the argument (``--log``, ``-o/--out``, ``SCENARIO``)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[args.command]
    for action in sub._actions:
        if action.dest in PATH_DESTS and getattr(args, action.dest, None) == "":
            name = action.option_strings[-1] if action.option_strings else (action.metavar or action.dest.upper())
            hint = " (a file, or a shipped name such as paper_loss2)" if action.dest == "scenario" else ""
            raise UserError(f"{name}: an empty path{hint}")


def main(argv: list[str] | None = None) -> int:
    die_with_parent()
    args: argparse.Namespace | None = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "_module", None):
            parser.print_help()
            return 2
        _check_no_empty_paths(parser, args)
        rc: int = importlib.import_module(args._module).run(args)
        sys.stdout.flush()  # here, not at exit: a reader that went away is then the handler's below
    except (ConfigError, UserError) as e:
        print(f"teleop {args.command if args else ''}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout's reader went away (`teleop inspect LOG | head`): end quietly
        from teleop.shared.runtime.events import mute_stream

        mute_stream(sys.stdout)
        return 128 + signal.SIGPIPE  # as a tool killed by SIGPIPE (Python ignores the signal)
    except KeyboardInterrupt:
        return interrupted(args.command if args is not None else (sys.argv[1:2] or [""])[0])
    return rc
