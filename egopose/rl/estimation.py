"""The estimation task (paper Sec. 3.1): π(a | z_t, φ_t) imitates the ground truth from the video alone.

What the policy sees of the video is a :class:`~egopose.sim.env.Guide` per take, computed by the state
regressor F (:mod:`egopose.models.regressor`): for the next frame, F's visual context φ_{t+1} ∈ R^128 (its
BiLSTM over ψ) and F's state estimate ẑ_{t+1} = MLP(φ_{t+1}) (a fixed function of φ). The action is a
correction added to ẑ_{t+1}'s joint angles — so a policy that outputs 0 makes the humanoid follow F's
pose under physics, and the tracking policy of issue 4 (which sees z_t and a next target z and corrects
a target pose) is a warm start for it.

Decision (CPU budget): the BiLSTM is F's, trained with F's MSE and frozen during PPO, where the paper
trains a second one inside the policy. During training the guides of the training takes come from
cross-fitted regressors (each take piece predicted by an F that did not see it), so the policy meets
the same quality of estimate it gets on new video.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from egopose.errors import InputError
from egopose.rl.checkpoint import (NORMALIZER_FILE, POLICY_FILE, VALUE_FILE, checkpoint_dir, read_normalizer,
                                   read_state_dicts)
from egopose.rl.guides import stacked_guide_obs
from egopose.sim.env import EnvConfig, Guide
from egopose.sim.features import StateLayout

#: Estimation-policy environment: z_t + the guide (ẑ_{t+1}, φ_{t+1}); PD targets = ẑ_{t+1} joints + action.
ESTIMATION_ENV = EnvConfig(obs_reference=False, residual_action=True)


def guide_from_estimate(z_hat: np.ndarray, phi: np.ndarray, layout: StateLayout) -> Guide:
    """Guide of one take from F's output: obs = [ẑ (T, S), φ (T, C)], base = ẑ's hinge angles (T, H)."""
    return Guide(obs=np.concatenate([z_hat, phi], axis=1), base=z_hat[:, layout.hinge_pos].copy(), state=z_hat.copy())


def warm_start(trainer, source: str | Path) -> None:
    """Initialise a trainer's policy, value and z-filter from a run whose observation is a prefix of ours.

    Weights of the extra inputs start at zero, and so do the rows of extra outputs (a tracker warm-started
    into residual force control: the root wrench's 6 action numbers start at a zero mean), so the warm-started
    networks compute exactly what the source computed; the z-filter of the extra inputs starts from their statistics in the guide file, and the
    filter's count is capped so that it keeps adapting to the new task — unless ``trainer.cfg.keep_normalizer``:
    then the source's count stays, and the filter, hence what the warm-started policy computes from a raw
    observation, barely moves (a filter re-adapting under a policy that has not learned the new inputs' scale
    changes its behaviour without a gradient step: docs/estimation.md, "Tenth session")."""
    ck = checkpoint_dir(source)
    for net, src, what in zip((trainer.policy, trainer.value), read_state_dicts(ck), ("policy", "value")):
        sd = net.state_dict()
        for k, v in src.items():
            if k not in sd or k == "log_std":  # σ is the new run's choice (PPOConfig.action_std)
                continue
            if sd[k].shape == v.shape:
                sd[k] = v.clone()
            elif v.ndim == 2 and sd[k].shape[0] == v.shape[0] and sd[k].shape[1] > v.shape[1]:
                w = torch.zeros_like(sd[k])   # more inputs: the extra inputs' weights start at zero
                w[:, :v.shape[1]] = v
                sd[k] = w
            elif v.ndim in (1, 2) and sd[k].shape[0] > v.shape[0] and sd[k].shape[1:] == v.shape[1:]:
                w = torch.zeros_like(sd[k])   # more outputs (the residual wrench): they start at zero
                w[:v.shape[0]] = v
                sd[k] = w
            else:
                raise InputError(ck / (POLICY_FILE if what == "policy" else VALUE_FILE),
                                 f"cannot warm-start: {k} has shape {tuple(v.shape)}, this run's {what} needs "
                                 f"{tuple(sd[k].shape)}")
        net.load_state_dict(sd)
    norm = read_normalizer(ck)
    n0 = norm["mean"].size
    if n0 > trainer.norm.mean.size:
        raise InputError(ck / NORMALIZER_FILE, f"cannot warm-start: a z-filter of {n0} inputs, this run's policy "
                         f"reads {trainer.norm.mean.size}")
    trainer.norm.mean[:n0] = norm["mean"]
    trainer.norm.var[:n0] = norm["var"]
    if trainer.cfg.guides is not None and trainer.norm.mean.size > n0:
        obs = stacked_guide_obs(trainer.cfg.guides)
        k = trainer.norm.mean.size - n0
        trainer.norm.mean[n0:] = obs[:, -k:].mean(0)
        trainer.norm.var[n0:] = np.maximum(obs[:, -k:].var(0), 1e-6)
    count = float(norm["count"].ravel()[0])
    trainer.norm.count = count if getattr(trainer.cfg, "keep_normalizer", False) else float(min(count, 2e5))
    trainer.warm_started_from = str(ck)
