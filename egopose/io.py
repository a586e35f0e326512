"""Files in and out. Writes are atomic: every output appears whole or not at all (temp file in the same
folder + rename); :func:`check_output_path` refuses a path that cannot be written before any work starts, and an
``OSError`` while writing (full disk, read-only folder) becomes one :class:`~egopose.errors.OutputError` naming
the output. Reads of files the project wrote (JSON configs, safetensors weights, NumPy arrays) are validated:
whatever is wrong with them is an :class:`~egopose.errors.InputError` naming the file, never a traceback.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import hashlib
import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from egopose.errors import InputError, OutputError

#: errno values that mean "this output cannot be written here" (not a bug, not a bad input)
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG,
                          errno.EIO, errno.ENOTDIR, errno.EISDIR, errno.EEXIST})


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ---- the two primitives every write goes through (fault-injection tests patch these) ------------------------
def _write_file(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (a temporary file of an atomic write)."""
    with open(path, "wb") as f:
        f.write(data)


def _commit(tmp: Path, path: Path) -> None:
    """Rename a finished temporary file or folder onto its final name."""
    os.replace(tmp, path)


def _as_output_error(e: BaseException, path: Path, tmp: Path) -> BaseException:
    """The error to raise for ``e`` escaping an atomic write of ``path`` (temporary ``tmp``): write failures
    become an :class:`OutputError` naming ``path`` (also when they named a file inside ``tmp``)."""
    if isinstance(e, OutputError):
        if e.path is not None and (e.path == str(tmp) or e.path.startswith(str(tmp) + os.sep)):
            return OutputError(str(path) + e.path[len(str(tmp)):], e.message)
        return e
    if isinstance(e, OSError) and e.errno in WRITE_ERRNOS:
        return OutputError.from_os_error(path, e)
    return e


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    ``suffix`` defaults to the target's suffix, so writers that choose a format by extension
    (imageio, OpenCV, NumPy) still see the right one.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp.", suffix=path.suffix if suffix is None else suffix,
                                   dir=path.parent)
        os.close(fd)
    except OSError as e:
        raise OutputError.from_os_error(path, e) from e
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if tmp_path.exists():
            os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
        _commit(tmp_path, path)
    except BaseException as e:
        tmp_path.unlink(missing_ok=True)
        err = _as_output_error(e, path, tmp_path)
        if err is e:
            raise
        raise err from e


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; it replaces ``path`` only if the block succeeds.

    The old folder is renamed to ``.<name>.old`` first and removed after the new one is in place; a process
    killed in between leaves ``.<name>.old`` (and the finished ``.<name>.*.tmp``) for a reader to recover.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    except OSError as e:
        raise OutputError.from_os_error(path, e) from e
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            if old.exists():
                shutil.rmtree(old)
            _commit(path, old)
            _commit(tmp, path)
            shutil.rmtree(old)
        else:
            _commit(tmp, path)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        err = _as_output_error(e, path, tmp)
        if err is e:
            raise
        raise err from e


def remove_stale_temps(path: str | Path) -> None:
    """Remove the temporary files that atomic writes of ``path`` left when their process was killed
    (``.<name>.tmp.*`` beside it). Only for an output no other process is writing at the same time."""
    path = Path(path)
    for f in path.parent.glob(f".{glob.escape(path.name)}.tmp.*"):
        if f.is_file():
            f.unlink(missing_ok=True)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        _write_file(tmp, data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode())


def write_json(path: str | Path, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def write_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Write an uncompressed ``.npz`` atomically (uncompressed so identical inputs give identical bytes)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes(path, buf.getvalue())


def check_output_path(path: str | Path, kind: str = "file", what: str = "the output") -> Path:
    """Refuse, before any work, an output path that cannot be written; returns it as a Path.

    ``kind="file"``: ``path`` must not be a folder, and the folder it goes in must exist and be writable.
    ``kind="dir"``: ``path`` must not be a file; it must be a writable folder, or its parent one (the folder is
    then created). ``what`` names the path's option (``--out``) in the message. Writable means a file can be
    written there (probed: a read-only mount, a full disk and permissions all show, also for root). Raises
    :class:`InputError` (:class:`OutputError` when the probe fails) naming ``path``.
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
    try:
        fd, probe = tempfile.mkstemp(prefix=".egopose-probe.", dir=folder)
        os.close(fd)
        try:
            _write_file(Path(probe), b"\0")
        finally:
            os.unlink(probe)
    except OSError as e:
        raise OutputError.from_os_error(p, e, what) from e
    return p


# ---- reading what the project wrote ---------------------------------------------------------------------------
def _one_line(e: BaseException, limit: int = 300) -> str:
    text = f"missing key {e.args[0]!r}" if isinstance(e, KeyError) and e.args else " ".join(str(e).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


@contextlib.contextmanager
def reading(path: str | Path, what: str = "unexpected contents") -> Iterator[None]:
    """Inside the block, errors from interpreting a file's contents (a missing key, a wrong type or value, a
    tensor shape that does not fit) become an :class:`InputError` naming ``path``: "``what``: why"."""
    try:
        yield
    except InputError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as e:
        raise InputError(path, f"{what}: {_one_line(e)}") from e


def read_bytes(path: str | Path) -> bytes:
    """A file's bytes; a missing or unreadable file is an :class:`InputError`."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "missing") from None
    except IsADirectoryError:
        raise InputError(path, "is a folder, not a file") from None
    except OSError as e:
        raise InputError(path, f"cannot be read: {e.strerror or e}") from None


