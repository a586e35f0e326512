"""The policy checkpoint: the one owner of its format — save, load, and the normalised inference policy.

A checkpoint folder (``RUN/checkpoint/`` of a PPO run, replaced atomically; ``MODEL/policy/`` of an exported
model holds the inference files only)::

    policy.safetensors      GaussianPolicy state dict (net.<k>.weight, net.<k>.bias, log_std), float32
    value.safetensors       ValueNet state dict, float32
    optim.safetensors       Adam moments of the policy's ("pi.") and the value's ("v.") optimiser (runs only)
    normalizer.safetensors  z-filter: mean (S,), var (S,), count (1,), float64
    state.json              iteration, samples, RNG states of the learner and every worker
    config.json             the run's :class:`~egopose.rl.trainer.PPOTrainConfig`

Training (:mod:`egopose.rl.trainer`), the warm start (:mod:`egopose.rl.estimation`), inference
(:mod:`egopose.infer.estimate`), evaluation and ``scripts/`` all read it through this module; the
observation a policy sees is normalised by :meth:`~egopose.rl.rollout.Params.normalize` only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from egopose.errors import InputError
from egopose.io import atomic_dir, write_json
from egopose.rl.normalizer import DEFAULT_CLIP, RunningNorm, std_from_var
from egopose.rl.rollout import Params, mlp_forward

CHECKPOINT_SUBDIR = "checkpoint"
POLICY_FILE = "policy.safetensors"
VALUE_FILE = "value.safetensors"
OPTIM_FILE = "optim.safetensors"
NORMALIZER_FILE = "normalizer.safetensors"
STATE_FILE = "state.json"
CONFIG_FILE = "config.json"
#: what inference needs of a checkpoint (``scripts/export_model.py`` copies these)
INFERENCE_FILES = (POLICY_FILE, VALUE_FILE, NORMALIZER_FILE, CONFIG_FILE, STATE_FILE)
_REQUIRED = (POLICY_FILE, VALUE_FILE, NORMALIZER_FILE)


def checkpoint_dir(folder: str | Path) -> Path:
    """The checkpoint inside ``folder``: ``folder/checkpoint`` of a training run, else ``folder`` itself."""
    d = Path(folder)
    return d / CHECKPOINT_SUBDIR if (d / CHECKPOINT_SUBDIR).is_dir() else d


def _require(ck: Path) -> Path:
    for f in _REQUIRED:
        if not (ck / f).exists():
            raise InputError(ck / f, "missing: not a trained policy folder")
    return ck


# ---- optimiser moments -------------------------------------------------------------------------------
def _optim_tensors(opt: torch.optim.Optimizer, prefix: str) -> dict[str, torch.Tensor]:
    out = {}
    for i, st in opt.state_dict()["state"].items():
        for k, v in st.items():
            out[f"{prefix}.{i}.{k}"] = v.detach().clone().reshape(-1) if torch.is_tensor(v) else torch.tensor([v])
    return out


def _load_optim(opt: torch.optim.Optimizer, prefix: str, tensors: dict[str, torch.Tensor]) -> None:
    sd = opt.state_dict()
    params = [p for g in opt.param_groups for p in g["params"]]
    state = {}
    for i, p in enumerate(params):
        key = f"{prefix}.{i}."
        if key + "exp_avg" not in tensors:
            continue
        state[i] = {"step": tensors[key + "step"].reshape(()).clone(),
                    "exp_avg": tensors[key + "exp_avg"].reshape(p.shape).clone(),
                    "exp_avg_sq": tensors[key + "exp_avg_sq"].reshape(p.shape).clone()}
    sd["state"] = state
    opt.load_state_dict(sd)


# ---- training runs -----------------------------------------------------------------------------------
def save_checkpoint(folder: str | Path, policy: torch.nn.Module, value: torch.nn.Module,
                    optimizers: dict[str, torch.optim.Optimizer], norm: RunningNorm, state: dict,
                    config: dict) -> Path:
    """Write ``folder/checkpoint/`` atomically (the whole folder replaced at once). ``optimizers``: prefix
    (``"pi"``, ``"v"``) -> optimiser. Returns the checkpoint folder."""
    from safetensors.numpy import save_file as np_save
    from safetensors.torch import save_file

    ck = Path(folder) / CHECKPOINT_SUBDIR
    with atomic_dir(ck) as tmp:
        save_file({k: v.contiguous() for k, v in policy.state_dict().items()}, str(tmp / POLICY_FILE))
        save_file({k: v.contiguous() for k, v in value.state_dict().items()}, str(tmp / VALUE_FILE))
        optim = {}
        for prefix, opt in optimizers.items():
            optim.update(_optim_tensors(opt, prefix))
        save_file(optim, str(tmp / OPTIM_FILE))
        np_save({k: np.asarray(v, dtype=np.float64) for k, v in norm.state().items()}, str(tmp / NORMALIZER_FILE))
        write_json(tmp / STATE_FILE, state)
        write_json(tmp / CONFIG_FILE, config)
    return ck


def load_checkpoint(folder: str | Path, policy: torch.nn.Module, value: torch.nn.Module,
                    optimizers: dict[str, torch.optim.Optimizer], norm: RunningNorm) -> dict:
    """Load a run's checkpoint (written by :func:`save_checkpoint`) into the given networks, optimisers and
    z-filter, in place; returns its ``state.json``."""
    from safetensors.torch import load_file

    ck = _require(checkpoint_dir(folder))
    policy.load_state_dict(load_file(str(ck / POLICY_FILE)))
    value.load_state_dict(load_file(str(ck / VALUE_FILE)))
    opt = load_file(str(ck / OPTIM_FILE))
    for prefix, o in optimizers.items():
        _load_optim(o, prefix, opt)
    norm.load(read_normalizer(ck))
    return read_state(ck)


def read_state_dicts(folder: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The policy's and the value's state dicts (torch tensors) of a checkpoint or model folder."""
    from safetensors.torch import load_file

    ck = _require(checkpoint_dir(folder))
    return load_file(str(ck / POLICY_FILE)), load_file(str(ck / VALUE_FILE))


