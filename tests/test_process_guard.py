"""The suite's own guard (``conftest._no_process_left_behind``): a test module that leaves a process
running — its direct child, or an orphaned grandchild — fails, and the process is killed."""

from __future__ import annotations

import os
import shutil
import sys
import textwrap
from pathlib import Path

import psutil
import pytest

from tests.cli_util import ROOT, run

pytestmark = pytest.mark.live

LEAKY = """
import subprocess, sys
from pathlib import Path

def test_leaks_a_child():
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    Path("{pids}").open("a").write(f"{{p.pid}}\\n")

def test_leaks_an_orphan():
    # the middle process starts a sleeper and exits at once: the sleeper is nobody's child any more
    code = ("import subprocess, sys; print(subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'], "
            "stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).pid)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    Path("{pids}").open("a").write(out.strip() + "\\n")
"""


def test_a_module_that_leaves_processes_fails_and_they_are_killed(tmp_path: Path) -> None:
    pids = tmp_path / "pids.txt"
    (tmp_path / "tests").mkdir()
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "tests" / "conftest.py")
    (tmp_path / "tests" / "test_leaky.py").write_text(textwrap.dedent(LEAKY.format(pids=pids)))
    argv = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "tests" / "test_leaky.py")]
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    argv += ["--rootdir", str(tmp_path), "-c", str(tmp_path / "pytest.ini")]
    res = run(argv, timeout=120, env=os.environ | {"TELEOP_TEST_EXIT_GRACE_S": "0.5"})
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    assert "2 passed, 1 error" in out and "left 2 process(es) running" in out, out
    for pid in map(int, pids.read_text().split()):
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE, pid
