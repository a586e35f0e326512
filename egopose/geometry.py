"""Rotation helpers. Quaternions are w-first (MuJoCo's order) everywhere; arrays broadcast over leading axes.

Shapes: quaternions ``(..., 4)``, vectors ``(..., 3)``, rotation matrices ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_normalize(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` for (..., 3) arrays, without its per-call axis bookkeeping (it is on the env's hot path)."""
    a, b = np.asarray(a), np.asarray(b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``)."""
    a, b = np.asarray(a), np.asarray(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by unit quaternions ``q``."""
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix().reshape(q.shape[:-1] + (3, 3))


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(m.shape[:-2] + (4,))
    return quat_positive(q)


def quat_positive(q: np.ndarray) -> np.ndarray:
    """The same rotations with ``w >= 0`` (a canonical sign)."""
    return np.where(q[..., :1] < 0, -q, q)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in ``[0, π]`` of unit quaternions (the paper's ``‖q‖``)."""
    w = np.clip(np.abs(q[..., 0]), 0.0, 1.0)
    v = np.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * np.arctan2(v, w)


def quat_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The minimal rotation taking direction ``u`` onto direction ``v`` (identity where either is zero)."""
    nu = np.linalg.norm(u, axis=-1, keepdims=True)
    nv = np.linalg.norm(v, axis=-1, keepdims=True)
    degenerate = ((nu < 1e-12) | (nv < 1e-12))
    u = np.where(degenerate, [1.0, 0.0, 0.0], u / np.where(nu < 1e-12, 1.0, nu))
    v = np.where(degenerate, [1.0, 0.0, 0.0], v / np.where(nv < 1e-12, 1.0, nv))
    w = 1.0 + np.sum(u * v, axis=-1, keepdims=True)
    xyz = cross(u, v)
    q = np.concatenate([w, xyz], axis=-1)
    # Opposite vectors: rotate by π about any axis orthogonal to u.
    opposite = w[..., 0] < 1e-9
    if np.any(opposite):
        ortho = np.cross(u, np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(ortho, axis=-1, keepdims=True) < 1e-6
        ortho = np.where(small, np.cross(u, np.array([0.0, 1.0, 0.0])), ortho)
        q = np.where(opposite[..., None], np.concatenate([np.zeros_like(w), ortho], axis=-1), q)
    return quat_normalize(q)


def quat_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions lie in the same hemisphere."""
    q = np.moveaxis(np.array(q, dtype=float), axis, 0)
    for t in range(1, len(q)):
        flip = np.sum(q[t] * q[t - 1], axis=-1) < 0
        q[t][flip] *= -1
    return np.moveaxis(q, 0, axis)


def quat_slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation, shortest path. ``t`` broadcasts against ``q0[..., 0]``."""
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-8
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def euler_to_quat(angles: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (radians) about body axes in ``order`` (e.g. ``"ZYX"``) to quaternions.

    ``R = R_order[0](a0) · R_order[1](a1) · R_order[2](a2)``: the convention of BVH channels and of
    nested MuJoCo hinges.
    """
    angles = np.asarray(angles, dtype=float)
    flat = Rotation.from_euler(order.upper(), angles.reshape(-1, len(order)))
    return flat.as_quat(scalar_first=True).reshape(angles.shape[:-1] + (4,))


def quat_to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`euler_to_quat` for three distinct intrinsic axes."""
    q = np.asarray(q, dtype=float)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal-lock warnings: the angles returned are still valid
        e = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_euler(order.upper())
    return e.reshape(q.shape[:-1] + (3,))


def euler_branches(q: np.ndarray, order: str) -> tuple[np.ndarray, np.ndarray]:
    """Both Euler-angle solutions of rotations ``q`` (..., 4) for three distinct intrinsic axes: the principal one
    (middle angle in [-π/2, π/2]) and (a + π, π - b, c + π), which gives the same rotation. Shapes: (..., 3) each."""
    e = quat_to_euler(q, order)
    alt = e + np.array([np.pi, 0.0, np.pi])
    alt[..., 1] = np.pi - e[..., 1]
    return e, alt


def _nearest_turn(x: float, ref: float) -> float:
    """``x`` shifted by a whole number of turns to lie within π of ``ref``."""
    return x - 2 * np.pi * round((x - ref) / (2 * np.pi))


def continuous_euler(q: np.ndarray, order: str) -> np.ndarray:
    """Euler angles (T, 3) of a rotation sequence ``q`` (T, 4) that change as little as possible from frame to
    frame: each frame takes whichever of its two solutions (:func:`euler_branches`), shifted by whole turns, is
    nearest to the previous frame's angles. Frame 0 takes the principal solution. ``np.unwrap`` alone removes
    2π jumps but not the π jumps where the principal solution switches branch (middle angle through ±π/2), which
    made retargeted wrists and feet jump by up to 0.9π in one frame. Still exact: where a path passes close to
    gimbal lock the two outer angles must spin fast, and they do (a damped solver that limits the spin was
    tried: at 0.1 rad per frame it left rotation errors up to 78°)."""
    e, alt = euler_branches(np.asarray(q, dtype=float).reshape(-1, 4), order)
    out = np.empty_like(e)
    out[0] = e[0]
    prev = [float(v) for v in e[0]]
    for t in range(1, len(e)):
        best, best_d = None, np.inf
        for cand in (e[t], alt[t]):
            c = [_nearest_turn(float(v), p) for v, p in zip(cand, prev)]
            d = sum((a - b) ** 2 for a, b in zip(c, prev))
            if d < best_d:
                best, best_d = c, d
        out[t] = best
        prev = best
    return out.reshape(np.shape(q)[:-1] + (3,))


def center_turns(angles: np.ndarray) -> np.ndarray:
    """Shift each column of ``angles`` (T, K) by the whole number of turns that puts its mean in [-π, π): the
    same rotations, without multi-turn offsets that no image can reveal."""
    angles = np.asarray(angles, dtype=float)
    return angles - 2 * np.pi * np.floor((angles.mean(axis=0) + np.pi) / (2 * np.pi))


def twist_angle(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle of the twist of ``q`` about unit ``axis`` (swing-twist decomposition), in ``(-π, π]``."""
    proj = np.sum(q[..., 1:] * axis, axis=-1)
    ang = 2.0 * np.arctan2(proj, q[..., 0])
    return (ang + np.pi) % (2 * np.pi) - np.pi


def heading_angle(q: np.ndarray) -> np.ndarray:
    """Yaw of the body's forward axis (+x) projected on the ground plane (z-up world)."""
    fwd = quat_rotate(q, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(fwd[..., 1], fwd[..., 0])
