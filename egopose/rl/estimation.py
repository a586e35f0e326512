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

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import load_file as np_load

from egopose.io import atomic_path
from egopose.sim.env import EnvConfig, Guide
from egopose.sim.features import StateLayout

#: Estimation-policy environment: z_t + the guide (ẑ_{t+1}, φ_{t+1}); PD targets = ẑ_{t+1} joints + action.
ESTIMATION_ENV = EnvConfig(obs_reference=False, residual_action=True)


def guide_from_estimate(z_hat: np.ndarray, phi: np.ndarray, layout: StateLayout) -> Guide:
    """Guide of one take from F's output: obs = [ẑ (T, S), φ (T, C)], base = ẑ's hinge angles (T, H)."""
    return Guide(obs=np.concatenate([z_hat, phi], axis=1), base=z_hat[:, layout.hinge_pos].copy(), state=z_hat.copy())


def save_guides(path: str | Path, guides: dict[str, Guide]) -> Path:
    path = Path(path)
    arrays = {}
    for name, g in guides.items():
        arrays[f"obs/{name}"] = np.asarray(g.obs, np.float32)
        arrays[f"base/{name}"] = np.asarray(g.base, np.float32)
        if g.state is not None:
            arrays[f"state/{name}"] = np.asarray(g.state, np.float32)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    return path


def load_guides(path: str | Path, names: list[str]) -> list[Guide]:
    with np.load(path) as z:
        missing = [n for n in names if f"obs/{n}" not in z]
        if missing:
            raise KeyError(f"{path}: no guides for {', '.join(missing)}")
        return [Guide(z[f"obs/{n}"].astype(float), z[f"base/{n}"].astype(float),
                      z[f"state/{n}"].astype(float) if f"state/{n}" in z else None) for n in names]


def guide_dim(path: str | Path) -> int:
    with np.load(path) as z:
        key = next(k for k in z.files if k.startswith("obs/"))
        return int(z[key].shape[1])


def _checkpoint_dir(d: str | Path) -> Path:
    d = Path(d)
    return d / "checkpoint" if (d / "checkpoint").is_dir() else d


def warm_start(trainer, source: str | Path) -> None:
    """Initialise a trainer's policy, value and z-filter from a run whose observation is a prefix of ours.

    Weights of the extra inputs start at zero (so the warm-started networks compute exactly what the source
    computed); the z-filter of the extra inputs starts from their statistics in the guide file, and the
    filter's count is capped so that it keeps adapting to the new task."""
    ck = _checkpoint_dir(source)
    from safetensors.torch import load_file

    for net, fname in ((trainer.policy, "policy.safetensors"), (trainer.value, "value.safetensors")):
        src = load_file(str(ck / fname))
        sd = net.state_dict()
        for k, v in src.items():
            if k not in sd or k == "log_std":  # σ is the new run's choice (PPOConfig.action_std)
                continue
            if sd[k].shape == v.shape:
                sd[k] = v.clone()
            elif v.ndim == 2 and sd[k].shape[0] == v.shape[0] and sd[k].shape[1] > v.shape[1]:
                w = torch.zeros_like(sd[k])
                w[:, :v.shape[1]] = v
                sd[k] = w
            else:
                raise ValueError(f"{ck / fname}: {k} has shape {tuple(v.shape)}, cannot start {tuple(sd[k].shape)}")
        net.load_state_dict(sd)
    norm = np_load(str(ck / "normalizer.safetensors"))
    n0 = norm["mean"].size
    trainer.norm.mean[:n0] = norm["mean"]
    trainer.norm.var[:n0] = norm["var"]
    if trainer.cfg.guides is not None and trainer.norm.mean.size > n0:
        with np.load(trainer.cfg.guides) as z:
            obs = np.concatenate([z[k] for k in z.files if k.startswith("obs/")]).astype(float)
        k = trainer.norm.mean.size - n0
        trainer.norm.mean[n0:] = obs[:, -k:].mean(0)
        trainer.norm.var[n0:] = np.maximum(obs[:, -k:].var(0), 1e-6)
    trainer.norm.count = float(min(float(norm["count"].ravel()[0]), 2e5))
    trainer.warm_started_from = str(ck)


def read_config(d: str | Path) -> dict:
    return json.loads((_checkpoint_dir(d) / "config.json").read_text())
