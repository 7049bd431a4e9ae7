"""Scenario files shipped with teleop (the paper's settings and a few more)."""

from __future__ import annotations

from pathlib import Path

DIR = Path(__file__).resolve().parent


def path(name: str) -> Path:
    """A shipped scenario by name (``paper_loss2``) or a path to a file."""
    p = DIR / f"{name}.toml"
    return p if p.is_file() else Path(name)
