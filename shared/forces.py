"""The operator's force on the master, F_h(t), in task space (one column per task coordinate).

``none``: 0. ``pulse``: A for start ≤ t < start + width. ``step``: A for t ≥ start.
``sine``: A sin(2π f (t − start)) for t ≥ start. ``trace``: a CSV of ``t, f1[, f2]`` rows (a header
line is allowed), linearly interpolated, zero outside the recorded span.
The environment's force is state dependent and lives with the control step (:mod:`shared.step`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.config import ConfigError, OperatorCfg

__all__ = ["OperatorForce"]


class OperatorForce:
    """F_h(t) for a validated :class:`OperatorCfg`; call with scalar or array t, get (len(t), m)."""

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
            return np.stack(cols, axis=-1)
        else:
            raise ValueError(f"unknown operator kind {c.kind!r}")
        return g[:, None] * self.amp[None, :]


def load_trace(path: Path, n_task: int) -> NDArray[np.float64]:
    """Read a force trace: rows of t and n_task forces, t strictly increasing."""
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise ConfigError("operator.file", f"cannot read {path}: {e}") from None
    except UnicodeDecodeError:
        raise ConfigError("operator.file", f"{path}: not a text (UTF-8) file") from None
    rows: list[list[float]] = []
    for i, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = [x.strip() for x in line.split(",")]
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            if not rows and i == 1 and not any(_is_number(x) for x in parts):
                continue  # a header ("t, f"); a first row with some numbers in it is a bad row
            raise ConfigError("operator.file", f"{path}:{i}: not numbers: {line!r}") from None
        if len(vals) != 1 + n_task or not all(np.isfinite(vals)):
            raise ConfigError("operator.file", f"{path}:{i}: expected t and {n_task} finite forces, got {line!r}")
        rows.append(vals)
    if len(rows) < 2:
        raise ConfigError("operator.file", f"{path}: needs at least two rows")
    arr = np.asarray(rows)
    if np.any(np.diff(arr[:, 0]) <= 0):
        raise ConfigError("operator.file", f"{path}: t must be strictly increasing")
    return arr


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
