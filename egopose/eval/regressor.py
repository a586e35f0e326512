"""How much the state regressor F sees of the wearer: its pose error next to a constant pose, and R² by joint.

The constant baseline predicts, for every frame, the mean training state (its pose converted like F's
output): a regressor that does not beat it has learned the average pose, not the wearer's. R² per pose
dimension is ``1 − Σ(p̂ − p)² / Σ(p − p̄)²`` over a test set's frames (p̄: the test set's own mean), so the
constant training pose scores at most 0; groups average their dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from egopose.eval.metrics import pose_angles, pose_error_per_frame, velocity_error_per_frame
from egopose.sim.features import StateLayout, pose_from_state

#: Joint groups of the pose vector (root roll/pitch, then hinges by their body's role).
GROUP_OF_ROLE = {"thigh": "hip", "shin": "knee", "foot": "ankle", "spine": "spine", "neck": "neck/head",
                 "head": "neck/head", "clavicle": "shoulder", "upperarm": "shoulder", "forearm": "elbow",
                 "hand": "wrist"}


def pose_groups(humanoid) -> list[str]:
    """The group of every pose dimension of :func:`~egopose.eval.metrics.pose_angles`. Length 2 + H."""
    out = ["root", "root"]
    for x in humanoid.hinges:
        role = humanoid.role(x.body).split(":")[0].removesuffix("_l").removesuffix("_r")
        out.append(GROUP_OF_ROLE.get(role, role))
    return out


def states_to_qpos(z: np.ndarray, layout: StateLayout) -> np.ndarray:
    """Poses of states at the origin facing +x (what E_pose compares ignores both). (T, S) -> (T, nq)"""
    T = len(z)
    return pose_from_state(z, layout, np.zeros((T, 2)), np.zeros(T))[0]


#: The groups a head camera's view of the scene says most about (the body under it and its stance); the rest
#: (arms, neck, head) it sees little of. E_pose is split by these in :class:`RegressorScore`.
LOWER_BODY = ("root", "hip", "knee", "ankle", "spine")


@dataclass
class RegressorScore:
    """F and the constant pose on one test set: E_pose (rad), E_vel (rad/s), R² per group, frames.

    ``e_pose_own_mean`` is E_pose of the test set's *own* mean pose: the best any constant can do there. The
    gap between it and ``e_pose_constant`` is the offset between the training and the test people's mean
    poses, which no regressor of the wearer's motion removes unless it recognises the person (or the rig).
    ``e_pose_lower*`` / ``e_pose_upper*``: E_pose over the :data:`LOWER_BODY` dimensions and over the others.
    ``e_pose_lower_centred`` / ``..._zero``: the lower body's E_pose with F's and the true angles each centred on
    their take's own mean, and of zero there (the centred constant): the motion F sees, without the per-take
    offset of a person's (or a rig's) mean pose. ``corr``: per group, the correlation of the centred angles
    (all frames and the group's dimensions pooled).
    """

    frames: int
    e_pose: float
    e_vel: float
    e_pose_constant: float
    e_vel_constant: float
    r2: dict[str, float]
    e_pose_own_mean: float = float("nan")
    e_pose_lower: float = float("nan")
    e_pose_lower_constant: float = float("nan")
    e_pose_upper: float = float("nan")
    e_pose_upper_constant: float = float("nan")
    e_pose_lower_centred: float = float("nan")
    e_pose_lower_centred_zero: float = float("nan")
    corr: dict[str, float] = field(default_factory=dict)

    @property
    def gain(self) -> float:
        """How far below the constant pose F's E_pose is (0.3: 30 % lower)."""
        return 1.0 - self.e_pose / self.e_pose_constant


def score_regressor(pred: list[np.ndarray], truth: list[np.ndarray], mean_state: np.ndarray, humanoid,
                    fps: float = 30.0) -> RegressorScore:
    """Score F's state estimates ``pred`` against ``truth`` (lists of (T_i, S) per take), next to the
    constant ``mean_state`` (S,). Frame-weighted over takes."""
    layout = StateLayout(humanoid.num_hinges)
    errs, verrs, cerrs, cverrs, P, Y, C, Pc, Yc = [], [], [], [], [], [], [], [], []
    for zp, zt in zip(pred, truth):
        qp, qt = states_to_qpos(zp, layout), states_to_qpos(zt, layout)
        qc = states_to_qpos(np.broadcast_to(mean_state, zt.shape).copy(), layout)
        errs.append(pose_error_per_frame(qp, qt))
        cerrs.append(pose_error_per_frame(qc, qt))
        verrs.append(velocity_error_per_frame(qp, qt, fps))
        cverrs.append(velocity_error_per_frame(qc, qt, fps))
        P.append(pose_angles(qp))
        Y.append(pose_angles(qt))
        C.append(pose_angles(qc))
        Pc.append(P[-1] - P[-1].mean(0))
        Yc.append(Y[-1] - Y[-1].mean(0))
    P, Y, C, Pc, Yc = (np.concatenate(x) for x in (P, Y, C, Pc, Yc))
    sse = ((P - Y) ** 2).sum(0)
    sst = ((Y - Y.mean(0)) ** 2).sum(0)
    r2 = 1.0 - sse / np.maximum(sst, 1e-12)
    groups = pose_groups(humanoid)
    by = {g: float(np.mean([r for r, gg in zip(r2, groups) if gg == g])) for g in dict.fromkeys(groups)}
    lower = np.isin(groups, LOWER_BODY)

    def e(x: np.ndarray, dims) -> float:  # E_pose of the frames x over some pose dimensions
        return float(np.linalg.norm((x - Y)[:, dims], axis=1).mean())

    def corr(g: str) -> float:
        d = np.asarray(groups) == g
        a, b = Pc[:, d].ravel(), Yc[:, d].ravel()
        return float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else float("nan")

    cat = np.concatenate
    return RegressorScore(len(P), float(cat(errs).mean()), float(cat(verrs).mean()), float(cat(cerrs).mean()),
                          float(cat(cverrs).mean()), by, e_pose_own_mean=e(Y.mean(0), slice(None)),
                          e_pose_lower=e(P, lower), e_pose_lower_constant=e(C, lower),
                          e_pose_upper=e(P, ~lower), e_pose_upper_constant=e(C, ~lower),
                          e_pose_lower_centred=float(np.linalg.norm((Pc - Yc)[:, lower], axis=1).mean()),
                          e_pose_lower_centred_zero=float(np.linalg.norm(Yc[:, lower], axis=1).mean()),
                          corr={g: corr(g) for g in ("hip", "knee")})


def score_table(rows: dict[str, RegressorScore], groups=("hip", "knee", "ankle", "spine", "shoulder", "elbow")) -> str:
    """Markdown: one row per (label, score)."""
    head = ("| test set | frames | E_pose F | E_pose constant | F below constant | E_pose own mean | "
            "lower body F / constant | upper body F / constant | lower body centred per take: F / zero | "
            "correlation centred: hip / knee | E_vel F | E_vel constant | "
            + " | ".join(f"R² {g}" for g in groups) + " |")
    lines = [head, "| " + " | ".join(["---"] * (12 + len(groups))) + " |"]
    for label, s in rows.items():
        lines.append(f"| {label} | {s.frames} | {s.e_pose:.3f} | {s.e_pose_constant:.3f} | {100 * s.gain:.1f} % | "
                     f"{s.e_pose_own_mean:.3f} | {s.e_pose_lower:.3f} / {s.e_pose_lower_constant:.3f} | "
                     f"{s.e_pose_upper:.3f} / {s.e_pose_upper_constant:.3f} | "
                     f"{s.e_pose_lower_centred:.3f} / {s.e_pose_lower_centred_zero:.3f} | "
                     f"{s.corr.get('hip', float('nan')):.2f} / {s.corr.get('knee', float('nan')):.2f} | "
                     f"{s.e_vel:.2f} | {s.e_vel_constant:.2f} | "
                     + " | ".join(f"{s.r2.get(g, float('nan')):.2f}" for g in groups) + " |")
    return "\n".join(lines)
