"""The training-guides file (``MODEL/guides_train.npz``): one :class:`~egopose.sim.env.Guide` per take.

Arrays ``obs/<take>`` (T, G) — what the policy sees of the video, appended to its observation —,
``base/<take>`` (T, H) — the joint angles its action corrects — and, optionally, ``state/<take>`` (T, S) —
the state estimate episodes may start in; float32. Written by :func:`save_guides` (atomically), read by the
rollout workers (:func:`load_guides`) and the trainer (:func:`guide_dim`, :func:`stacked_guide_obs`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from egopose.io import atomic_path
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


def load_guides(path: str | Path, names: list[str]) -> list[Guide]:
    """The guides of ``names`` (in that order, float64); KeyError naming the takes the file lacks."""
    with np.load(path) as z:
        missing = [n for n in names if f"obs/{n}" not in z]
        if missing:
            raise KeyError(f"{path}: no guides for {', '.join(missing)}")
        return [Guide(z[f"obs/{n}"].astype(float), z[f"base/{n}"].astype(float),
                      z[f"state/{n}"].astype(float) if f"state/{n}" in z else None) for n in names]


def guide_dim(path: str | Path) -> int:
    """G: the number of observation entries a guide adds to the policy's input."""
    with np.load(path) as z:
        key = next(k for k in z.files if k.startswith("obs/"))
        return int(z[key].shape[1])


def stacked_guide_obs(path: str | Path) -> np.ndarray:
    """Every take's ``obs`` rows, stacked in the file's order, as float64. Shape: (sum of T, G)"""
    with np.load(path) as z:
        return np.concatenate([z[k] for k in z.files if k.startswith("obs/")]).astype(float)
