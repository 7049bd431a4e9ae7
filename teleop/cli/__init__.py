"""The ``teleop`` command: :mod:`teleop.cli.main` dispatches to one module per subcommand.

:func:`main` is the console entry point. It imports nothing heavy itself, so a Ctrl-C while the
command's modules are still importing is handled here, as one during the command's start-up.
"""

from __future__ import annotations

import sys

# Commands that run until stopped: for them SIGINT means "stop", and a stop is a success (exit 0).
RUNNING_COMMANDS = frozenset({"master", "slave", "channel", "record", "router", "dashboard", "up"})


def interrupted(command: str) -> int:
    """The exit status of a Ctrl-C before ``command`` had set up its own stop handling (still
    importing or warming up: nothing was opened yet, or its ``finally`` blocks ran): 0 for a rig
    process, stopped as asked; otherwise 130 and one line."""
    # CPython (3.11) notes a KeyboardInterrupt that escapes code run from a string (``exec`` of a
    # dataclass's generated methods, during an import) and then exits by SIGINT even though it was
    # handled; running a string resets that note.
    exec("None")
    if command == "up" and sys.stderr is not None:  # it had started no child yet
        sys.stderr.write("[up] done; no log written (stopped before the rig started)\n")
    if command in RUNNING_COMMANDS:
        return 0
    if sys.stderr is not None:
        sys.stderr.write(f"teleop {command}: interrupted (SIGINT)\n")
    return 130


def main() -> int:
    """``teleop``: :func:`teleop.cli.main.main` on the command line's arguments."""
    try:
        from teleop.cli.main import main as run
    except KeyboardInterrupt:
        return interrupted((sys.argv[1:2] or [""])[0])
    return run()
