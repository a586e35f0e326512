"""The state regressor F (paper Sec. 3.1, "Initial State Estimation") and PoseReg (Sec. 4.2).

F maps the CNN features ψ_{1:T} of a video to the humanoid states z_{1:T}: a bidirectional LSTM gives the
visual context φ_t ∈ R^128, an MLP (300, 200) gives z_t; trained with MSE. PoseReg turns F's states into
a global pose sequence by integrating the predicted root velocities (position and heading).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from egopose.geometry import quat_from_axis_angle, quat_mul, quat_normalize, quat_rotate
from egopose.rl.networks import mlp
from egopose.sim.features import StateLayout


@dataclass(frozen=True)
class RegressorConfig:
    feature_dim: int = 128        # ψ_t
    context_dim: int = 128        # φ_t (the BiLSTM's two directions, 64 each)
    hidden: tuple[int, ...] = (300, 200)
    state_dim: int = 115          # z_t of the default humanoid


class VisualContext(nn.Module):
    """φ_{1:T} = BiLSTM(ψ_{1:T}). Shape: (B, T, feature_dim) -> (B, T, context_dim)"""

    def __init__(self, feature_dim: int = 128, context_dim: int = 128):
        super().__init__()
        self.lstm = nn.LSTM(feature_dim, context_dim // 2, batch_first=True, bidirectional=True)

    def forward(self, psi: torch.Tensor) -> torch.Tensor:
        return self.lstm(psi)[0]


class StateRegressor(nn.Module):
    """F: ψ_{1:T} -> z_{1:T} (normalised state units; see :class:`StateScaler`). (B, T, F) -> (B, T, S)"""

    def __init__(self, cfg: RegressorConfig = RegressorConfig()):
        super().__init__()
        self.cfg = cfg
        self.context = VisualContext(cfg.feature_dim, cfg.context_dim)
        self.head = mlp(cfg.context_dim, cfg.hidden, cfg.state_dim)

    def forward(self, psi: torch.Tensor) -> torch.Tensor:
        return self.head(self.context(psi))


@dataclass
class StateScaler:
    """Per-dimension standardisation of z (fitted on the training takes)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, z: np.ndarray) -> "StateScaler":
        return cls(z.mean(axis=0), np.maximum(z.std(axis=0), 1e-3))

    def encode(self, z: np.ndarray) -> np.ndarray:
        return (z - self.mean) / self.std

    def decode(self, zn: np.ndarray) -> np.ndarray:
        return zn * self.std + self.mean


def integrate_states(z: np.ndarray, layout: StateLayout, fps: float = 30.0, start_xy=(0.0, 0.0),
                     start_heading: float = 0.0) -> np.ndarray:
    """PoseReg: a global qpos sequence from states z (T, S) by integrating the root's heading-frame linear
    velocity and its yaw rate; height, de-headed root orientation and hinge angles come from z. -> (T, 7 + H)"""
    T = len(z)
    lin = z[:, layout.root_linvel]
    yaw_rate = z[:, layout.root_angvel][:, 2]
    heading = start_heading + np.concatenate([[0.0], np.cumsum(yaw_rate[:-1]) / fps])
    hq = quat_from_axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (T, 3)), heading)
    vel_world = quat_rotate(hq, lin)
    xy = np.asarray(start_xy, float) + np.concatenate([np.zeros((1, 2)), np.cumsum(vel_world[:-1, :2], 0) / fps])
    qpos = np.zeros((T, 7 + layout.num_hinges))
    qpos[:, :2] = xy
    qpos[:, 2] = z[:, layout.root_height][:, 0]
    qpos[:, 3:7] = quat_normalize(quat_mul(hq, quat_normalize(z[:, layout.root_quat])))
    qpos[:, 7:] = z[:, layout.hinge_pos]
    return qpos
