"""Video-conditioned GAIL (VGAIL, Yuan & Kitani ECCV 2018; the paper's control baseline, Sec. 4.2).

VGAIL learns the control policy without a hand-made imitation reward: a discriminator D tells the humanoid's
transitions from the mocap's, given what the video says, and the policy is rewarded for fooling it. Here:

* D's input x_t = z_{t+1} ⊕ g_{t+1}: the humanoid's state after the step (heading frame, the state layout) and
  the video's guide for that frame (F's ẑ_{t+1} ⊕ φ_{t+1}, what the estimation policy sees of the video). Expert
  inputs: the mocap's own state of frame t + 1 with the same guide (:func:`expert_inputs`).
* D = P(expert | x): an MLP (256, 256) on x standardised by the expert inputs' statistics (fixed at the start,
  saved with D), trained by binary cross-entropy on equal numbers of expert and policy inputs each iteration
  (:func:`discriminator_loss`, :func:`update_discriminator`).
* The reward (:func:`gail_reward`): r = −log(1 − D(x)) = softplus(logit), clipped at ``reward_clip``: high where
  the transition looks like the mocap's.

With joint torques as actions (``EnvConfig.actuation = "torque"``) this is VGAIL's setting; the trainer
(:mod:`egopose.rl.trainer`, ``PPOTrainConfig.gail``) replaces the env's Eq. 2 reward by this one and recomputes
the advantages on the learner (the Eq. 2 terms are still logged).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from egopose.rl.networks import mlp


@dataclass(frozen=True)
class GailConfig:
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 1e-5              # slow on purpose: with 1e-4 and 2 passes D told the falling humanoid from the
    epochs: int = 1               # mocap perfectly after one iteration and the reward vanished (mean 1.5e-5)
    minibatch: int = 1024         # policy inputs per step (with as many expert inputs)
    reward_clip: float = 10.0     # r ≤ this

    def __post_init__(self):
        if self.epochs < 1 or self.minibatch < 1 or not self.lr > 0 or not self.reward_clip > 0:
            raise ValueError(f"bad GAIL settings: {self}")


class Discriminator(nn.Module):
    """D's logit of x (..., X) -> (...,); ``mean``/``std`` standardise x (buffers: saved with the weights)."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        self.net = mlp(in_dim, hidden, 1)
        self.register_buffer("mean", torch.zeros(in_dim))
        self.register_buffer("std", torch.ones(in_dim))

    def set_statistics(self, x: np.ndarray) -> None:
        """Standardise by the moments of (expert) inputs x (N, X), a floor of 1e-3 on the std."""
        self.mean.copy_(torch.as_tensor(x.mean(0), dtype=torch.float32))
        self.std.copy_(torch.as_tensor(np.maximum(x.std(0), 1e-3), dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net((x - self.mean) / self.std)[..., 0]


def gail_reward(logit: np.ndarray | torch.Tensor, clip: float = 10.0) -> np.ndarray:
    """r = −log(1 − D) = softplus(logit) with D = sigmoid(logit), at most ``clip``. (N,) -> (N,)"""
    l = torch.as_tensor(logit, dtype=torch.float64)
    return torch.clamp(nn.functional.softplus(l), max=clip).numpy()


def discriminator_loss(d: Discriminator, expert: torch.Tensor, policy: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy: expert inputs labelled 1, policy inputs 0 (the mean over both). Scalar."""
    le, lp = d(expert), d(policy)
    bce = nn.functional.binary_cross_entropy_with_logits
    return 0.5 * (bce(le, torch.ones_like(le)) + bce(lp, torch.zeros_like(lp)))


def update_discriminator(d: Discriminator, opt: torch.optim.Optimizer, expert_x: np.ndarray, policy_x: np.ndarray,
                         cfg: GailConfig, rng: np.random.Generator) -> dict:
    """``cfg.epochs`` passes over the policy inputs (N, X) in minibatches, each beside as many expert inputs drawn
    from ``expert_x`` (M, X). Returns the last loss and D's accuracy on the whole of both before the update."""
    pe = torch.as_tensor(expert_x[rng.integers(0, len(expert_x), min(len(policy_x), len(expert_x)))],
                         dtype=torch.float32)
    pp = torch.as_tensor(policy_x, dtype=torch.float32)
    with torch.no_grad():
        acc = 0.5 * (float((d(pe) > 0).float().mean()) + float((d(pp) <= 0).float().mean()))
    loss = torch.zeros(())
    for _ in range(cfg.epochs):
        for idx in np.array_split(rng.permutation(len(pp)), max(1, -(-len(pp) // cfg.minibatch))):
            ex = torch.as_tensor(expert_x[rng.integers(0, len(expert_x), len(idx))], dtype=torch.float32)
            loss = discriminator_loss(d, ex, pp[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return {"d_loss": float(loss.detach()), "d_accuracy": acc}


def expert_inputs(states: list[np.ndarray], guide_obs: list[np.ndarray]) -> np.ndarray:
    """The expert's x of every transition t -> t + 1 of every take: its state z_{t+1} (T, S) ⊕ the guide of frame
    t + 1 (T, G). -> (Σ (T − 1), S + G)"""
    return np.concatenate([np.concatenate([z[1:], g[1:]], axis=1) for z, g in zip(states, guide_obs)])
