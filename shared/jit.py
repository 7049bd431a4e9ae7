"""The one place numba is imported: ``njit`` compiles the per-tick math to machine code.

The offline simulator runs its whole loop compiled and the live sites call the very same compiled
step functions once per tick. Set ``TELEOP_NO_JIT=1`` to run everything as plain Python (slow; useful
for debugging and coverage).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

if os.environ.get("TELEOP_NO_JIT") == "1":

    def njit(fn: F) -> F:
        return fn

else:
    from numba import njit as _njit

    def njit(fn: F) -> F:
        return cast(F, _njit(cache=True, nogil=True)(fn))
