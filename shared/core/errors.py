"""User-facing errors: printed as one line, exit status 2, never a traceback."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


class UserError(Exception):
    """A problem with what the user asked for (bad file, bad argument, missing peer...)."""


def check_writable(path: str | Path, what: str) -> Path:
    """Fail now, in one line, if ``path`` cannot be written (a directory, a read-only or missing
    place), before any work whose result it would hold; creates its parent directories. An existing
    file is left as it is."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{what} {p}: is a directory")
    if p.is_symlink() and not p.exists():
        raise UserError(f"{what} {p}: is a symbolic link to nothing")
    if p.exists() and not p.is_file():
        raise UserError(f"{what} {p}: is not a regular file")  # a FIFO would block, a device be wiped
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        existed = p.exists()
        with open(p, "ab"):
            pass
        if not existed:
            p.unlink()
    except OSError as e:
        raise UserError(f"{what} {p}: cannot write: {e.strerror or e}") from None
    folder = Path(os.path.realpath(p)).parent
    if not os.access(folder, os.W_OK | os.X_OK):  # (a file is replaced via a new one beside it)
        raise UserError(f"{what} {p}: cannot write in {folder}: permission denied")
    return p


def check_not_input(out: str | Path, what: str, inputs: list[str | Path]) -> None:
    """Fail if the output ``out`` is one of the run's own input files (the same file by any name)."""
    o = Path(out)
    for i in inputs:
        ip = Path(i)
        if ip.exists() and (o.resolve() == ip.resolve() or (o.exists() and os.path.samefile(o, ip))):
            raise UserError(f"{what} {o}: is an input of this run ({ip}); choose another file")


def write_replacing(dst: str | Path, what: str, write: Callable[[Path], T]) -> T:
    """``write(part)`` into a hidden file beside ``dst``, then rename it onto ``dst``: a failed write
    (disk full, killed) leaves an existing ``dst`` as it was. An OSError is a one-line UserError."""
    d = Path(os.path.realpath(dst))  # through a symlink: the file it points to is the one replaced
    part = d.with_name(f".{d.name}.part")
    try:
        mode = d.stat().st_mode & 0o7777 if d.exists() else None
        out = write(part)
        if mode is not None:
            os.chmod(part, mode)  # the old file's permissions, not the umask's
        os.replace(part, d)
    except OSError as e:
        part.unlink(missing_ok=True)
        raise UserError(f"{what} {d}: cannot write: {e.strerror or e}") from None
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    return out
