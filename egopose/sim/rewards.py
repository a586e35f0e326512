"""The paper's reward (Eq. 2-7), one pure function per term. Inputs are batched over leading axes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egopose.geometry import quat_angle, quat_conj, quat_mul


def quat_diff_angle(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """‖q ⊖ q̂‖: the rotation angle of the relative quaternion from q̂ to q. Shape: (...)"""
    return quat_angle(quat_mul(q, quat_conj(q_ref)))


def pose_reward(local_quats: np.ndarray, ref_local_quats: np.ndarray, half_angle: bool = False,
                sharpness: float = 2.0) -> np.ndarray:
    """Eq. 3: r_q = exp(-k Σ_j ‖q_j ⊖ q̂_j‖²) over non-root joints, k = ``sharpness`` (the paper: 2).
    quats (..., J, 4) -> (...)

    ``half_angle``: ‖q ⊖ q̂‖ is half the rotation angle (the norm of the relative quaternion's vector
    part's angle, as the authors' released code computes it), a 4× gentler exponent than the full angle."""
    ang = quat_diff_angle(local_quats, ref_local_quats)
    if half_angle:
        ang = 0.5 * ang
    return np.exp(-sharpness * np.sum(ang ** 2, axis=-1))


def end_effector_reward(ee: np.ndarray, ref_ee: np.ndarray, sharpness: float = 20.0) -> np.ndarray:
    """Eq. 4: r_e = exp(-k Σ_e ‖e_t - ê_t‖²), root-to-end-effector vectors in the heading frame, k = ``sharpness``
    (the paper: 20). (..., E, 3) -> (...)"""
    return np.exp(-sharpness * np.sum((ee - ref_ee) ** 2, axis=(-1, -2)))


def root_pose_reward(height: np.ndarray, ref_height: np.ndarray, root_quat: np.ndarray,
                     ref_root_quat: np.ndarray) -> np.ndarray:
    """Eq. 5: r_p = exp(-300 ((h - ĥ)² + ‖q_r ⊖ q̂_r‖²)), root orientations de-headed."""
    return np.exp(-300.0 * ((height - ref_height) ** 2 + quat_diff_angle(root_quat, ref_root_quat) ** 2))


def root_velocity_reward(lin: np.ndarray, ref_lin: np.ndarray, ang: np.ndarray, ref_ang: np.ndarray) -> np.ndarray:
    """Eq. 6: r_v = exp(-‖l - l̂‖² - 0.1 ‖ω - ω̂‖²), root velocities in the heading frame. (..., 3)"""
    return np.exp(-np.sum((lin - ref_lin) ** 2, axis=-1) - 0.1 * np.sum((ang - ref_ang) ** 2, axis=-1))


def residual_force_reward(u: np.ndarray, k: float = 1.0) -> np.ndarray:
    """Residual force control's penalty (Yuan & Kitani 2020), as a reward in (0, 1]: exp(-k ‖u‖²) for the
    policy's normalised root wrench u (..., 6) -> (...). Not in the ICCV 2019 paper."""
    return np.exp(-k * np.sum(u ** 2, axis=-1))


def decay_factor(t: np.ndarray, horizon: int) -> np.ndarray:
    """Eq. 7: β = (T - t) / T, for forecasting (t counts steps from the episode's start)."""
    return (horizon - np.asarray(t, dtype=float)) / horizon


@dataclass(frozen=True)
class RewardWeights:
    """Eq. 2's (w_q, w_e, w_p, w_v); estimation defaults (paper Sec. 4.4). Forecasting: (0.3, 0.5, 0.1, 0.1)."""

    pose: float = 0.5
    end_effector: float = 0.3
    root_pose: float = 0.1
    root_velocity: float = 0.1


TERMS = ("pose", "end_effector", "root_pose", "root_velocity")


def total_reward(terms: dict[str, np.ndarray], w: RewardWeights) -> np.ndarray:
    """Eq. 2: r_t = w_q r_q + w_e r_e + w_p r_p + w_v r_v."""
    return (w.pose * terms["pose"] + w.end_effector * terms["end_effector"] + w.root_pose * terms["root_pose"]
            + w.root_velocity * terms["root_velocity"])


