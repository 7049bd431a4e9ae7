"""User-facing errors: printed as one line, exit status 2, never a traceback."""

from __future__ import annotations


class UserError(Exception):
    """A problem with what the user asked for (bad file, bad argument, missing peer...)."""
