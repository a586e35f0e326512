"""The training-guides file (``MODEL/guides_train.npz``): one :class:`~egopose.sim.env.Guide` per take.

Arrays ``obs/<take>`` (T, G) — what the policy sees of the video, appended to its observation —,
``base/<take>`` (T, H) — the joint angles its action corrects — and, optionally, ``state/<take>`` (T, S) —
the state estimate episodes may start in; float32. Written by :func:`save_guides` (atomically), read by the
rollout workers (:func:`load_guides`) and the trainer (:func:`guide_dim`, :func:`stacked_guide_obs`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from egopose.errors import InputError
from egopose.io import atomic_path, read_npz
from egopose.sim.env import Guide


def save_guides(path: str | Path, guides: dict[str, Guide]) -> Path:
    """Write take name -> :class:`~egopose.sim.env.Guide` to ``path`` (float32, atomically)."""
    path = Path(path)
    arrays = {}
    for name, g in guides.items():
        arrays[f"obs/{name}"] = np.asarray(g.obs, np.float32)
        arrays[f"base/{name}"] = np.asarray(g.base, np.float32)
        if g.state is not None:
            arrays[f"state/{name}"] = np.asarray(g.state, np.float32)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    return path


def _read(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of the guides file; a missing, truncated or foreign file is an :class:`InputError`."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "missing: no training guides (run 'egopose train regressor' first)")
    return read_npz(path)


def _array(z: dict, key: str, path, cols: int | None = None, rows: int | None = None) -> np.ndarray:
    """``z[key]`` as float64 (T, C), checked: 2-D, finite, of ``rows`` rows and ``cols`` columns when given."""
    a = np.asarray(z[key])
    if a.ndim != 2 or not np.issubdtype(a.dtype, np.number) or (cols is not None and a.shape[1] != cols) or (
            rows is not None and a.shape[0] != rows):
        raise InputError(path, f"{key} has shape {a.shape} ({a.dtype}), expected ({rows or 'T'}, {cols or 'C'}) numbers")
    a = a.astype(float)
    if not np.isfinite(a).all():
        raise InputError(path, f"{key} has NaN or infinite values")
    return a


def _obs_keys(z: dict, path) -> list[str]:
    keys = [k for k in z if k.startswith("obs/")]
    if not keys:
        raise InputError(path, "holds no guides (no obs/<take> arrays)")
    return keys


def load_guides(path: str | Path, names: list[str]) -> list[Guide]:
    """The guides of ``names`` (in that order, float64), checked (:class:`InputError` naming the file)."""
    z = _read(path)
    missing = [n for n in names if f"obs/{n}" not in z or f"base/{n}" not in z]
    if missing:
        raise InputError(path, f"no guides for {', '.join(missing)}")
    out = []
    for n in names:
        obs = _array(z, f"obs/{n}", path)
        base = _array(z, f"base/{n}", path, rows=len(obs))
        state = _array(z, f"state/{n}", path, rows=len(obs)) if f"state/{n}" in z else None
        out.append(Guide(obs, base, state))
    return out


def guide_dim(path: str | Path) -> int:
    """G: the number of observation entries a guide adds to the policy's input."""
    z = _read(path)
    return int(_array(z, _obs_keys(z, path)[0], path).shape[1])


def stacked_guide_obs(path: str | Path) -> np.ndarray:
    """Every take's ``obs`` rows, stacked in the file's order, as float64. Shape: (sum of T, G)"""
    z = _read(path)
    keys = _obs_keys(z, path)
    g = _array(z, keys[0], path).shape[1]
    return np.concatenate([_array(z, k, path, cols=g) for k in keys])
