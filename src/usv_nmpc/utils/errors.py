"""The project's user-error types: the CLI prints their message as one line and exits 2.

Each is also a ValueError, so code that already catches ValueError keeps working.
"""
from __future__ import annotations


class UserError(ValueError):
    """Something the user can fix: a bad argument, file or folder. The message names it."""


class UsageError(UserError):
    """A command-line argument that is nonsense (NaN, a negative count, an unknown name)."""


class DataError(UserError):
    """A file's contents cannot be used (wrong kind, malformed, not enough information in it)."""


class OutputError(UserError):
    """An output path that cannot be written, or that holds something we did not write."""


__all__ = ["UserError", "UsageError", "DataError", "OutputError", "Interrupted"]


class Interrupted(KeyboardInterrupt):
    """SIGTERM / SIGINT: unwinds like Ctrl-C (staging folders are removed on the way out)."""

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.exit_code = 128 + signum
