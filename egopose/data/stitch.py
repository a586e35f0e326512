"""Stitch short clips into long, unsegmented takes (the paper's takes are about a minute long).

Each next clip is turned about the vertical and moved so that it starts where and facing how the
previous one ended, its hinge angles are shifted by whole turns to start within π of the previous
ones, and the two overlap for ``blend`` frames while the pose cross-fades (root orientation by slerp,
everything else linearly).
"""

from __future__ import annotations

import numpy as np

from egopose.geometry import heading_angle, quat_from_axis_angle, quat_mul, quat_rotate, quat_slerp


def _yaw_quat(angle: float) -> np.ndarray:
    return quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(angle))


def align_to(prev_last: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Rigidly move ``clip`` (T, nq) about z so its first frame has ``prev_last``'s xy and heading."""
    dyaw = heading_angle(prev_last[3:7]) - heading_angle(clip[0, 3:7])
    q = _yaw_quat(dyaw)
    out = clip.copy()
    rel = clip[:, :3] - clip[0, :3] * np.array([1.0, 1.0, 0.0])
    out[:, :3] = quat_rotate(np.broadcast_to(q, (len(clip), 4)), rel)
    out[:, :2] += prev_last[:2]
    out[:, 3:7] = quat_mul(np.broadcast_to(q, (len(clip), 4)), clip[:, 3:7])
    turns = np.round((prev_last[7:] - clip[0, 7:]) / (2 * np.pi))
    out[:, 7:] += 2 * np.pi * turns
    return out


def stitch(clips: list[np.ndarray], blend: int = 10, vectors: list[np.ndarray] | None = None
           ) -> tuple[np.ndarray, list[tuple[int, int]], np.ndarray | None]:
    """Concatenate clips (each (T_i, nq)) with ``blend``-frame cross-fades.

    Args:
        vectors: optional per-clip world-axis vectors (T_i, K, 3), e.g. root-relative source joints;
            they turn with their clip and cross-fade linearly.

    Returns:
        ``(qpos, spans, vectors)``: the stitched trajectory (T, nq); per clip, the [start, stop) frames
        it occupies (overlaps included); the stitched vectors (T, K, 3) or ``None``.
    """
    out = clips[0].copy()
    vec = None if vectors is None else vectors[0].copy()
    spans = [(0, len(out))]
    for i, clip in enumerate(clips[1:], start=1):
        b = int(min(blend, len(out) - 1, len(clip) - 1))
        nxt = align_to(out[-b] if b > 0 else out[-1], clip)
        if vec is not None:
            dyaw = heading_angle(nxt[0, 3:7]) - heading_angle(clip[0, 3:7])
            v = quat_rotate(np.broadcast_to(_yaw_quat(dyaw), vectors[i].shape[:-1] + (4,)), vectors[i])
            if b > 0:
                w3 = (np.arange(1, b + 1) / (b + 1))[:, None, None]
                vec = np.concatenate([vec[:-b], (1 - w3) * vec[-b:] + w3 * v[:b], v[b:]])
            else:
                vec = np.concatenate([vec, v])
        if b > 0:
            # the overlap: previous tail [-b:] with next head [:b]; re-anchor next so the fade starts on it
            w = (np.arange(1, b + 1) / (b + 1))[:, None]
            tail = out[-b:]
            head = nxt[:b]
            mix = (1 - w) * tail + w * head
            mix[:, 3:7] = quat_slerp(tail[:, 3:7], head[:, 3:7], w[:, 0])
            start = len(out) - b
            out = np.concatenate([out[:-b], mix, nxt[b:]])
        else:
            start = len(out)
            out = np.concatenate([out, nxt])
        spans.append((start, start + len(clip)))
    return out, spans, vec
