"""Rig conventions: a constant offset that carries one pool's upper-body pose onto another's.

Mocap from different rigs disagrees on how the same body holds its arms: every CMU person in the paper-scale
build holds the clavicles raised and the elbows bent by 0.5–0.8 rad against the Bandai takes (docs/dataset.md,
"Seventh session"), a property of the rigs' rest poses, not of what the people did. A state regressor trained
on both learns the mixture's arms and is wrong on everyone. :func:`convention_offset` measures the difference
of the per-dimension medians between a reference pool and a source pool over chosen state dimensions (the
upper body's hinge angles: the legs are what the camera sees and are left alone); added to the source
pool's training targets (``z + offset``), so F learns the legs from both and the arms in the reference
rig's convention. Measured on training takes only; the test people are never used.
"""

from __future__ import annotations

import numpy as np

from egopose.sim.features import StateLayout


def upper_body_state_dims(groups: list[str], layout: StateLayout, lower: tuple[str, ...]) -> np.ndarray:
    """Indices into the state vector of the hinge angles whose group is not in ``lower``.

    ``groups``: the group of every pose dimension (:func:`egopose.eval.regressor.pose_groups`: root roll and
    pitch, then one per hinge). Returns (K,) int indices inside ``layout.hinge_pos``."""
    hinge_groups = groups[2:]
    if len(hinge_groups) != layout.num_hinges:
        raise ValueError(f"{len(hinge_groups)} hinge groups for {layout.num_hinges} hinges")
    start = layout.hinge_pos.start
    return np.array([start + i for i, g in enumerate(hinge_groups) if g not in lower], int)


def convention_offset(reference: list[np.ndarray], source: list[np.ndarray], dims: np.ndarray) -> np.ndarray:
    """Median over the reference frames minus median over the source frames, on ``dims``, zero elsewhere.

    reference, source: lists of (T, S) state sequences. Returns (S,)."""
    if not reference or not source:
        raise ValueError("convention_offset needs frames from both pools")
    ref, src = np.concatenate(reference), np.concatenate(source)
    offset = np.zeros(ref.shape[1])
    offset[dims] = np.median(ref[:, dims], 0) - np.median(src[:, dims], 0)
    return offset

