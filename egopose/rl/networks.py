"""Policy and value networks of the paper (Sec. 3): MLP (300, 200), ReLU; Gaussian with fixed covariance."""

from __future__ import annotations

import math

import torch
from torch import nn


def mlp(inp: int, hidden: tuple[int, ...], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(inp, h), nn.ReLU()]
        inp = h
    layers.append(nn.Linear(inp, out))
    return nn.Sequential(*layers)


class GaussianPolicy(nn.Module):
    """π(a|s) = N(μ_θ(s), Σ), Σ = diag(σ²) fixed (paper: σ² = 0.1). obs (N, S) -> mean (N, A)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden=(300, 200), action_var: float = 0.1):
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim)
        last = self.net[-1]
        nn.init.zeros_(last.bias)
        last.weight.data.mul_(0.1)  # start near the zero action
        self.register_buffer("log_std", torch.full((act_dim,), 0.5 * math.log(action_var)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.log_prob_of_mean(self.net(obs), act)

    def log_prob_of_mean(self, mean: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """log π(act) for the Gaussian of mean ``mean`` (N, A) -> (N,)."""
        std = self.log_std.exp()
        z = (act - mean) / std
        return (-0.5 * z.pow(2) - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


class ValueNet(nn.Module):
    def __init__(self, obs_dim: int, hidden=(300, 200)):
        super().__init__()
        self.net = mlp(obs_dim, hidden, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)
