"""Scenario files shipped with teleop (the paper's settings and a few more)."""

from __future__ import annotations

from pathlib import Path

DIR = Path(__file__).resolve().parent


def path(name: str) -> Path:
    """A shipped scenario by name (``paper_loss2``) or a path to a file; a ConfigError naming the
    shipped ones if it is neither."""
    p = DIR / f"{name}.toml"
    if p.is_file():
        return p
    if not Path(name).exists():
        from shared.config import ConfigError

        shipped = ", ".join(sorted(f.stem for f in DIR.glob("*.toml")))
        raise ConfigError("", f"{name}: no such scenario file, and no shipped scenario of that name ({shipped})")
    return Path(name)
