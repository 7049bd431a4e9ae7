"""Run the real ``teleop`` command (or any child) from tests: its own session, killed by PID if it
outlives the timeout."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TELEOP = str(ROOT / ".venv" / "bin" / "teleop")


def teleop(*args: str, timeout: float = 120.0, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``teleop ARGS...`` in the repo root and return its exit code and output."""
    return run([TELEOP, *args], timeout, env)


def run(argv: list[str], timeout: float = 120.0, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``argv`` in the repo root in a session of its own; return its exit code and output."""
    p = subprocess.Popen(
        argv,
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def teleop_main(*args: str) -> subprocess.CompletedProcess[str]:
    """``teleop ARGS...`` through :func:`teleop.cli.main.main` in this process, its stdout and stderr taken
    as text: the command's code without a process start, for tests of what a command computes (exit
    codes, signals and the stderr of a real process are :func:`teleop`'s)."""
    from teleop.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(args))
    return subprocess.CompletedProcess(["teleop", *args], rc, out.getvalue(), err.getvalue())
