"""Left/right mirroring of takes: the motion reflected in the world's x–z plane (y → −y), left and right
bodies swapped. A data augmentation that doubles the motion without new capture.

For a reflection M = diag(1, −1, 1), a rotation by θ about the unit axis a becomes, conjugated,
``M R(a, θ) M = R(M a, −θ)``. So a hinge of body b with world axis a (at the rest pose) maps onto the
hinge of b's mirror body whose world axis is ±M a, with angle ∓θ; the root's quaternion (w, x, y, z)
maps to (w, −x, y, −z) and its position to (x, −y, z). The pairing of hinges is found from the model (rest
axes and body roles), not from names, and is exact — mirroring twice returns the take bit for bit — when
the humanoid's rest pose is left/right symmetric; the tests check both.
"""

from __future__ import annotations

import mujoco
import numpy as np

from egopose.humanoid.model import Humanoid

REFLECT = np.array([1.0, -1.0, 1.0])


def _mirror_role(role: str) -> str:
    if role.endswith("_l"):
        return role[:-2] + "_r"
    if role.endswith("_r"):
        return role[:-2] + "_l"
    return role


class Mirror:
    """Mirror maps for one humanoid.

    Attributes:
        body_perm: for body index i (in ``humanoid.body_names`` order), the index of its mirror body.
            Shape: (B,)
        hinge_perm: for hinge k, the hinge its mirror angle comes from. Shape: (H,)
        hinge_sign: the sign that angle takes. Shape: (H,)
    """

    def __init__(self, humanoid: Humanoid, tol: float = 1e-6):
        h = self.h = humanoid
        names = h.body_names
        by_role = {h.role(b): b for b in names}
        self.body_perm = np.array([names.index(by_role[_mirror_role(h.role(b))]) for b in names])
        d = h.make_data()
        d.qpos[:] = h.model.qpos0
        mujoco.mj_kinematics(h.model, d)
        hinges = h.hinges
        axes = np.array([d.xaxis[int(h.model.dof_jntid[x.dof_addr])] for x in hinges])  # world axes at rest
        perm, sign = [], []
        for k, x in enumerate(hinges):
            mb = names[self.body_perm[names.index(x.body)]]
            target = REFLECT * axes[k]
            cands = [j for j, y in enumerate(hinges) if y.body == mb]
            dots = [float(axes[j] @ target) for j in cands]
            best = int(np.argmax(np.abs(dots)))
            if abs(abs(dots[best]) - 1.0) > 1e-3:
                raise ValueError(f"humanoid {h.path}: hinge {x.name} has no mirror hinge on body {mb}")
            perm.append(cands[best])
            sign.append(-1.0 if dots[best] > 0 else 1.0)
        self.hinge_perm = np.array(perm)
        self.hinge_sign = np.array(sign)
        self.symmetric = bool(np.all(self.hinge_perm[self.hinge_perm] == np.arange(len(hinges))))
        self._addr = np.array([x.qpos_addr for x in hinges])

    def qpos(self, qpos: np.ndarray) -> np.ndarray:
        """Mirrored trajectory. Shape: (T, nq) -> (T, nq)"""
        out = np.array(qpos, dtype=np.float64, copy=True)
        h = self.h
        out[:, h.root_pos_slice] *= REFLECT
        q = qpos[:, h.root_quat_slice]
        out[:, h.root_quat_slice] = q * np.array([1.0, -1.0, 1.0, -1.0])
        out[:, self._addr] = self.hinge_sign * qpos[:, self._addr[self.hinge_perm]]
        return out

    def source_pos(self, pos: np.ndarray) -> np.ndarray:
        """Mirrored per-body points (root-relative source joints). Shape: (T, B, 3) -> (T, B, 3)"""
        return (pos * REFLECT.astype(pos.dtype))[:, self.body_perm]

    def asymmetry(self) -> float:
        """Largest distance (m) between a rest-pose body origin and the mirror of its mirror body's."""
        p = self.h.body_positions(self.h.model.qpos0[None])[0]
        return float(np.max(np.linalg.norm(p - (p * REFLECT)[self.body_perm], axis=-1)))

