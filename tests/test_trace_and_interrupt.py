"""Hostile trace files and an interrupted ``teleop sim``, with real processes.

A trace is bounded (size, rows, line length; only regular files) and every problem is one line that
echoes at most a short, printable excerpt of the file, in bounded memory; ``teleop up`` refuses a bad
trace before it starts any process. SIGINT/SIGTERM in a long ``teleop sim`` end it with 130/143 and
one line, leaving no file behind (it crashed with SIGSEGV when the signal landed in the compiled
loop). Each test failed on the code before its fix."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from teleop.shared.core.forces import TRACE_MAX_LINE_BYTES, TRACE_MAX_ROWS
from tests.cli_util import ROOT, TELEOP, run

pytestmark = pytest.mark.live

# Peak memory of a `teleop sim` that stops at its trace: its imports (numpy, numba) take ≈ 170 MB
# here; the trace files below are up to 1 GiB, so a whole read is far above this.
RSS_LIMIT_KB = 450 * 1024

# Runs the command given as its arguments and prints its exit status, output and peak RSS as JSON
# (RUSAGE_CHILDREN of this wrapper: the command is its only child).
_MEASURE = """
import json, resource, subprocess, sys
p = subprocess.run(sys.argv[1:], capture_output=True, text=True)
rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"rc": p.returncode, "out": p.stdout, "err": p.stderr, "rss_kb": rss}))
"""


def _measured(*args: str, timeout: float = 120.0) -> dict[str, Any]:
    """``teleop ARGS`` in a session of its own; its exit status, stdout, stderr and peak RSS (kB)."""
    res = run([sys.executable, "-c", _MEASURE, TELEOP, *args], timeout)
    assert res.returncode == 0, res.stderr
    out: dict[str, Any] = json.loads(res.stdout)
    return out


def _one_line(res: dict[str, Any]) -> str:
    lines = res["err"].strip().splitlines()
    assert res["rc"] == 2 and len(lines) == 1 and "Traceback" not in res["err"], res["err"][:2000]
    return str(lines[0])


def _trace_args(path: Path) -> list[str]:
    return ["--set", "operator.kind='trace'", "--set", f"operator.file='{path}'"]


def _hostile_traces(tmp: Path) -> dict[str, tuple[Path, str]]:
    """name → (trace file, what its error must say)."""
    sparse = tmp / "sparse.csv"
    with sparse.open("wb") as f:
        f.truncate(1 << 30)  # 1 GiB of zeros that take no disk
    fifo = tmp / "fifo.csv"
    os.mkfifo(fifo)
    long_line = tmp / "long.csv"
    long_line.write_bytes(b"t, f\n0, 0\n" + b"7" * (1 << 20) + b", 1\n")  # a 1 MiB line of digits
    rows = tmp / "rows.csv"
    rows.write_text("".join(f"{i},0\n" for i in range(TRACE_MAX_ROWS + 1)))
    garbage = tmp / "garbage.csv"
    garbage.write_bytes(b"0, 0\n\x1b[2J\x1b[31m" + b"A" * 500 + b"\n")  # escape sequences, then noise
    return {
        "sparse 1 GiB": (sparse, "1,073,741,824 bytes"),
        "/dev/zero": (Path("/dev/zero"), "not a regular file"),
        "FIFO": (fifo, "not a regular file"),
        "long line": (long_line, f"long.csv:3: a line longer than {TRACE_MAX_LINE_BYTES} bytes"),
        "too many rows": (rows, f"rows.csv:{TRACE_MAX_ROWS + 1}: more than {TRACE_MAX_ROWS:,} rows"),
        "garbage": (garbage, 'garbage.csv:2: not numbers: "?[2J?[31m' + "A" * 23 + '" ...'),
    }


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    return _hostile_traces(tmp_path_factory.mktemp("traces"))


@pytest.mark.parametrize("name", ["sparse 1 GiB", "/dev/zero", "FIFO", "long line", "too many rows", "garbage"])
def test_a_hostile_trace_is_one_short_line_in_bounded_memory(name: str, hostile: dict[str, tuple[Path, str]]) -> None:
    """The sparse file was read whole (1 GiB, then its repr in the error: 8 GiB and killed), a FIFO
    blocked, a long line or garbage was echoed in full, and any number of rows was taken."""
    path, phrase = hostile[name]
    res = _measured("sim", "paper_loss2", "--duration", "1", *_trace_args(path))
    line = _one_line(res)
    assert phrase in line and str(path) in line, line
    assert len(line) < 250 and "\x1b" not in line, line
    assert res["rss_kb"] < RSS_LIMIT_KB, f"peak RSS {res['rss_kb'] / 1024:.0f} MB"


def test_load_trace_itself_refuses_what_never_ends(tmp_path: Path) -> None:
    """`load_trace` (what the master calls too), reached past the scenario's own check: /dev/zero,
    a FIFO and a /proc file whose size says nothing, under an address-space limit of 1 GiB (the
    old reader ran out of it on /dev/zero and blocked on the FIFO)."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    script = f"""
