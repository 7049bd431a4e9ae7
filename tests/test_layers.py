"""The layers of pyproject.toml ``[tool.importlinter]`` hold, and `lint-imports` catches a break."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.live  # runs lint-imports as a process

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")
LINKED = ("shared", "channel", "dashboard", "master_site", "slave_site", "recorder")


def lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(cwd), "NO_COLOR": "1", "COLUMNS": "200"}
    argv = [str(LINT), "--config", str(cwd / "pyproject.toml"), "--no-cache"]
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_the_tree_keeps_every_contract() -> None:
    r = lint(ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert re.search(r"Contracts: 3 kept, 0 broken", r.stdout), r.stdout[-2000:]


@pytest.mark.parametrize(
    ("file", "line", "expect"),
    [
        # the pure core reaching up into the command line
        (
            "shared/core/wave.py",
            "from teleop.cli import main as _planted",
            "teleop.shared.core.wave -> teleop.cli.main",
        ),
        # one process importing another (siblings of one layer)
        (
            "master_site/operator.py",
            "import teleop.slave_site as _planted",
            "teleop.master_site.operator -> teleop.slave_site",
        ),
        # zenoh outside the runtime layer
        ("shared/log/mcaplog.py", "import zenoh as _planted", "teleop.shared.log.mcaplog -> zenoh"),
        # argparse in the core
        ("shared/core/loss.py", "import argparse as _planted", "teleop.shared.core.loss -> argparse"),
    ],
)
def test_a_planted_import_breaks_a_contract(tmp_path: Path, file: str, line: str, expect: str) -> None:
    shutil.copytree(ROOT / "teleop", tmp_path / "teleop", symlinks=False, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    planted = tmp_path / "teleop" / file
    planted.write_text(planted.read_text() + f"\n{line}  # noqa\n")
    r = lint(tmp_path)
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-2000:]
    assert expect in r.stdout, r.stdout[-3000:]
    assert re.search(r"Contracts: \d kept, [1-9] broken", r.stdout), r.stdout[-2000:]


def test_no_code_imports_a_linked_folder_by_its_top_level_name() -> None:
    """``import shared.x`` works from the repository root (the folder is on sys.path) but not installed,
    and would load a second copy of the module: only ``teleop.shared.x`` is right."""
    files = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    pat = re.compile(rf"^\s*(from|import)\s+({'|'.join(LINKED)})\b", re.M)
    bad = [f"{f}: {m.group(0).strip()}" for f in files for m in pat.finditer((ROOT / f).read_text())]
    assert bad == []
