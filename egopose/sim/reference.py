"""Reference features of a take, precomputed once so that every reward term is a table lookup."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from egopose.geometry import quat_conj, quat_mul
from egopose.humanoid.model import Humanoid
from egopose.sim.features import (center_of_mass, de_heading, end_effector_vectors, local_body_quats,
                                  state_vector, to_heading_frame)


def backward_root_velocities(qpos: np.ndarray, prev_qpos: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Root linear and angular velocity from two poses (backward difference), in the heading frame of the
    current pose. Used identically for the simulated humanoid and the reference. Shapes (..., 3)."""
    lin_w = (qpos[..., 0:3] - prev_qpos[..., 0:3]) / dt
    dq = quat_mul(qpos[..., 3:7], quat_conj(prev_qpos[..., 3:7]))
    dq = np.where(dq[..., :1] < 0, -dq, dq)
    s = np.linalg.norm(dq[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, dq[..., :1])
    axis = dq[..., 1:] / np.maximum(s, 1e-12)
    ang_w = axis * angle / dt
    q = qpos[..., 3:7]
    return to_heading_frame(q, lin_w), to_heading_frame(q, ang_w)


@dataclass
class ReferenceFeatures:
    """Per-frame reference quantities of one take. T frames, B bodies (incl. root), E end effectors.

    Attributes: qpos (T, nq), qvel (T, nv), state (T, S) z_t, local_quats (T, B-1, 4), ee (T, E, 3),
    root_height (T,), root_quat (T, 4) de-headed, root_lin (T, 3), root_ang (T, 3) backward differences,
    head_z_min: the take's lowest head height (fall threshold); for DeepMimic's reward (Table 2, row d):
    ee_world (T, E, 3) end-effector positions and com (T, 3) the centre of mass, both in the world frame.
    """

    name: str
    qpos: np.ndarray
    qvel: np.ndarray
    state: np.ndarray
    local_quats: np.ndarray
    ee: np.ndarray
    root_height: np.ndarray
    root_quat: np.ndarray
    root_lin: np.ndarray
    root_ang: np.ndarray
    head_z_min: float
    ee_world: np.ndarray
    com: np.ndarray

    @property
    def num_frames(self) -> int:
        return self.qpos.shape[0]


class KinematicsCache:
    """Model constants the features need: parent ids, end-effector and root body ids."""

    def __init__(self, h: Humanoid):
        m = h.model
        self.parent = np.array(m.body_parentid[2:])
        self.root_id = h.body_id(h.root_body)
        self.ee_ids = list(h.end_effectors.values())
        self.head_id = h.end_effectors["head"]


def reference_features(h: Humanoid, name: str, qpos: np.ndarray, qvel: np.ndarray, fps: float = 30.0
                       ) -> ReferenceFeatures:
    kc = KinematicsCache(h)
    m = h.model
    d = mujoco.MjData(m)
    T = len(qpos)
    xpos = np.empty((T, m.nbody, 3))
    xquat = np.empty((T, m.nbody, 4))
    xipos = np.empty((T, m.nbody, 3))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        xpos[t] = d.xpos
        xquat[t] = d.xquat
        xipos[t] = d.xipos
    prev = np.concatenate([qpos[:1], qpos[:-1]])
    lin, ang = backward_root_velocities(qpos, prev, 1.0 / fps)
    if T > 1:  # frame 0 has no predecessor: use the forward difference
        lin[0], ang[0] = lin[1], ang[1]
    return ReferenceFeatures(
        name=name, qpos=qpos, qvel=qvel, state=state_vector(qpos, qvel),
        local_quats=local_body_quats(xquat, kc.parent),
        ee=end_effector_vectors(xpos, kc.root_id, kc.ee_ids, qpos[:, 3:7]),
        root_height=qpos[:, 2].copy(), root_quat=de_heading(qpos[:, 3:7]), root_lin=lin, root_ang=ang,
        head_z_min=float(xpos[:, kc.head_id, 2].min()),
        ee_world=xpos[:, kc.ee_ids].copy(), com=center_of_mass(xipos, m.body_mass))


def load_references(dataset, names: list[str], h: Humanoid) -> list[ReferenceFeatures]:
    """Reference features for takes of a :class:`~egopose.data.dataset.Dataset`."""
    out = []
    for n in names:
        t = dataset.take(n)
        out.append(reference_features(h, n, t.qpos, t.qvel, dataset.fps))
    return out