# ---- Table 2's reward ablations ------------------------------------------------------------------------
#: the estimation reward of each row of the paper's Table 2: (a) Eq. 2, (b) r_q + r_e, (c) r_q, (d) DeepMimic's
REWARDS = ("paper", "pose+ee", "pose", "deepmimic")
#: the Eq. 2 terms each partial reward keeps
PARTIAL_TERMS = {"paper": TERMS, "pose+ee": ("pose", "end_effector"), "pose": ("pose",)}


def partial_weights(w: RewardWeights, reward: str) -> RewardWeights:
    """Eq. 2's weights for a partial reward of Table 2: the kept terms' weights, the others 0, divided by the kept
    weights' sum (the authors' released code divides every reward by its weights' sum, so a partial reward keeps
    Eq. 2's scale: 1 for a perfect match). ``reward`` in :data:`PARTIAL_TERMS`."""
    if reward not in PARTIAL_TERMS:
        raise ValueError(f"no partial reward {reward!r}; one of {', '.join(PARTIAL_TERMS)}")
    keep = PARTIAL_TERMS[reward]
    kept = {k: getattr(w, k) if k in keep else 0.0 for k in TERMS}
    total = sum(kept.values())
    if total <= 0:
        raise ValueError(f"the weights {w} give the terms {', '.join(keep)} no weight")
    return RewardWeights(**{k: v / total for k, v in kept.items()})


@dataclass(frozen=True)
class DeepMimicWeights:
    """DeepMimic's (Peng et al. 2018, Sec. 5) weights: pose, velocity, end effectors, centre of mass."""

    pose: float = 0.65
    velocity: float = 0.1
    end_effector: float = 0.15
    com: float = 0.1


DEEPMIMIC_TERMS = ("dm_pose", "dm_velocity", "dm_end_effector", "dm_com")


def deepmimic_pose_reward(quats: np.ndarray, ref_quats: np.ndarray) -> np.ndarray:
    """DeepMimic's r^p = exp(-2 Σ_j ‖q_j ⊖ q̂_j‖²) over every joint, the root's world orientation (heading
    included) among them. quats (..., J, 4) -> (...)"""
    return np.exp(-2.0 * np.sum(quat_diff_angle(quats, ref_quats) ** 2, axis=-1))


def deepmimic_velocity_reward(joint_vel: np.ndarray, ref_joint_vel: np.ndarray) -> np.ndarray:
    """DeepMimic's r^v = exp(-0.1 Σ_j ‖q̇_j − q̂̇_j‖²) over the joints' angular velocities (here the hinge
    velocities). (..., H) -> (...)"""
    return np.exp(-0.1 * np.sum((joint_vel - ref_joint_vel) ** 2, axis=-1))


def deepmimic_end_effector_reward(ee_world: np.ndarray, ref_ee_world: np.ndarray) -> np.ndarray:
    """DeepMimic's r^e = exp(-40 Σ_e ‖p_e − p̂_e‖²), end-effector positions in the world frame. (..., E, 3) -> (...)"""
    return np.exp(-40.0 * np.sum((ee_world - ref_ee_world) ** 2, axis=(-1, -2)))


def deepmimic_com_reward(com: np.ndarray, ref_com: np.ndarray) -> np.ndarray:
    """DeepMimic's r^c = exp(-10 ‖p_c − p̂_c‖²), the centre of mass in the world frame. (..., 3) -> (...)"""
    return np.exp(-10.0 * np.sum((com - ref_com) ** 2, axis=-1))


def deepmimic_total_reward(terms: dict[str, np.ndarray], w: DeepMimicWeights = DeepMimicWeights()) -> np.ndarray:
    """DeepMimic's r = w^p r^p + w^v r^v + w^e r^e + w^c r^c (Table 2, row d)."""
    return (w.pose * terms["dm_pose"] + w.velocity * terms["dm_velocity"] + w.end_effector * terms["dm_end_effector"]
            + w.com * terms["dm_com"])
