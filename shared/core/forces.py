"""The operator's force on the master, F_h(t), in task space (one column per task coordinate).

``none``: 0. ``pulse``: A for start ≤ t < start + width. ``step``: A for t ≥ start.
``sine``: A sin(2π f (t − start)) for t ≥ start. ``trace``: a CSV of ``t, f1[, f2]`` rows (a header
line is allowed), linearly interpolated, zero outside the recorded span.
The environment's force is state dependent and lives with the control step (:mod:`teleop.shared.core.step`).
"""

from __future__ import annotations

import itertools
import math
import os
import stat
from array import array
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop.shared.core.config import ConfigError, OperatorCfg

__all__ = ["TRACE_MAX_BYTES", "TRACE_MAX_LINE_BYTES", "TRACE_MAX_ROWS", "OperatorForce", "load_trace"]


class OperatorForce:
    """F_h(t) for a validated :class:`OperatorCfg`; call with scalar or array t, get (len(t), m).
    A trace is saturated to ±``force_limit_n`` as the live master saturates its total F_h
    (master_site/operator.py); the other kinds are within it by validation."""

    def __init__(self, cfg: OperatorCfg, base_dir: str = ".") -> None:
        self.cfg = cfg
        self.amp = np.asarray(cfg.amplitude, dtype=np.float64)
        self.trace: NDArray[np.float64] | None = None
        if cfg.kind == "trace":
            self.trace = load_trace(Path(base_dir) / cfg.file, self.amp.shape[0])

    def __call__(self, t: ArrayLike) -> NDArray[np.float64]:
        c = self.cfg
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if c.kind == "none":
            g = np.zeros(tt.shape[0])
        elif c.kind == "pulse":
            g = ((tt >= c.start_s) & (tt < c.start_s + c.width_s)).astype(np.float64)
        elif c.kind == "step":
            g = (tt >= c.start_s).astype(np.float64)
        elif c.kind == "sine":
            g = np.where(tt >= c.start_s, np.sin(2.0 * np.pi * c.frequency_hz * (tt - c.start_s)), 0.0)
        elif c.kind == "trace":
            assert self.trace is not None
            tr = self.trace
            cols = [np.interp(tt, tr[:, 0], tr[:, 1 + i], left=0.0, right=0.0) for i in range(tr.shape[1] - 1)]
            f: NDArray[np.float64] = np.clip(np.stack(cols, axis=-1), -c.force_limit_n, c.force_limit_n)
            return f
        else:
            raise ValueError(f"unknown operator kind {c.kind!r}")
        return g[:, None] * self.amp[None, :]


# Bounds of a trace file, checked before (size) and while (bytes, line length, rows) it is read, so
# that neither a huge file nor an endless one (/dev/zero, a FIFO: refused as not regular files) is
# held in memory: 1 000 000 rows is over 15 min at 1 kHz (a trace is interpolated; it may be coarser).
TRACE_MAX_BYTES = 64 << 20
TRACE_MAX_ROWS = 1_000_000
TRACE_MAX_LINE_BYTES = 4096
_EXCERPT_CHARS = 32


def load_trace(path: Path, n_task: int) -> NDArray[np.float64]:
    """Read a force trace: rows of t and n_task forces, t strictly increasing. Only a regular file of
    at most ``TRACE_MAX_BYTES`` bytes, ``TRACE_MAX_ROWS`` rows and lines of at most
    ``TRACE_MAX_LINE_BYTES`` bytes is read; anything else is a one-line :class:`ConfigError` naming the
    file, the line and what is wrong (with at most a short, printable excerpt of the line)."""
    try:
        # Non-blocking: opening a FIFO would otherwise wait for a writer (it is refused just below).
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    except OSError as e:
        raise ConfigError("operator.file", f"cannot read {path}: {e.strerror or e}") from None
    with open(fd, "rb") as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError("operator.file", f"{path}: not a regular file ({_file_kind(st.st_mode)})")
        if st.st_size > TRACE_MAX_BYTES:
            raise ConfigError(
                "operator.file", f"{path}: {st.st_size:,} bytes; a trace may have at most {TRACE_MAX_BYTES:,}"
            )
        try:
            values, n_rows = _parse_trace(f, path, n_task)
        except OSError as e:
            raise ConfigError("operator.file", f"cannot read {path}: {e.strerror or e}") from None
    if n_rows < 2:
        raise ConfigError("operator.file", f"{path}: needs at least two rows")
    return np.frombuffer(values, dtype=np.float64).reshape(n_rows, 1 + n_task).copy()


def _parse_trace(f: BinaryIO, path: Path, n_task: int) -> tuple[array[float], int]:
    """The numbers of the trace's rows, row after row, and the number of rows (see load_trace)."""
    values: array[float] = array("d")
    n_rows = 0
    total = 0
    for i in itertools.count(1):
        raw = f.readline(TRACE_MAX_LINE_BYTES + 1)
        if not raw:
            break
        total += len(raw)
        if total > TRACE_MAX_BYTES:  # the file grew while read, or is one whose size says nothing (/proc)
            raise ConfigError(
                "operator.file", f"{path}:{i}: goes on past {TRACE_MAX_BYTES:,} bytes, the most a trace may have"
            )
        if len(raw) > TRACE_MAX_LINE_BYTES:
            raise ConfigError("operator.file", f"{path}:{i}: a line longer than {TRACE_MAX_LINE_BYTES} bytes")
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError("operator.file", f"{path}:{i}: not a text (UTF-8) file") from None
        if i == 1:
            line = line.removeprefix("\ufeff")  # a byte-order mark
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = [x.strip() for x in line.split(",")]
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            if n_rows == 0 and i == 1 and not any(_is_number(x) for x in parts):
                continue  # a header ("t, f"); a first row with some numbers in it is a bad row
            raise ConfigError("operator.file", f"{path}:{i}: not numbers: {_excerpt(line)}") from None
        if len(vals) != 1 + n_task:
            raise ConfigError("operator.file", f"{path}:{i}: expected t and {n_task} forces, got {len(vals)} numbers")
        if not all(map(math.isfinite, vals)):
            raise ConfigError("operator.file", f"{path}:{i}: expected finite numbers, got {_excerpt(line)}")
        if n_rows and vals[0] <= values[-1 - n_task]:
            raise ConfigError(
                "operator.file",
                f"{path}:{i}: t must be strictly increasing, got {vals[0]!r} after {values[-1 - n_task]!r}",
            )
        n_rows += 1
        if n_rows > TRACE_MAX_ROWS:
            raise ConfigError(
                "operator.file", f"{path}:{i}: more than {TRACE_MAX_ROWS:,} rows, the most a trace may have"
            )
        values.extend(vals)
    return values, n_rows


def _excerpt(line: str) -> str:
    """At most ``_EXCERPT_CHARS`` characters of a line, quoted, for an error message; anything but
    printable ASCII (control characters, escape sequences, other scripts) shown as ``?``."""
    text = line.strip()
    short = "".join(c if " " <= c <= "~" else "?" for c in text[:_EXCERPT_CHARS])
    return f'"{short}"' + (" ..." if len(text) > _EXCERPT_CHARS else "")


def _file_kind(mode: int) -> str:
    """What a file that is not a regular one is, in words."""
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a file that can be read to its end"


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
