"""User-facing errors: printed as one line, exit status 2, never a traceback."""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """A problem with what the user asked for (bad file, bad argument, missing peer...)."""


def check_writable(path: str | Path, what: str) -> Path:
    """Fail now, in one line, if ``path`` cannot be written (a directory, a read-only or missing
    place), before any work whose result it would hold; creates its parent directories. An existing
    file is left as it is."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{what} {p}: is a directory")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        existed = p.exists()
        with open(p, "ab"):
            pass
        if not existed:
            p.unlink()
    except OSError as e:
        raise UserError(f"{what} {p}: cannot write: {e.strerror or e}") from None
    return p
