"""The humanoid state z_t in the local heading frame (paper Sec. 3: "all features are computed in the
humanoid's local heading coordinate frame") and the kinematic quantities the rewards compare.

All functions are batched over leading axes. Heading = yaw of the root's forward (+x) axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egopose.geometry import (heading_angle, quat_conj, quat_from_axis_angle, quat_mul, quat_positive,
                              quat_rotate)

Z = np.array([0.0, 0.0, 1.0])


def heading_quat(q: np.ndarray) -> np.ndarray:
    """Pure yaw quaternion of the heading of orientation ``q``. Shape: (..., 4)"""
    return quat_from_axis_angle(np.broadcast_to(Z, q.shape[:-1] + (3,)), heading_angle(q))


def de_heading(q: np.ndarray) -> np.ndarray:
    """``q`` with its heading removed (roll and pitch kept), w ≥ 0. Shape: (..., 4)"""
    return quat_positive(quat_mul(quat_conj(heading_quat(q)), q))


def to_heading_frame(q_root: np.ndarray, v_world: np.ndarray) -> np.ndarray:
    """World vectors expressed in the heading frame of root orientation ``q_root``. v: (..., K, 3) or (..., 3)"""
    h = quat_conj(heading_quat(q_root))
    if v_world.ndim == q_root.ndim + 1:
        h = np.broadcast_to(h[..., None, :], v_world.shape[:-1] + (4,))
    return quat_rotate(h, v_world)


@dataclass(frozen=True)
class StateLayout:
    """Named slices of the state vector z_t (no bare index arithmetic elsewhere)."""

    num_hinges: int

    @property
    def root_height(self) -> slice:
        return slice(0, 1)

    @property
    def root_quat(self) -> slice:  # de-headed
        return slice(1, 5)

    @property
    def hinge_pos(self) -> slice:
        return slice(5, 5 + self.num_hinges)

    @property
    def root_linvel(self) -> slice:  # heading frame
        s = 5 + self.num_hinges
        return slice(s, s + 3)

    @property
    def root_angvel(self) -> slice:  # heading frame
        s = 8 + self.num_hinges
        return slice(s, s + 3)

    @property
    def hinge_vel(self) -> slice:
        s = 11 + self.num_hinges
        return slice(s, s + self.num_hinges)

    @property
    def size(self) -> int:
        return 11 + 2 * self.num_hinges


def root_velocities(qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Root linear and angular velocity in the heading frame. MuJoCo's free joint keeps the linear
    velocity in the world and the angular one in the body frame. Shapes: (..., 3), (..., 3)"""
    q = qpos[..., 3:7]
    lin = to_heading_frame(q, qvel[..., 0:3])
    ang_world = quat_rotate(q, qvel[..., 3:6])
    return lin, to_heading_frame(q, ang_world)


def state_vector(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """z_t: root height, de-headed root orientation, hinge angles, root linear and angular velocity in the
    heading frame, hinge velocities. qpos (..., nq), qvel (..., nv) -> (..., 11 + 2H)"""
    lin, ang = root_velocities(qpos, qvel)
    return np.concatenate([qpos[..., 2:3], de_heading(qpos[..., 3:7]), qpos[..., 7:], lin, ang, qvel[..., 6:]], -1)


def local_body_quats(xquat: np.ndarray, parent: np.ndarray) -> np.ndarray:
    """Each non-root body's orientation relative to its parent. xquat (..., nbody, 4) incl. world;
    parent: parent body id for bodies 2.. (the root's children onward). Returns (..., nbody - 2, 4)."""
    child = xquat[..., 2:, :]
    par = xquat[..., parent, :]
    return quat_mul(quat_conj(par), child)


def end_effector_vectors(xpos: np.ndarray, root_id: int, ee_ids: list[int], q_root: np.ndarray) -> np.ndarray:
    """Root-to-end-effector vectors in the heading frame (Eq. 4's e_t). xpos (..., nbody, 3) -> (..., E, 3)"""
    v = xpos[..., ee_ids, :] - xpos[..., root_id: root_id + 1, :]
    return to_heading_frame(q_root, v)


def center_of_mass(xipos: np.ndarray, body_mass: np.ndarray) -> np.ndarray:
    """Whole-body centre of mass in the world frame: Σ_b m_b x_b / Σ_b m_b over the bodies' centres of mass
    (MuJoCo's ``xipos``; the world body has no mass). xipos (..., nbody, 3), body_mass (nbody,) -> (..., 3)"""
    m = np.asarray(body_mass, dtype=float)
    return np.einsum("...bi,b->...i", xipos, m) / m.sum()


def pose_from_state(z: np.ndarray, layout: StateLayout, xy: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`state_vector` given what z leaves out: the root's horizontal position ``xy``
    (..., 2) and heading (...,) in radians. z (..., S) -> qpos (..., 7 + H), qvel (..., 6 + H)."""
    heading = np.asarray(heading, float)
    hq = quat_from_axis_angle(np.broadcast_to(Z, heading.shape + (3,)), heading)
    q = quat_mul(hq, z[..., layout.root_quat] / np.linalg.norm(z[..., layout.root_quat], axis=-1, keepdims=True))
    qpos = np.concatenate([np.asarray(xy, float), z[..., layout.root_height], q, z[..., layout.hinge_pos]], -1)
    lin_w = quat_rotate(hq, z[..., layout.root_linvel])
    ang_w = quat_rotate(hq, z[..., layout.root_angvel])
    ang_body = quat_rotate(quat_conj(q), ang_w)
    qvel = np.concatenate([lin_w, ang_body, z[..., layout.hinge_vel]], -1)
    return qpos, qvel
