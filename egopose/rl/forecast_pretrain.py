"""Supervised pretraining of the forecasting policy's forecast half (not in the paper): Δ(ν_t, φ) and the two LSTMs.

The forecasting policy builds its mean in two stages (:mod:`egopose.rl.forecast_nets`): a forecast of the next
target state x̂_{t+1} = x_t + Δ(ν_t, φ), then a tracker T that drives the humanoid towards it. A tracker warm start
fills T; Δ starts at zero, so the untrained policy asks to hold the current state, and PPO alone has to discover
from the decayed reward where the body goes next — what the kinematic baselines (ERD, acLSTM) learn by regression
from the same mocap. This module fits the forecast half the same way before PPO:

    min over ctx, cell, head of  mean ‖ Δ(ν_t, φ) − (x*_{t+1} − x̃_t) ‖²

over windows of the training takes (the paper's: 30 context frames of ψ for φ, then the states of the next
``length`` frames), teacher-forced: ν_t reads x̃_{1:t}, the z-filtered ground-truth states plus Gaussian noise
(``input_noise``, z-filtered units, as ERD's training noise), and the target is the next ground-truth state
x*_{t+1} relative to the noisy input (so Δ also learns to pull a drifted state back). With start states (the
estimator's, as in the forecasting episodes) a share ``estimated_start`` of the windows begins in the estimated
state instead of the ground truth, as at test time. With ``self_frames`` > 0 the inputs are auto-conditioned as
acLSTM's (Li et al. 2018): each cycle of ``gt_frames`` ground-truth inputs is followed by ``self_frames`` of the
head's own forecasts x̃_t + Δ_t (not differentiated through), the target still the ground truth's next state
relative to the input — closed-loop inputs drift from the truth, and the head learns to forecast from there.
T, σ and the value are untouched. The z-filter is the run's
(the tracker's state half after a warm start), fixed during the fit.

The fit's log (step, loss, the loss of Δ = 0 on the same batch: holding the state) goes to
``OUT/pretrain_log.csv`` of the forecasting run (:class:`~egopose.rl.forecast_trainer.ForecastTrainer`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from egopose.rl.forecast_nets import ForecastPolicy, head_regression_loss, unroll_cell
from egopose.rl.normalizer import normalize
from egopose.rl.recurrent import context_window


@dataclass(frozen=True)
class HeadPretrainConfig:
    """The supervised fit of the forecast half (module docstring)."""

    steps: int = 1500
    batch: int = 32
    length: int = 90                 # teacher-forced frames per window (the forecast horizon)
    lr: float = 1e-3
    input_noise: float = 0.1         # z-filtered units on ν's inputs
    estimated_start: float = 0.5     # share of windows that begin in the given start state, where there is one
    gt_frames: int = 5               # auto-conditioning (acLSTM's schedule): ground-truth inputs per cycle ...
    self_frames: int = 0             # ... then this many of the head's own forecasts (0: teacher-forced throughout)
    seed: int = 0

    def __post_init__(self):
        for name in ("steps", "batch", "length"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)!r}")
        if self.gt_frames < 1 or self.self_frames < 0:
            raise ValueError(f"gt_frames >= 1 and self_frames >= 0, got {self.gt_frames}, {self.self_frames}")
        if not self.lr > 0 or not self.input_noise >= 0 or not 0 <= self.estimated_start <= 1:
            raise ValueError(f"lr > 0, input_noise >= 0 and estimated_start in [0, 1], got {self.lr}, "
                             f"{self.input_noise}, {self.estimated_start}")


def window_starts(num_frames: Sequence[int], min_start: int, length: int) -> list[tuple[int, int]]:
    """(take, start frame) of every window whose start is ≥ ``min_start`` and whose ``length`` next frames exist."""
    return [(k, s) for k, n in enumerate(num_frames) for s in range(min_start, n - length)]


def pretrain_forecast_head(policy: ForecastPolicy, states: Sequence[np.ndarray], psi: Sequence[np.ndarray],
                           mean: np.ndarray, std: np.ndarray, clip: float, context: int, min_start: int,
                           cfg: HeadPretrainConfig = HeadPretrainConfig(),
                           start_states: Sequence[np.ndarray | None] | None = None) -> list[dict]:
    """Fit ``policy``'s ctx LSTM, ν cell and Δ head (module docstring) in place; T and the buffers stay.

    states: per take the ground-truth states z (T_k, S); psi: per take ψ (T_k, D); mean/std/clip: the z-filter;
    start_states: per take (T_k, S) raw start states z, NaN rows where a frame has none (or None). Returns one
    row per step: ``step``, ``loss`` and ``hold_loss`` (the same batch's loss for Δ = 0)."""
    lengths = [len(z) for z in states]
    wins = window_starts(lengths, min_start, cfg.length)
    if not wins:
        raise ValueError(f"no take has {min_start + cfg.length + 1} frames: nothing to pretrain on")
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    xs = [normalize(z, mean, std, clip).astype(np.float32) for z in states]
    starts = None
    if start_states is not None:
        starts = [None if s is None else normalize(s, mean, std, clip).astype(np.float32) for s in start_states]
    params = list(policy.ctx.parameters()) + list(policy.cell.parameters()) + list(policy.head.parameters())
    opt = torch.optim.Adam(params, lr=cfg.lr)
    L, rows, cycle = cfg.length, [], cfg.gt_frames + cfg.self_frames
    policy.train()
    for step in range(1, cfg.steps + 1):
        pick = rng.integers(len(wins), size=cfg.batch)
        ctx = np.stack([context_window(psi[wins[i][0]], wins[i][1], context) for i in pick])
        seq = np.stack([xs[wins[i][0]][wins[i][1]:wins[i][1] + L + 1] for i in pick])  # (B, L + 1, S)
        x_in = seq[:, :-1].copy()
        if starts is not None and cfg.estimated_start > 0:
            for b, i in enumerate(pick):
                k, s = wins[i]
                if starts[k] is not None and np.isfinite(starts[k][s]).all() and rng.random() < cfg.estimated_start:
                    x_in[b, 0] = starts[k][s]
        x_t = torch.as_tensor(x_in)
        x_t = x_t + cfg.input_noise * torch.randn(x_t.shape, generator=gen)
        phi = policy.context(torch.as_tensor(ctx))
        if cfg.self_frames == 0:
            inputs = x_t
            h = unroll_cell(policy.cell, x_t)  # ν_1..ν_L: the cell over the window, fused
            delta = policy.head(torch.cat([h, phi[:, None].expand(-1, L, -1)], dim=-1))
        else:  # auto-conditioned: every cycle's last self_frames inputs are the previous forecast x_t + Δ_t
            hc, inp, deltas, inputs = policy.initial_state(cfg.batch), x_t[:, 0], [], []
            for t in range(L):
                if t > 0 and t % cycle >= cfg.gt_frames:
                    inp = (inp + deltas[-1]).detach().clamp(-clip, clip)
                else:
                    inp = x_t[:, t]
                hc = policy.cell(inp, hc)
                deltas.append(policy.head(torch.cat([hc[0], phi], dim=-1)))
                inputs.append(inp)
            delta, inputs = torch.stack(deltas, dim=1), torch.stack(inputs, dim=1)
        x_next = torch.as_tensor(seq[:, 1:])
        loss = head_regression_loss(delta, inputs, x_next)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        rows.append({"step": step, "loss": loss.item(), "hold_loss": (x_next - inputs).pow(2).mean().item()})
    policy.eval()
    return rows
