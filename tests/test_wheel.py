"""``pip install .`` puts exactly one top-level package into site-packages: ``teleop`` (issue 12)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.live  # builds a wheel and a venv in subprocesses

ROOT = Path(__file__).resolve().parents[1]


def _tracked_copy(dst: Path) -> None:
    """The checkout as a fresh clone has it: tracked files only, symlinks kept as symlinks."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        src, out = ROOT / name, dst / name
        out.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            out.symlink_to(src.readlink())
        elif src.is_file():
            out.write_bytes(src.read_bytes())


def test_the_wheel_installs_only_teleop(tmp_path: Path) -> None:
    src = tmp_path / "src"
    _tracked_copy(src)
    assert (src / "teleop" / "shared").is_symlink()
    wheels = tmp_path / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(src)], check=True)
    (wheel,) = wheels.glob("teleop-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"teleop", "teleop-0.1.0.dist-info"}
    for must in (
        "teleop/shared/core/wave.py",
        "teleop/shared/runtime/bus.py",
        "teleop/shared/log/mcaplog.py",
        "teleop/channel/relay.py",
        "teleop/master_site/operator.py",
        "teleop/recorder/node.py",
        "teleop/dashboard/app.py",
        "teleop/cli/main.py",
        "teleop/shared/core/foxglove_schemas/SceneUpdate.json",
        "teleop/scenarios/paper_loss2.toml",
    ):
        assert must in names, must
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = next(venv.glob("lib/python*/site-packages"))
    before = {p.name for p in site.iterdir()}
    target_py = venv / "bin" / "python"
    subprocess.run([*pip, "--python", str(target_py), "install", "--no-deps", "--no-index", str(wheel)], check=True)
    added = {p.name for p in site.iterdir()} - before
    assert added == {"teleop", "teleop-0.1.0.dist-info"}, added
    assert not any(p.is_symlink() for p in (site / "teleop").rglob("*"))
    top = (site / "teleop-0.1.0.dist-info" / "top_level.txt").read_text().split()
    assert top == ["teleop"]
