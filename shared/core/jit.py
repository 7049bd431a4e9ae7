"""The one place numba is imported: ``njit`` compiles the per-tick math to machine code.

The offline simulator runs its whole loop compiled and the live sites call the very same compiled
step functions once per tick. Set ``TELEOP_NO_JIT=1`` to run everything as plain Python (slow; useful
for debugging and coverage).

numba's on-disk cache checks only the source file of the function it compiled, so editing
``robots.py`` alone would leave a stale ``sim._loop`` that inlined the old robot code. The cache
directory is therefore keyed on a hash of every module that holds compiled code: any edit to any of
them starts a fresh cache. ``NUMBA_CACHE_DIR`` (if set) is the parent of those keyed directories.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

__all__ = [
    "JIT_ENABLED",
    "JIT_MODULES",
    "cache_key",
    "njit",
    "njit_inline",
]

F = TypeVar("F", bound=Callable[..., Any])

# Every module with @njit functions (they call each other, so one cache generation for all).
JIT_MODULES = ("jit.py", "wave.py", "robots.py", "step.py", "kernels.py", "sim.py", "batch.py")


def cache_key() -> str:
    """A short hash of the sources of all compiled modules."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in JIT_MODULES:
        h.update((here / name).read_bytes())
    return h.hexdigest()[:16]


def _set_cache_dir() -> None:
    base = os.environ.get("TELEOP_NUMBA_CACHE_BASE") or os.environ.get("NUMBA_CACHE_DIR")
    if not base:
        base = str(Path(__file__).resolve().parent / "__pycache__" / "numba")
    os.environ["TELEOP_NUMBA_CACHE_BASE"] = base  # children derive theirs from the same base
    os.environ["NUMBA_CACHE_DIR"] = str(Path(base) / cache_key())


# False under TELEOP_NO_JIT=1: everything runs as plain Python.
JIT_ENABLED = os.environ.get("TELEOP_NO_JIT") != "1"

if not JIT_ENABLED:

    def njit(fn: F) -> F:
        return fn

    def njit_inline(fn: F) -> F:
        return fn

else:
    _set_cache_dir()  # before numba reads its configuration
    from numba import njit as _njit

    def njit(fn: F) -> F:
        return cast(F, _njit(cache=True, nogil=True)(fn))

    def njit_inline(fn: F) -> F:
        """A helper that numba inlines into each compiled caller (its IR, before type inference): a
        call to a separate compiled function passes every array argument with reference counting,
        which costs more than a small helper's own work."""
        return cast(F, _njit(cache=True, nogil=True, inline="always")(fn))
