"""What this teleop is: its package version and, in a git checkout, the commit it runs from."""

from __future__ import annotations

import subprocess
from functools import cache
from importlib import metadata
from pathlib import Path

__all__ = ["git_commit", "version", "version_line"]

REPO = Path(__file__).resolve().parents[2]


def version() -> str:
    """The installed distribution's version (pyproject.toml ``[project] version``)."""
    try:
        return metadata.version("teleop")
    except metadata.PackageNotFoundError:
        return "unknown"


@cache
def git_commit() -> str | None:
    """The commit of the checkout teleop runs from (``+dirty`` when it has changes), or None when it is
    not a git checkout (an installed wheel, a container) or git is missing."""
    if not (REPO / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short=12", "HEAD"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None


def version_line() -> str:
    """``teleop 0.1.0 (commit 0123456789ab)`` — what ``teleop --version`` prints."""
    commit = git_commit()
    return f"teleop {version()}" + (f" (commit {commit})" if commit else "")
