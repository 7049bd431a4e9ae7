"""Checks of numbers that come from outside (TOML files, JSON on the bus), shared by every parser."""

from __future__ import annotations

import math

__all__ = ["finite_float", "short_repr"]


def finite_float(x: object) -> float | None:
    """``float(x)`` for a real number (an int or a float, not a bool) that is finite as a float; None
    for anything else: NaN, ±inf, an integer too large for a float (JSON and TOML allow any number of
    digits, and ``float()`` of one raises OverflowError), a string, null, a list."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    try:
        f = float(x)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def short_repr(x: object, limit: int = 40) -> str:
    """A value for a one-line error message: its repr, cut at ``limit`` characters; a huge integer by its
    size (its decimal repr may be thousands of digits, or refuse to print at all)."""
    if isinstance(x, int) and not isinstance(x, bool) and x.bit_length() > 64:
        return f"an integer of {x.bit_length()} bits"
    r = repr(x)
    return r if len(r) <= limit else r[: limit - 1] + "…"
