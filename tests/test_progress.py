"""Progress on stderr: shown when stderr is a terminal (a real pty), never with ``--quiet``, never
when stderr is a pipe; the command's own output is the same either way."""

from __future__ import annotations

import os
import pty
import select
import signal
import subprocess
import termios
import time
from pathlib import Path

import pytest

from tests.cli_util import ROOT, TELEOP, teleop

pytestmark = pytest.mark.live


def _on_pty(*args: str, timeout_s: float = 180.0) -> tuple[int, str, bytes]:
    """``teleop ARGS`` with stderr on a pty (stdout a pipe): exit code, stdout, what the pty got."""
    master, slave = pty.openpty()
    termios.tcsetwinsize(slave, (24, 400))  # wide enough that no path in a line is cut short with "…"
    p = subprocess.Popen(
        [TELEOP, *args],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=slave,
        start_new_session=True,
    )
    os.close(slave)
    got = b""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(master, 1 << 16)
                except OSError:  # EIO: the child closed its end
                    break
                if not chunk:
                    break
                got += chunk
            elif p.poll() is not None:
                break
        assert p.stdout is not None
        out = p.stdout.read().decode()
        rc = p.wait(30)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        if p.stdout is not None:
            p.stdout.close()
        os.close(master)
    return rc, out, got


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("progress") / "run.mcap"
    r = teleop("sim", "paper_loss2", "--duration", "20", "--log", str(log))
    assert r.returncode == 0, r.stderr
    return log


def test_sim_shows_progress_on_a_terminal_only(tmp_path: Path) -> None:
    log = tmp_path / "a.mcap"
    rc, out, tty = _on_pty("sim", "paper_loss2", "--duration", "20", "--log", str(log))
    assert rc == 0
    assert b"simulating" in tty and f"writing {log}".encode() in tty
    assert "tracking error" in out and b"tracking error" not in tty  # the summary stays on stdout

    rc, out_q, tty_q = _on_pty("sim", "paper_loss2", "--duration", "20", "--log", str(log), "--quiet")
    assert rc == 0 and tty_q == b"" and "tracking error" in out_q

    piped = teleop("sim", "paper_loss2", "--duration", "20", "--log", str(log))
    assert piped.returncode == 0 and piped.stderr == ""


@pytest.mark.parametrize(
    ("argv", "label"),
    [
        (["inspect", "{log}"], b"reading"),
        (["plot", "{log}", "-o", "{tmp}/p.png"], b"reading"),
        (["figures", "--quick", "--only", "sim1", "--out", "{tmp}/figs"], b"figure"),
    ],
)
def test_log_commands_show_progress_on_a_terminal_only(
    sim_log: Path, tmp_path: Path, argv: list[str], label: bytes
) -> None:
    args = [a.format(log=sim_log, tmp=tmp_path) for a in argv]
    rc, out, tty = _on_pty(*args)
    assert rc == 0 and label in tty and out
    rc, out_q, tty_q = _on_pty(*args, "--quiet")
    assert rc == 0 and tty_q == b"" and out_q.splitlines()[:1] == out.splitlines()[:1]
    piped = teleop(*args)
    assert piped.returncode == 0 and piped.stderr == ""
