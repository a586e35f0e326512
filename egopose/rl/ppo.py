"""The PPO algorithm: generalized advantage estimation and the clipped surrogate update."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from egopose.rl.networks import GaussianPolicy, ValueNet


@dataclass(frozen=True)
class PPOConfig:
    gamma: float = 0.95
    lam: float = 0.95
    clip: float = 0.2
    policy_lr: float = 5e-5
    value_lr: float = 3e-4
    epochs: int = 10
    minibatch: int = 2048
    max_grad_norm: float = 40.0
    action_std: float = 0.1 ** 0.5    # σ of the fixed Gaussian (σ² = 0.1: the paper's text; the authors' code: σ = 0.1)
    smooth_temporal: float = 0.0      # λ_T of policy_smoothness_loss (0: the paper's plain PPO)
    smooth_spatial: float = 0.0       # λ_S of policy_smoothness_loss
    smooth_sigma: float = 0.05        # σ_S: perturbation of the normalised observation for the spatial term
    action_l2: float = 0.0            # λ_A of action_magnitude_loss (0: the paper's plain PPO)
    desired_kl: float = 0.0           # > 0: adapt the policy's learning rate to this KL (rsl_rl's rule; see kl_adapt)
    lr_min: float = 1e-6              # bounds of the adapted learning rate
    lr_max: float = 1e-3
    # when the rate adapts: "minibatch" (rsl_rl: before every minibatch, from the KL of the policy so far to the
    # collecting one) or "iteration" (one rate per update, adapted from the update's final KL on the whole batch;
    # the policy's epochs stop once a minibatch's KL exceeds twice the target). Only the recurrent (forecasting)
    # update implements "iteration".
    kl_adapt: str = "minibatch"

    def __post_init__(self):
        if self.kl_adapt not in ("minibatch", "iteration"):
            raise ValueError(f"kl_adapt must be 'minibatch' or 'iteration', got {self.kl_adapt!r}")


def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
        episode_end: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalized advantage estimation over time-ordered samples. All shapes (T,) for one env, or (T, N)
    for N envs side by side (each column its own env; the same numbers as N calls on the columns).

    ``next_values[t]`` is V(s_{t+1}) (for a truncated episode: of its final observation);
    ``terminated`` zeroes the bootstrap (a fall), ``episode_end`` stops the recursion (any episode end).
    Returns ``(advantages, returns)``.
    """
    rewards = np.asarray(rewards, dtype=float)
    adv = np.zeros(rewards.shape)
    last = np.zeros(rewards.shape[1:])
    for t in range(len(rewards) - 1, -1, -1):
        nv = np.where(terminated[t], 0.0, next_values[t])
        delta = rewards[t] + gamma * nv - values[t]
        last = delta + gamma * lam * np.where(episode_end[t], 0.0, last)
        adv[t] = last
    return adv, adv + values


def policy_smoothness_loss(mean: torch.Tensor, mean_next: torch.Tensor, has_next: torch.Tensor,
                           mean_perturbed: torch.Tensor, lam_t: float, lam_s: float) -> torch.Tensor:
    """Action-smoothness regulariser (CAPS, Mysore et al. 2021), squared form, on the policy mean:

        λ_T · mean_{t with a next step} ‖μ(s_t) − μ(s_t+1)‖²  +  λ_S · mean_t ‖μ(s_t) − μ(s_t + ε)‖²,  ε ~ N(0, σ_S² I)

    mean, mean_next, mean_perturbed: (N, A); has_next: (N,) bool (s_t+1 is in the same episode)."""
    temporal = (mean - mean_next).pow(2).sum(-1)
    w = has_next.to(mean.dtype)
    t_term = (temporal * w).sum() / w.sum().clamp(min=1.0)
    s_term = (mean - mean_perturbed).pow(2).sum(-1).mean()
    return lam_t * t_term + lam_s * s_term


def action_magnitude_loss(mean: torch.Tensor, lam: float) -> torch.Tensor:
    """λ_A · mean_t ‖μ(s_t)‖² on the policy mean (N, A): for a residual policy (PD target = a base pose +
    action) it pulls the learned correction toward zero where the reward does not pay for it."""
    return lam * mean.pow(2).sum(-1).mean()


