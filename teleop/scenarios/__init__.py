"""Scenario files shipped with teleop (the paper's settings and a few more)."""

from __future__ import annotations

from pathlib import Path

DIR = Path(__file__).resolve().parent


def shipped() -> list[tuple[str, Path]]:
    """(name, file) of every shipped scenario, sorted by name."""
    return sorted((f.stem, f) for f in DIR.glob("*.toml"))


def path(name: str) -> Path:
    """A shipped scenario by name (``paper_loss2``) or a path to a file; a ConfigError naming the
    shipped ones if it is neither."""
    p = DIR / f"{name}.toml"
    if p.is_file():
        return p
    if not Path(name).exists():
        from teleop.shared.core.config import ConfigError

        names = ", ".join(n for n, _ in shipped())
        raise ConfigError(
            "", f"{name}: no such scenario file, and no shipped scenario of that name ({names}; teleop scenarios)"
        )
    return Path(name)