def read_normalizer(folder: str | Path) -> dict[str, np.ndarray]:
    """The z-filter statistics ``mean``, ``var``, ``count`` of a checkpoint or model folder."""
    from safetensors.numpy import load_file

    return load_file(str(checkpoint_dir(folder) / NORMALIZER_FILE))


def read_state(folder: str | Path) -> dict:
    """``state.json`` (iteration, samples, RNG states); ``{}`` when the folder has none."""
    f = checkpoint_dir(folder) / STATE_FILE
    return json.loads(f.read_text()) if f.exists() else {}


def read_config(folder: str | Path) -> dict:
    """``config.json`` (the run's training config as a dict); ``{}`` when the folder has none."""
    f = checkpoint_dir(folder) / CONFIG_FILE
    return json.loads(f.read_text()) if f.exists() else {}


# ---- inference ----------------------------------------------------------------------------------------
def mlp_layers(weights: dict[str, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(W, b)`` per linear layer of an :func:`~egopose.rl.networks.mlp` state dict (``net.0``, ``net.2``, ...),
    as float64 arrays for :func:`~egopose.rl.rollout.mlp_forward`."""
    out, k = [], 0
    while f"net.{k}.weight" in weights:
        out.append((np.asarray(weights[f"net.{k}.weight"]).astype(np.float64),
                    np.asarray(weights[f"net.{k}.bias"]).astype(np.float64)))
        k += 2
    return out


def params_from(policy_weights: dict, value_weights: dict, mean: np.ndarray, var: np.ndarray,
                clip: float = DEFAULT_CLIP, deterministic: bool = False) -> Params:
    """:class:`~egopose.rl.rollout.Params` (NumPy weights + z-filter) from state dicts (tensors or arrays)
    and the z-filter's mean and variance."""
    as_np = {k: (v.detach().numpy() if torch.is_tensor(v) else np.asarray(v)) for k, v in policy_weights.items()}
    v_np = {k: (v.detach().numpy() if torch.is_tensor(v) else np.asarray(v)) for k, v in value_weights.items()}
    return Params(policy=mlp_layers(as_np), value=mlp_layers(v_np), log_std=as_np["log_std"].astype(np.float64),
                  obs_mean=np.asarray(mean, np.float64).copy(), obs_std=std_from_var(np.asarray(var, np.float64)),
                  clip=clip, deterministic=deterministic)


@dataclass
class InferencePolicy:
    """A trained policy ready to act: NumPy weights and the z-filter of a checkpoint (:func:`load_policy`).

    ``act(obs)``: the policy's mean action, obs (N, S) -> (N, A); ``value(obs)``: V(s), (N, S) -> (N,). Both
    normalise ``obs`` with the checkpoint's z-filter first."""

    params: Params
    path: Path
    config: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)

    @property
    def obs_dim(self) -> int:
        """S: the size of the observation the policy reads."""
        return int(self.params.obs_mean.size)

    @property
    def act_dim(self) -> int:
        """A: the size of its action (one entry per hinge)."""
        return int(self.params.log_std.size)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The policy's mean action (no exploration noise). obs (N, S) -> (N, A)"""
        return mlp_forward(self.params.policy, self.params.normalize(obs))

    def value(self, obs: np.ndarray) -> np.ndarray:
        """V(s) of each observation. obs (N, S) -> (N,)"""
        return mlp_forward(self.params.value, self.params.normalize(obs))[:, 0]


def load_policy(folder: str | Path) -> InferencePolicy:
    """The inference policy of a PPO run (``RUN/checkpoint``) or of a model's ``policy/`` folder."""
    from safetensors.numpy import load_file

    ck = _require(checkpoint_dir(folder))
    norm = read_normalizer(ck)
    params = params_from(load_file(str(ck / POLICY_FILE)), load_file(str(ck / VALUE_FILE)), norm["mean"],
                         norm["var"], deterministic=True)
    return InferencePolicy(params, ck, read_config(ck), read_state(ck))
