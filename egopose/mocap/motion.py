"""The source-independent motion that every reader produces and the retargeter consumes.

A :class:`Motion` holds a skeleton's rest pose and, per frame, the global position and orientation
of every joint. Readers differ in how they get there (BVH channels, ASF/AMC degrees of freedom, the
MuJoCo forward kinematics of the CMU walker); from here on all sources look the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from egopose.geometry import (quat_conj, quat_continuous, quat_from_matrix, quat_mul, quat_rotate,
                              quat_slerp)


@dataclass
class Motion:
    """Global joint trajectories of one take.

    Attributes:
        source: where it came from (a path, or ``file#clip``).
        names: joint names, length J, parents before children.
        parents: parent index per joint, ``-1`` for the root. Shape: (J,)
        rest_pos: joint positions in the rest pose. Shape: (J, 3)
        rest_quat: joint orientations in the rest pose. Shape: (J, 4)
        end_pos: rest position of the far end of each joint's bone: the end site for leaves,
            otherwise the joint's own position (bones between joints end at the child). Shape: (J, 3)
        positions: global joint positions per frame. Shape: (T, J, 3)
        rotations: global joint orientations per frame. Shape: (T, J, 4)
        fps: frames per second.
        subject: subject id when known (e.g. ``"16"`` for CMU subject 16), else ``""``.
    """

    source: str
    names: list[str]
    parents: np.ndarray
    rest_pos: np.ndarray
    rest_quat: np.ndarray
    end_pos: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    fps: float
    subject: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def duration(self) -> float:
        return (self.num_frames - 1) / self.fps if self.num_frames > 1 else 0.0

    def index(self, name: str) -> int:
        return self.names.index(name)

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def subtree(self, j: int) -> list[int]:
        """Joint ``j`` and all its descendants."""
        out, frontier = [j], [j]
        while frontier:
            frontier = [c for c in range(self.num_joints) if self.parents[c] in frontier]
            out += frontier
        return out

    def far_end(self, j: int) -> np.ndarray:
        """The rest-pose point of ``j``'s subtree (joints and bone ends) farthest from ``j``. Shape: (3,)"""
        sub = self.subtree(j)
        pts = np.concatenate([self.rest_pos[sub], self.end_pos[sub]])
        return pts[np.argmax(np.linalg.norm(pts - self.rest_pos[j], axis=1))]

    def delta_rotations(self) -> np.ndarray:
        """World-frame rotation of each joint away from its rest orientation,
        ``D = G · G_rest⁻¹``, so that a rest-pose bone vector ``d`` is at ``D d``. Shape: (T, J, 4)"""
        return quat_mul(self.rotations, quat_conj(self.rest_quat)[None])

    def transformed(self, rotation: np.ndarray, scale: float) -> "Motion":
        """The same motion seen in a world rotated by the matrix ``rotation`` and scaled by ``scale``."""
        qw = quat_from_matrix(rotation)
        rot = lambda q: quat_mul(np.broadcast_to(qw, q.shape), q)  # noqa: E731
        return replace(
            self,
            rest_pos=scale * self.rest_pos @ rotation.T,
            end_pos=scale * self.end_pos @ rotation.T,
            positions=scale * self.positions @ rotation.T,
            rest_quat=rot(self.rest_quat),
            rotations=rot(self.rotations),
        )

    def resampled(self, fps: float) -> "Motion":
        """Resample to ``fps``: positions linearly, orientations with slerp, frame 0 kept at time 0."""
        if self.num_frames < 2 or abs(fps - self.fps) < 1e-9:
            return replace(self, fps=fps)
        n_out = int(np.floor(self.duration * fps + 1e-6)) + 1
        t = np.arange(n_out) / fps * self.fps
        i0 = np.minimum(np.floor(t).astype(int), self.num_frames - 2)
        a = (t - i0)[:, None]
        pos = (1 - a[..., None]) * self.positions[i0] + a[..., None] * self.positions[i0 + 1]
        rots = quat_slerp(self.rotations[i0], self.rotations[i0 + 1], np.broadcast_to(a, (n_out, self.num_joints)))
        return replace(self, positions=pos, rotations=quat_continuous(rots), fps=float(fps))

    def with_end_joints(self, joints: list[int]) -> "Motion":
        """The motion with one more joint at the bone end (end site) of each of ``joints``, named
        ``<name>_end``: a child that turns with its parent, so a rig without hand joints gets hands at its
        forearms' ends. Joints whose bone has no length are skipped."""
        names, parents = list(self.names), list(self.parents)
        rest_pos, rest_quat, end_pos = [self.rest_pos], [self.rest_quat], [self.end_pos]
        pos, rot = [self.positions], [self.rotations]
        D = self.delta_rotations()
        for j in joints:
            off = self.end_pos[j] - self.rest_pos[j]
            if np.linalg.norm(off) < 1e-9:
                continue
            name = f"{self.names[j]}_end"
            while name in names:
                name += "_"
            names.append(name)
            parents.append(j)
            rest_pos.append(self.end_pos[j][None])
            end_pos.append(self.end_pos[j][None])
            rest_quat.append(self.rest_quat[j][None])
            pos.append((self.positions[:, j] + quat_rotate(D[:, j], off))[:, None])
            rot.append(self.rotations[:, j][:, None])
        if len(names) == len(self.names):
            return self
        return replace(self, names=names, parents=np.array(parents), rest_pos=np.concatenate(rest_pos),
                       rest_quat=np.concatenate(rest_quat), end_pos=np.concatenate(end_pos),
                       positions=np.concatenate(pos, axis=1), rotations=np.concatenate(rot, axis=1))

    def sliced(self, start: int, stop: int) -> "Motion":
        return replace(self, positions=self.positions[start:stop], rotations=self.rotations[start:stop])


def forward_kinematics(parents: np.ndarray, local_trans: np.ndarray, local_quat: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Chain local transforms into global ones.

    Args:
        parents: parent index per joint (parents first), -1 for the root. Shape: (J,)
        local_trans: joint origin in its parent's frame (the root's: in the world). Shape: (T, J, 3)
        local_quat: joint orientation relative to its parent. Shape: (T, J, 4)

    Returns:
        ``(positions, rotations)`` of shapes (T, J, 3) and (T, J, 4).
    """
    T, J = local_quat.shape[:2]
    pos = np.zeros((T, J, 3))
    rot = np.zeros((T, J, 4))
    for j in range(J):
        p = parents[j]
        if p < 0:
            pos[:, j] = local_trans[:, j]
            rot[:, j] = local_quat[:, j]
        else:
            pos[:, j] = pos[:, p] + quat_rotate(rot[:, p], local_trans[:, j])
            rot[:, j] = quat_mul(rot[:, p], local_quat[:, j])
    return pos, rot
