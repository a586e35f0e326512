"""One error type for bad user input: it names the file and the position, and the CLI exits with 2.

:class:`OutputError` is the same message for a file that cannot be *written* (a read-only folder, a full
disk): the CLI treats both alike.
"""

from __future__ import annotations

import errno as _errno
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

    def __reduce__(self):  # picklable (worker processes send it to the learner as it is)
        return _rebuild, (type(self), self.path, self.message, self.line, self.frame)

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


def _rebuild(cls, path, message, line, frame):
    return cls(path, message, line=line, frame=frame)


class OutputError(InputError):
    """An output cannot be written: the path, and why in words (exit code 2, like :class:`InputError`)."""

    @classmethod
    def from_os_error(cls, path: str | Path, e: OSError, what: str | None = None) -> "OutputError":
        """The message for an ``OSError`` raised while writing ``path`` (``ENOSPC``, ``EROFS``, ``EACCES``, ...);
        ``what``: the option that named it (``--out``)."""
        why = {_errno.ENOSPC: "no space left on the device (the disk is full)",
               _errno.EDQUOT: "the disk quota is exceeded",
               _errno.EROFS: "the file system is read-only",
               _errno.EACCES: "permission denied (the folder is not writable)",
               _errno.EPERM: "operation not permitted"}.get(e.errno, e.strerror or str(e))
        code = f" [errno {e.errno}]" if e.errno else ""
        return cls(path, f"cannot write{' ' + what + ' here' if what else ''}: {why}{code}")
