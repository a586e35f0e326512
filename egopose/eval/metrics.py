"""The paper's metrics (Sec. 4.3), defined as the authors' released evaluation computes them.

All trajectories are ``qpos`` arrays (T, nq) of the humanoid at ``fps`` (30); angles in radians.

* ``pose_angles``: per frame the root's roll and pitch (heading removed) and every hinge angle — the pose
  p_t that E_pose compares (global position and heading are left out: they drift by design).
* E_pose = 1/T Σ_t ‖p_t − p̂_t‖₂                                (radians)
* E_vel  = 1/T Σ_t ‖v_t − v̂_t‖₂, v = finite difference of p     (radians / s)
* A_accl = 1/(T G) Σ_t ‖v̇_t‖₁ over the G hinges (prediction only) (radians / s²)
* E_key  = 1/(T J) Σ_t Σ_j ‖x_t^j − x̂_t^j‖₂ on side-view 2D keypoints, each frame's keypoints moved so
  the hip is the origin and scaled so that the shoulder–hip height is 0.5 (unitless)

The authors' released evaluation differs from the paper's text in three ways, computed by
:func:`authors_scores` (reported as the ``†`` columns beside the paper's): E_vel compares the finite-
difference velocities of the *full* ``qpos`` (MuJoCo's tangent space: root linear and angular velocity
and every hinge, nv = 58), A_accl is the mean |acceleration| over those 58 dimensions, and both, with
E_pose, skip 10 frames at each end of a take and are averaged over takes (not frames).
"""

from __future__ import annotations

import numpy as np

from egopose.geometry import quat_to_euler
from egopose.sim.features import de_heading


def pose_angles(qpos: np.ndarray) -> np.ndarray:
    """Root roll and pitch (heading removed) followed by the hinge angles. (T, nq) -> (T, 2 + H)"""
    zyx = quat_to_euler(de_heading(qpos[:, 3:7]), "ZYX")  # yaw (≈ 0), pitch, roll
    return np.concatenate([zyx[:, [2, 1]], qpos[:, 7:]], axis=1)


def finite_difference(x: np.ndarray, fps: float) -> np.ndarray:
    """Forward differences along time. (T, D) -> (T - 1, D)"""
    return np.diff(x, axis=0) * fps


def pose_error_per_frame(qpos: np.ndarray, qpos_gt: np.ndarray) -> np.ndarray:
    """‖p_t − p̂_t‖₂ per frame (radians). (T, nq), (T, nq) -> (T,)"""
    return np.linalg.norm(pose_angles(qpos) - pose_angles(qpos_gt), axis=1)


def pose_error(qpos: np.ndarray, qpos_gt: np.ndarray) -> float:
    """E_pose (radians): the mean of :func:`pose_error_per_frame`."""
    return float(np.mean(pose_error_per_frame(qpos, qpos_gt)))


def velocity_error_per_frame(qpos: np.ndarray, qpos_gt: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """‖v_t − v̂_t‖₂ per step t -> t + 1 (radians / s). (T, nq), (T, nq) -> (T − 1,)"""
    v = finite_difference(pose_angles(qpos), fps)
    v_gt = finite_difference(pose_angles(qpos_gt), fps)
    return np.linalg.norm(v - v_gt, axis=1)


def velocity_error(qpos: np.ndarray, qpos_gt: np.ndarray, fps: float = 30.0) -> float:
    """E_vel (radians / s): the mean of :func:`velocity_error_per_frame`."""
    return float(np.mean(velocity_error_per_frame(qpos, qpos_gt, fps)))


def hinge_acceleration(qpos: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """Second finite difference of the hinge angles (radians / s²), centred on frames 1..T − 2.
    (T, nq) -> (T − 2, H)"""
    return finite_difference(finite_difference(qpos[:, 7:], fps), fps)


def acceleration_per_frame(qpos: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """‖v̇_t‖₁ / G per frame, centred on t + 1 (radians / s²). (T, nq) -> (T − 2,)"""
    return np.abs(hinge_acceleration(qpos, fps)).mean(1)


def mean_acceleration(qpos: np.ndarray, fps: float = 30.0) -> float:
    """A_accl over the actuated DoFs (hinges) of the prediction (radians / s²): the mean of |
    :func:`hinge_acceleration`| over frames and hinges (equal to the mean of :func:`acceleration_per_frame`
    up to rounding)."""
    return float(np.mean(np.abs(hinge_acceleration(qpos, fps))))


def normalize_keypoints(kp: np.ndarray, hip: int, shoulder: int) -> np.ndarray:
    """Hip keypoint at the origin, shoulder–hip distance scaled to 0.5, per frame. (T, J, 2) -> (T, J, 2)"""
    rel = kp - kp[:, hip: hip + 1]
    height = np.linalg.norm(rel[:, shoulder], axis=-1)
    return 0.5 * rel / np.maximum(height, 1e-9)[:, None, None]


def keypoint_error(kp: np.ndarray, kp_gt: np.ndarray, hip: int, shoulder: int) -> float:
    """E_key on 2D keypoints (T, J, 2), both normalised with :func:`normalize_keypoints`."""
    a = normalize_keypoints(kp, hip, shoulder)
    b = normalize_keypoints(kp_gt, hip, shoulder)
    return float(np.mean(np.linalg.norm(a - b, axis=-1)))


#: Frames the authors' evaluation leaves out at each end of a take.
AUTHORS_SKIP = 10


def qpos_velocity(model, qpos: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """Finite-difference velocities of the full ``qpos`` in MuJoCo's tangent space (root linear velocity in
    the world, root angular velocity in the root frame, hinge rates). (T, nq) -> (T − 1, nv)"""
    import mujoco

    v = np.zeros((len(qpos) - 1, model.nv))
    for t in range(len(qpos) - 1):
        mujoco.mj_differentiatePos(model, v[t], 1.0 / fps, qpos[t], qpos[t + 1])
    return v


def authors_scores(qpos: np.ndarray, qpos_gt: np.ndarray, model, fps: float = 30.0,
                   skip: int = AUTHORS_SKIP) -> dict[str, float]:
    """One take's E_pose, E_vel and A_accl as the authors' released evaluation computes them (module
    docstring): full-qpos velocities, all nv dimensions, ``skip`` frames dropped at each end. A take too
    short to keep any frame is scored on all of it."""
    T = len(qpos)
    a, b = (skip, T - skip) if T - 2 * skip >= 3 else (0, T)
    q, g = qpos[a:b], qpos_gt[a:b]
    v, v_gt = qpos_velocity(model, q, fps), qpos_velocity(model, g, fps)
    acc = np.diff(v, axis=0) * fps
    return {"E_pose†": pose_error(q, g), "E_vel†": float(np.mean(np.linalg.norm(v - v_gt, axis=1))),
            "A_accl†": float(np.mean(np.abs(acc)))}
