"""Writing outputs: every output appears whole or not at all (temp file in the same folder + rename), and
:func:`check_output_path` refuses a path that cannot be written before any work starts."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from egopose.errors import InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    ``suffix`` defaults to the target's suffix, so writers that choose a format by extension
    (imageio, OpenCV, NumPy) still see the right one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp.", suffix=path.suffix if suffix is None else suffix,
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if tmp_path.exists():
            os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | Path, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def write_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Write an uncompressed ``.npz`` atomically (uncompressed so identical inputs give identical bytes)."""
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


def check_output_path(path: str | Path, kind: str = "file", what: str = "the output") -> Path:
    """Refuse, before any work, an output path that cannot be written; returns it as a Path.

    ``kind="file"``: ``path`` must not be a folder, and the folder it goes in must exist and be writable.
    ``kind="dir"``: ``path`` must not be a file; it must be a writable folder, or its parent one (the folder is
    then created). ``what`` names the path's option (``--out``) in the message. Raises :class:`InputError`
    naming ``path``.
    """
    if kind not in ("file", "dir"):
        raise ValueError(f"kind must be 'file' or 'dir', not {kind!r}")
    p = Path(path)
    if kind == "file" and p.is_dir():
        raise InputError(p, f"is a folder; {what} must name a file")
    if kind == "dir" and p.exists() and not p.is_dir():
        raise InputError(p, f"is a file; {what} must name a folder")
    folder = p if p.is_dir() else p.parent
    if not folder.exists():
        raise InputError(p, f"cannot write {what} here: the folder {folder} does not exist")
    if not folder.is_dir():
        raise InputError(p, f"cannot write {what} here: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(p, f"cannot write {what} here: the folder {folder} is not writable")
    return p
