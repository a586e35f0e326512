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


def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
        episode_end: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalized advantage estimation over one env's time-ordered samples. All shapes (T,).

    ``next_values[t]`` is V(s_{t+1}) (for a truncated episode: of its final observation);
    ``terminated`` zeroes the bootstrap (a fall), ``episode_end`` stops the recursion (any episode end).
    Returns ``(advantages, returns)``.
    """
    T = len(rewards)
    adv = np.zeros(T)
    last = 0.0
    for t in range(T - 1, -1, -1):
        nv = 0.0 if terminated[t] else next_values[t]
        delta = rewards[t] + gamma * nv - values[t]
        if episode_end[t]:
            last = 0.0
        last = delta + gamma * lam * last
        adv[t] = last
    return adv, adv + values


def ppo_update(policy: GaussianPolicy, value: ValueNet, opt_pi: torch.optim.Optimizer, opt_v: torch.optim.Optimizer,
               batch: dict[str, np.ndarray], cfg: PPOConfig, rng: np.random.Generator) -> dict[str, float]:
    """Clipped-surrogate epochs over a batch (obs (N,S) normalised, act (N,A), logp (N,), adv, ret (N,))."""
    obs = torch.as_tensor(batch["obs"], dtype=torch.float32)
    act = torch.as_tensor(batch["act"], dtype=torch.float32)
    logp_old = torch.as_tensor(batch["logp"], dtype=torch.float32)
    adv = torch.as_tensor(batch["adv"], dtype=torch.float32)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ret = torch.as_tensor(batch["ret"], dtype=torch.float32)
    n = len(obs)
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "clip_frac": 0.0, "approx_kl": 0.0}
    count = 0
    for _ in range(cfg.epochs):
        perm = rng.permutation(n)
        for s in range(0, n, cfg.minibatch):
            idx = torch.as_tensor(perm[s:s + cfg.minibatch])
            ratio = torch.exp(policy.log_prob(obs[idx], act[idx]) - logp_old[idx])
            a = adv[idx]
            loss_pi = -torch.min(ratio * a, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * a).mean()
            opt_pi.zero_grad()
            loss_pi.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            opt_pi.step()
            loss_v = (value(obs[idx]) - ret[idx]).pow(2).mean()
            opt_v.zero_grad()
            loss_v.backward()
            torch.nn.utils.clip_grad_norm_(value.parameters(), cfg.max_grad_norm)
            opt_v.step()
            with torch.no_grad():
                stats["policy_loss"] += float(loss_pi)
                stats["value_loss"] += float(loss_v)
                stats["clip_frac"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
                stats["approx_kl"] += float((ratio - 1 - torch.log(ratio)).mean())
            count += 1
    return {k: v / max(count, 1) for k, v in stats.items()}