def read_json(path: str | Path, kind: type | None = dict) -> Any:
    """A JSON file (by default it must hold an object); corrupt JSON names the line."""
    path = Path(path)
    data = read_bytes(path)
    try:
        obj = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise InputError(path, "corrupt JSON: not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"corrupt JSON: {e.msg}", line=e.lineno) from None
    except RecursionError:
        raise InputError(path, "corrupt JSON: nested too deeply") from None
    if kind is not None and not isinstance(obj, kind):
        raise InputError(path, f"corrupt JSON: expected a JSON {'object' if kind is dict else kind.__name__}, "
                         f"got {type(obj).__name__}")
    return obj


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def read_tensors(path: str | Path, framework: str = "pt", sha256: str | None = None,
                 finite: bool = True) -> dict:
    """A safetensors file as ``name -> tensor`` (``framework``: ``"pt"`` torch, ``"numpy"`` NumPy).

    Truncated or random bytes, a checksum that differs from ``sha256`` (recorded when it was written) and,
    with ``finite``, NaN or infinite values are an :class:`InputError` naming the file."""
    from safetensors import SafetensorError

    path = Path(path)
    data = read_bytes(path)
    if sha256 is not None and sha256_hex(data) != sha256:
        raise InputError(path, "damaged: its sha256 differs from the one recorded when it was written")
    try:
        if framework == "pt":
            from safetensors.torch import load
        else:
            from safetensors.numpy import load
        tensors = load(data)
    except (SafetensorError, ValueError, TypeError, OverflowError) as e:
        raise InputError(path, f"not a readable safetensors file (truncated or corrupt: {_one_line(e)})") from None
    if finite:
        for k, v in tensors.items():
            a = v.detach().numpy() if framework == "pt" else v
            if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
                raise InputError(path, f"tensor {k!r} has NaN or infinite values")
    return tensors


def build_with_weights(make, state: dict, weights: str | Path, config: str | Path):
    """``make()`` (a ``torch.nn.Module`` built from the settings in the file ``config``) with the tensors ``state``
    (read from ``weights``) loaded, once every tensor is known to fit. The module is first built on PyTorch's
    ``meta`` device (no memory), so settings that cannot build a network (or would ask for an absurd size) and
    weights that do not fit them are an :class:`InputError` naming the file at fault, before anything is
    allocated."""
    import torch

    with reading(config, "wrong sizes"):
        with torch.device("meta"):
            want = {k: tuple(v.shape) for k, v in make().state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state.items()}
    if want != got:
        missing = sorted(set(want) - set(got))
        extra = sorted(set(got) - set(want))
        wrong = [k for k in sorted(set(want) & set(got)) if want[k] != got[k]]
        why = (f"{wrong[0]} is {got[wrong[0]]}, the settings make {want[wrong[0]]}" if wrong
               else f"no {missing[0]}" if missing else f"an unexpected {extra[0]}")
        raise InputError(weights, f"does not fit {Path(config).name}: {why}")
    with reading(weights, f"does not fit {Path(config).name}"):
        net = make()
        net.load_state_dict(state)
    return net


def read_npy(path: str | Path, mmap: bool = False) -> np.ndarray:
    """A ``.npy`` array (never a pickle), memory-mapped read-only with ``mmap``. A missing, truncated or foreign
    file, or a damaged header, is an :class:`InputError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "missing" if not path.exists() else "is a folder, not a .npy file")
    try:
        a = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - np.load's failures on damaged bytes are open-ended (ValueError,
        # EOFError, SyntaxError and tokenize.TokenError from the header, MemoryError for a huge shape, ...)
        raise InputError(path, f"not a readable .npy array ({_one_line(e)})") from None
    if not isinstance(a, np.ndarray):
        a.close()
        raise InputError(path, "not a .npy array (an .npz archive)")
    return a


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` archive (never a pickle), read at once; a missing, truncated or foreign file
    is an :class:`InputError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "missing" if not path.exists() else "is a folder, not an .npz file")
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - as in read_npy
        raise InputError(path, f"not a readable .npz archive ({_one_line(e)})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise InputError(path, "not an .npz archive (a single .npy array)")
    try:
        with z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - a damaged member: zlib, zipfile and header errors alike
        raise InputError(path, f"not a readable .npz archive ({_one_line(e)})") from None
