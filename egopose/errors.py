"""One error type for bad user input: it names the file and the position, and the CLI exits with 2."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """A user-supplied file or argument cannot be used.

    Args:
        path: the offending file (or ``None`` for a plain argument).
        message: what is wrong, in words a user can act on.
        line: 1-based line number in a text file, when known.
        frame: 0-based frame index in a motion or video, when known.
    """

    def __init__(self, path: str | Path | None, message: str, *, line: int | None = None,
                 frame: int | None = None):
        self.path = None if path is None else str(path)
        self.message = message
        self.line = line
        self.frame = frame
        super().__init__(str(self))

    def __str__(self) -> str:
        where = []
        if self.path is not None:
            where.append(self.path)
        if self.line is not None:
            where.append(f"line {self.line}")
        if self.frame is not None:
            where.append(f"frame {self.frame}")
        prefix = ", ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message