def gaussian_kl(mean_old: torch.Tensor, mean_new: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(π_old ‖ π_new) of two Gaussians with the same fixed diagonal σ: Σ_a (μ_new − μ_old)² / (2σ²),
    averaged over the samples. means (N, A), log_std (A,) -> ()"""
    return ((mean_new - mean_old).pow(2) / (2.0 * torch.exp(2.0 * log_std))).sum(-1).mean()


def adapt_learning_rate(lr: float, kl: float, desired: float, lr_min: float, lr_max: float) -> float:
    """rsl_rl's adaptive schedule: divide the rate by 1.5 when the KL exceeds twice the target, multiply
    it by 1.5 when the KL is under half of it; clamped to [lr_min, lr_max]."""
    if kl > 2.0 * desired:
        lr = lr / 1.5
    elif 0.0 < kl < 0.5 * desired:
        lr = lr * 1.5
    return float(min(max(lr, lr_min), lr_max))


def ppo_update(policy: GaussianPolicy, value: ValueNet, opt_pi: torch.optim.Optimizer, opt_v: torch.optim.Optimizer,
               batch: dict[str, np.ndarray], cfg: PPOConfig, rng: np.random.Generator) -> dict[str, float]:
    """Clipped-surrogate epochs over a batch (obs (N,S) normalised, act (N,A), logp (N,), adv, ret (N,))."""
    if cfg.desired_kl > 0 and cfg.kl_adapt != "minibatch":
        raise ValueError(f"ppo_update adapts its rate per minibatch only, got kl_adapt={cfg.kl_adapt!r}")
    obs = torch.as_tensor(batch["obs"], dtype=torch.float32)
    act = torch.as_tensor(batch["act"], dtype=torch.float32)
    logp_old = torch.as_tensor(batch["logp"], dtype=torch.float32)
    adv = torch.as_tensor(batch["adv"], dtype=torch.float32)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ret = torch.as_tensor(batch["ret"], dtype=torch.float32)
    smooth = cfg.smooth_temporal > 0 or cfg.smooth_spatial > 0
    n = len(obs)
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "clip_frac": 0.0, "approx_kl": 0.0, "smooth_loss": 0.0,
             "action_l2": 0.0}
    count = 0
    action_change = float("nan")  # mean ‖μ(s_t) − μ(s_t+1)‖² of the policy that collected the batch
    if "obs_next" in batch:
        obs_next = torch.as_tensor(batch["obs_next"], dtype=torch.float32)
        has_next = torch.as_tensor(batch["has_next"], dtype=torch.bool)
        if bool(has_next.any()):
            with torch.no_grad():
                action_change = float((policy(obs[has_next]) - policy(obs_next[has_next])).pow(2).sum(-1).mean())
    if cfg.desired_kl > 0:
        with torch.no_grad():
            mean_old = policy(obs)
    for _ in range(cfg.epochs):
        perm = rng.permutation(n)
        for s in range(0, n, cfg.minibatch):
            idx = torch.as_tensor(perm[s:s + cfg.minibatch])
            mean = policy(obs[idx])
            if cfg.desired_kl > 0:
                with torch.no_grad():
                    kl = float(gaussian_kl(mean_old[idx], mean, policy.log_std))
                lr = adapt_learning_rate(opt_pi.param_groups[0]["lr"], kl, cfg.desired_kl, cfg.lr_min, cfg.lr_max)
                for g in opt_pi.param_groups:
                    g["lr"] = lr
            ratio = torch.exp(policy.log_prob_of_mean(mean, act[idx]) - logp_old[idx])
            a = adv[idx]
            loss_pi = -torch.min(ratio * a, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * a).mean()
            loss_s = torch.zeros(())
            if smooth:
                x = obs[idx]
                loss_s = policy_smoothness_loss(mean, policy(obs_next[idx]), has_next[idx],
                                                policy(x + cfg.smooth_sigma * torch.randn_like(x)),
                                                cfg.smooth_temporal, cfg.smooth_spatial)
            magnitude = action_magnitude_loss(mean, 1.0)  # mean ‖μ(s)‖², logged whether or not it is weighted
            loss_m = cfg.action_l2 * magnitude if cfg.action_l2 > 0 else torch.zeros(())
            opt_pi.zero_grad()
            (loss_pi + loss_s + loss_m).backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            opt_pi.step()
            loss_v = (value(obs[idx]) - ret[idx]).pow(2).mean()
            opt_v.zero_grad()
            loss_v.backward()
            torch.nn.utils.clip_grad_norm_(value.parameters(), cfg.max_grad_norm)
            opt_v.step()
            with torch.no_grad():
                stats["policy_loss"] += float(loss_pi)
                stats["smooth_loss"] += float(loss_s)
                stats["action_l2"] += float(magnitude)
                stats["value_loss"] += float(loss_v)
                stats["clip_frac"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
                stats["approx_kl"] += float((ratio - 1 - torch.log(ratio)).mean())
            count += 1
    return {**{k: v / max(count, 1) for k, v in stats.items()}, "action_change": action_change,
            "policy_lr": float(opt_pi.param_groups[0]["lr"])}
