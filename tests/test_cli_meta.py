"""``teleop --version`` and ``teleop scenarios``: what a user asks before running anything."""

from __future__ import annotations

import re
import subprocess

import pytest

from teleop.scenarios import DIR

from .cli_util import ROOT, teleop

pytestmark = pytest.mark.live


def test_version_names_the_package_version_and_this_checkout_commit() -> None:
    r = teleop("--version")
    assert r.returncode == 0, r.stderr
    m = re.fullmatch(r"teleop (\S+) \(commit ([0-9a-f]{12})(\+dirty)?\)\n", r.stdout)
    assert m is not None, r.stdout
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert f'version = "{m.group(1)}"' in pyproject
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    assert head.stdout.startswith(m.group(2))


def test_scenarios_lists_every_shipped_file_once_with_its_title() -> None:
    r = teleop("scenarios")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    names = [ln.split()[0] for ln in lines]
    assert names == sorted(f.stem for f in DIR.glob("*.toml"))
    paper = next(ln for ln in lines if ln.startswith("paper_loss2 "))
    assert "2 % periodic loss" in paper
    assert "(no title)" not in r.stdout


def test_scenarios_verbose_adds_description_and_file() -> None:
    r = teleop("scenarios", "-v")
    assert r.returncode == 0, r.stderr
    assert f"file: {DIR / 'sim_pulse.toml'}" in r.stdout
    assert "rectangular force pulse" in r.stdout