import resource
resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
from pathlib import Path
import teleop.shared.core.forces as forces
from teleop.shared.core.config import ConfigError
forces.TRACE_MAX_BYTES = 64  # /proc/self/maps has a size of 0 and more than 64 bytes of text
for p in ("/dev/zero", {str(fifo)!r}, "/proc/self/maps"):
    try:
        forces.load_trace(Path(p), 1)
    except ConfigError as e:
        print(e)
"""
    res = run([sys.executable, "-c", script], timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.splitlines()
    assert len(lines) == 3, res.stdout
    assert "/dev/zero: not a regular file (a character device)" in lines[0]
    assert "fifo: not a regular file (a FIFO)" in lines[1]
    assert "/proc/self/maps:" in lines[2] and "goes on past 64 bytes" in lines[2]


def test_a_good_trace_still_drives_the_master(tmp_path: Path) -> None:
    trace = tmp_path / "f.csv"
    trace.write_bytes(b"\xef\xbb\xbft, f\n# a comment\n0, 0\n\n0.5, 1\n1.0, 0\n")  # BOM, header, comment, blank
    res = _measured("sim", "paper_loss2", "--duration", "1.5", "--json", *_trace_args(trace))
    assert res["rc"] == 0, res["err"]
    assert json.loads(res["out"])["rms_error"] > 0
    trace.write_text("0, 0\n0.5, 1\n0.5, 2\n")
    line = _one_line(_measured("sim", "paper_loss2", *_trace_args(trace)))
    assert "f.csv:3: t must be strictly increasing, got 0.5 after 0.5" in line


@pytest.mark.parametrize("name", ["sparse 1 GiB", "garbage"])
def test_up_refuses_a_bad_trace_before_starting_anything(
    name: str, hostile: dict[str, tuple[Path, str]], tmp_path: Path
) -> None:
    """`teleop up` started the router, recorder, relay and sites, and the master then failed on the
    trace (exit 1, a log file left)."""
    path, phrase = hostile[name]
    log = tmp_path / "up.mcap"
    res = _measured(
        "up", "--no-dashboard", "--duration", "2", "--rig", f"tr{os.getpid()}", "--log", str(log), *_trace_args(path)
    )
    assert phrase in _one_line(res)
    assert res["out"] == "" and not log.exists()  # not even its "rig ...: starting" line
    assert res["rss_kb"] < RSS_LIMIT_KB


def _interrupt(args: list[str], delay_s: float, sig: int) -> subprocess.CompletedProcess[str]:
    """Start ``teleop ARGS``, send ``sig`` after ``delay_s``, return how it ended."""
    p = subprocess.Popen(
        [TELEOP, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        time.sleep(delay_s)
        p.send_signal(sig)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


# (delay, signal, --duration, whether a log exists already). 1500 s: the compiled loop runs for
# several seconds, so 1–3 s land in it (or just before it); 600 s: the simulation takes a few seconds
# and its log tens, so 4 s lands in the writing (or, on a slow machine, in the simulation).
INTERRUPTS = [
    pytest.param(1.0, signal.SIGINT, 1500, False, id="SIGINT-1s"),
    pytest.param(2.0, signal.SIGINT, 1500, True, id="SIGINT-2s-existing-log"),
    pytest.param(3.0, signal.SIGINT, 1500, False, id="SIGINT-3s"),
    pytest.param(2.5, signal.SIGTERM, 1500, True, id="SIGTERM-2.5s-existing-log"),
    pytest.param(4.0, signal.SIGINT, 600, True, id="SIGINT-while-writing-the-log"),
]


@pytest.mark.parametrize(("delay_s", "sig", "duration_s", "existing"), INTERRUPTS)
def test_sim_interrupted_exits_with_one_line_and_leaves_no_file(
    tmp_path: Path, delay_s: float, sig: int, duration_s: int, existing: bool
) -> None:
    """It died of SIGSEGV (139) when SIGINT landed in the compiled loop (numba's boxing of the
    returned arrays ran the KeyboardInterrupt), and said nothing when it landed elsewhere."""
    log = tmp_path / "run.mcap"
    if existing:
        log.write_bytes(b"an earlier log")
    res = _interrupt(["sim", "paper_loss2", "--duration", str(duration_s), "--log", str(log)], delay_s, sig)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 128 + sig, (res.returncode, res.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("teleop sim: interrupted"), res.stderr[-2000:]
    assert res.stdout == ""
    if lines[0].startswith(f"teleop sim: interrupted ({signal.Signals(sig).name}) "):  # past the imports
        assert f"of {duration_s} s; no log written, {log}" in lines[0], lines[0]
        assert ("left as it was" if existing else "not created") in lines[0], lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == (["run.mcap"] if existing else [])  # no .part
    if existing:
        assert log.read_bytes() == b"an earlier log"
