"""The project's one user-facing error type.

Every error a user can cause (a missing folder, a malformed line, a checkpoint for another scene) is raised as
:class:`PixvizError`; the CLI prints it on one line and exits with code 2, without a traceback.
"""

from __future__ import annotations

from pathlib import Path


class PixvizError(Exception):
    """A user error, with the file (and line) it concerns.

    Args:
        message: What is wrong, in one line.
        path: The file or folder concerned.
        line: 1-based line number in ``path``.
    """

    def __init__(self, message: str, *, path: str | Path | None = None, line: int | None = None) -> None:
        self.message = message
        self.path = None if path is None else Path(path)
        self.line = line
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = f"{self.path}:{self.line}: " if self.line is not None else f"{self.path}: "
        return f"{where}{self.message}"
