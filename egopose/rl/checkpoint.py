"""The policy checkpoint: the one owner of its format — save, load, recover, and the normalised inference policy.

A checkpoint folder (``RUN/checkpoint/`` of a PPO run, replaced atomically; ``MODEL/policy/`` of an exported
model holds the inference files only)::

    policy.safetensors      GaussianPolicy state dict (net.<k>.weight, net.<k>.bias, log_std), float32
    value.safetensors       ValueNet state dict, float32
    optim.safetensors       Adam moments of the policy's ("pi.") and the value's ("v.") optimiser (runs only)
    normalizer.safetensors  z-filter: mean (S,), var (S,), count (1,), float64
    train_log.csv           the run's log up to this checkpoint's iteration (runs only)
    pending.safetensors     overlapped runs only: the :class:`~egopose.rl.rollout.Params` (float64) of the
                            collection that was in flight, which a resume starts again
    config.json             the run's :class:`~egopose.rl.trainer.PPOTrainConfig`
    state.json              iteration, samples, RNG states of the learner and every worker, the sha256 of
                            each safetensors file; written last, so a folder with it is complete

Every read is validated (:mod:`egopose.io`): a truncated or damaged file, wrong keys or values, or weights that
do not fit the network are an :class:`~egopose.errors.InputError` naming the file.

A save is one transaction with the run's log: the log row of an iteration lives in its checkpoint, and the
run's ``train_log.csv`` is regenerated from it. A save killed at any point leaves either the old checkpoint,
or the old one as ``.checkpoint.old`` and the new one as a finished ``.checkpoint.*.tmp``, or a partial
``.checkpoint.*.tmp`` (no ``state.json``); :func:`recover_checkpoint` puts the newest complete one in place
and removes the rest.

Training (:mod:`egopose.rl.trainer`), the warm start (:mod:`egopose.rl.estimation`), inference
(:mod:`egopose.infer.estimate`), evaluation and ``scripts/`` all read it through this module; the
observation a policy sees is normalised by :meth:`~egopose.rl.rollout.Params.normalize` only.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from egopose.errors import InputError
from egopose.io import (atomic_dir, read_bytes, read_json, read_tensors, reading, sha256_hex, write_bytes, write_json,
                        write_text)
from egopose.rl.normalizer import DEFAULT_CLIP, RunningNorm, std_from_var
from egopose.rl.rollout import Params, mlp_forward
from egopose.sim.env import EnvConfig

CHECKPOINT_SUBDIR = "checkpoint"
POLICY_FILE = "policy.safetensors"
VALUE_FILE = "value.safetensors"
OPTIM_FILE = "optim.safetensors"
NORMALIZER_FILE = "normalizer.safetensors"
LOG_FILE = "train_log.csv"
STATE_FILE = "state.json"
PENDING_FILE = "pending.safetensors"
CONFIG_FILE = "config.json"
#: what inference needs of a checkpoint (``scripts/export_model.py`` copies these)
INFERENCE_FILES = (POLICY_FILE, VALUE_FILE, NORMALIZER_FILE, CONFIG_FILE, STATE_FILE)
_REQUIRED = (POLICY_FILE, VALUE_FILE, NORMALIZER_FILE)
#: what a run's checkpoint holds when it is complete (the log is optional: older runs have none)
_RUN_FILES = (POLICY_FILE, VALUE_FILE, OPTIM_FILE, NORMALIZER_FILE, CONFIG_FILE, STATE_FILE)
_ADAM_KEYS = ("step", "exp_avg", "exp_avg_sq")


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
    """Adam moments of every parameter, or of none (an optimiser saved before its first step); anything else is
    a ``ValueError`` saying which is missing or misfits."""
    sd = opt.state_dict()
    params = [p for g in opt.param_groups for p in g["params"]]
    state = {}
    if not any(k.startswith(prefix + ".") for k in tensors):
        params = []  # not stepped yet: no moments to restore
    for i, p in enumerate(params):
        key = f"{prefix}.{i}."
        missing = [k for k in _ADAM_KEYS if key + k not in tensors]
        if missing:
            raise ValueError(f"no {', '.join(key + k for k in missing)} (the optimiser has {len(params)} parameters)")
        for k, shape in (("exp_avg", p.shape), ("exp_avg_sq", p.shape), ("step", ())):
            if tensors[key + k].numel() != max(1, int(np.prod(shape))):
                raise ValueError(f"{key + k} has {tensors[key + k].numel()} values, the parameter {tuple(shape)}")
        state[i] = {"step": tensors[key + "step"].reshape(()).clone(),
                    "exp_avg": tensors[key + "exp_avg"].reshape(p.shape).clone(),
                    "exp_avg_sq": tensors[key + "exp_avg_sq"].reshape(p.shape).clone()}
    n = len(params)
    extra = sorted({k.split(".")[1] for k in tensors if k.startswith(prefix + ".")} - {str(i) for i in range(n)})
    if extra:
        raise ValueError(f"moments of {prefix}.{extra[0]}, but the optimiser has only {n} parameters")
    sd["state"] = state
    opt.load_state_dict(sd)


# ---- the contents of a checkpoint, validated -------------------------------------------------------------
def _check_int(st: dict, key: str) -> None:
    v = st[key]
    if not isinstance(v, int) or isinstance(v, bool) or v < 0:
        raise ValueError(f"{key} must be a non-negative integer, got {v!r}")


def _check_bit_generator(state, what: str) -> None:
    """``state`` must be a NumPy bit generator state (what ``Generator.bit_generator.state`` gives)."""
    if not isinstance(state, dict) or state.get("bit_generator") != "PCG64":
        raise ValueError(f"{what} is not a PCG64 generator state")
    np.random.PCG64().state = state  # raises on wrong keys or values


def read_state(folder: str | Path, training: bool = False) -> dict:
    """``state.json`` (iteration, samples, RNG states, checksums), validated; ``{}`` when the folder has none.
    ``training``: it must also hold everything an exact resume needs (the RNG states)."""
    f = checkpoint_dir(folder) / STATE_FILE
    if not f.exists():
        if training:
            raise InputError(f, "missing: not a complete training checkpoint")
        return {}
    st = read_json(f)
    with reading(f, "wrong keys or values"):
        for key in ("iteration", "samples"):
            if key in st or training:
                _check_int(st, key)
        sha = st.get("sha256", {})
        if not isinstance(sha, dict) or not all(isinstance(v, str) for v in sha.values()):
            raise ValueError("sha256 must map file names to hex digests")
        if training:
            _check_bit_generator(st["learner_rng"], "learner_rng")
            if not isinstance(st["worker_rng"], list):
                raise ValueError("worker_rng must be a list (one state per worker)")
            for i, w in enumerate(st["worker_rng"]):
                if not isinstance(w, dict):
                    raise ValueError(f"worker_rng[{i}] must be an object")
                for k in ("env", "act"):
                    _check_bit_generator(w[k], f"worker_rng[{i}].{k}")
            t = st["torch_rng"]
            if not isinstance(t, list) or not all(isinstance(x, int) and 0 <= x < 256 for x in t):
                raise ValueError("torch_rng must be a list of bytes (0..255)")
        lr = st.get("policy_lr", 1.0)
        if not isinstance(lr, (int, float)) or isinstance(lr, bool) or not np.isfinite(lr) or lr <= 0:
            raise ValueError(f"policy_lr must be a positive number, got {lr!r}")
    return st


def read_config(folder: str | Path) -> dict:
    """``config.json`` (the run's training config as a dict); ``{}`` when the folder has none. Its ``env``
    settings are checked (:func:`env_config`)."""
    f = checkpoint_dir(folder) / CONFIG_FILE
    if not f.exists():
        return {}
    cfg = read_json(f)
    env_config(cfg, f)
    return cfg


def env_config(config: dict, path: str | Path | None = None) -> EnvConfig:
    """The :class:`~egopose.sim.env.EnvConfig` a policy was trained with (defaults when ``config`` has none);
    wrong keys or values (``substeps: -3``) are an :class:`InputError` naming ``path``."""
    with reading(path, "wrong env settings"):
        env = config.get("env", {})
        if not isinstance(env, dict):
            raise ValueError(f"env must be an object, got {type(env).__name__}")
        return EnvConfig.from_dict(env)


def _sha(ck: Path) -> dict:
    return read_state(ck).get("sha256", {})


def _tensors(ck: Path, name: str, framework: str, sha: dict) -> dict:
    return read_tensors(ck / name, framework, sha.get(name))


def read_normalizer(folder: str | Path) -> dict[str, np.ndarray]:
    """The z-filter statistics ``mean``, ``var``, ``count`` of a checkpoint or model folder (checked: 1-D and of
    one size, var ≥ 0, count > 0)."""
    ck = checkpoint_dir(folder)
    f = ck / NORMALIZER_FILE
    t = _tensors(ck, NORMALIZER_FILE, "numpy", _sha(ck))
    with reading(f, "wrong keys or values"):
        mean, var, count = t["mean"], t["var"], t["count"]
        if mean.ndim != 1 or var.shape != mean.shape or count.size != 1:
            raise ValueError(f"mean {mean.shape}, var {var.shape}, count {count.shape}: expected (S,), (S,), (1,)")
        if (var < 0).any() or float(count.ravel()[0]) <= 0:
            raise ValueError("var must be >= 0 and count > 0")
    return t


def _check_mlp(weights: dict, in_dim: int, out_dim: int | None, path: Path) -> None:
    """The state dict of an :func:`~egopose.rl.networks.mlp` reading ``in_dim`` inputs: layers that chain, and
    ``out_dim`` outputs (``None``: a policy, whose ``log_std`` gives the number)."""
    with reading(path, "weights do not fit"):
        if "net.0.weight" not in weights:
            raise ValueError("no layers (net.0.weight is missing)")
        k, n = 0, in_dim
        while f"net.{k}.weight" in weights:
            w, b = weights[f"net.{k}.weight"], weights[f"net.{k}.bias"]
            if w.ndim != 2 or w.shape[1] != n or tuple(b.shape) != (w.shape[0],):
                raise ValueError(f"net.{k}.weight {tuple(w.shape)} and bias {tuple(b.shape)} do not follow "
                                 f"{n} inputs")
            n, k = w.shape[0], k + 2
        want = (n,) if out_dim is None else (out_dim,)
        got = tuple(weights["log_std"].shape) if out_dim is None else (n,)
        if got != want:
            raise ValueError(f"{'log_std ' + str(got) if out_dim is None else f'{n} outputs'}, expected {want}")


# ---- training runs -----------------------------------------------------------------------------------
def params_tensors(p: Params) -> dict[str, np.ndarray]:
    """The arrays of a :class:`~egopose.rl.rollout.Params` by name, float64 as they are (``policy.<k>.weight``,
    ``policy.<k>.bias``, ``value.<k>...`` per layer, ``log_std``, ``obs_mean``, ``obs_std``)."""
    out = {"log_std": p.log_std, "obs_mean": p.obs_mean, "obs_std": p.obs_std}
    for name, layers in (("policy", p.policy), ("value", p.value)):
        for k, (w, b) in enumerate(layers):
            out[f"{name}.{k}.weight"], out[f"{name}.{k}.bias"] = w, b
    return {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in out.items()}


def read_pending(folder: str | Path, clip: float = DEFAULT_CLIP) -> Params | None:
    """The parameters of the collection an overlapped run had in flight when it saved (``pending.safetensors``,
    :func:`params_tensors`' arrays), or ``None`` when the checkpoint has none. Damage is an :class:`InputError`."""
    ck = checkpoint_dir(folder)
    if not (ck / PENDING_FILE).exists():
        return None
    t = _tensors(ck, PENDING_FILE, "numpy", _sha(ck))
    with reading(ck / PENDING_FILE, "wrong keys or values"):
        layers = {}
        for name in ("policy", "value"):
            k, layers[name] = 0, []
            while f"{name}.{k}.weight" in t:
                w, b = t[f"{name}.{k}.weight"], t[f"{name}.{k}.bias"]
                prev = layers[name][-1][0].shape[0] if layers[name] else w.shape[-1]
                if w.ndim != 2 or b.shape != (w.shape[0],) or prev != w.shape[1]:
                    raise ValueError(f"{name}.{k} does not chain")
                layers[name].append((w, b))
                k += 1
            if not layers[name]:
                raise ValueError(f"no {name} layers")
        s = t["obs_mean"].shape
        if len(s) != 1 or t["obs_std"].shape != s or layers["policy"][0][0].shape[1] != s[0] or \
                t["log_std"].shape != (layers["policy"][-1][0].shape[0],):
            raise ValueError("obs_mean, obs_std and log_std do not fit the layers")
    return Params(policy=layers["policy"], value=layers["value"], log_std=t["log_std"], obs_mean=t["obs_mean"],
                  obs_std=t["obs_std"], clip=clip)


def save_checkpoint(folder: str | Path, policy: torch.nn.Module, value: torch.nn.Module,
                    optimizers: dict[str, torch.optim.Optimizer], norm: RunningNorm, state: dict,
                    config: dict, log: str | None = None, pending: Params | None = None,
                    extra: dict[str, torch.nn.Module] | None = None) -> Path:
    """Write ``folder/checkpoint/`` atomically (the whole folder replaced at once). ``optimizers``: prefix
    (``"pi"``, ``"v"``) -> optimiser; ``log``: the run's ``train_log.csv`` up to this iteration; ``pending``: the
    parameters of a collection in flight (an overlapped run); ``extra``: file name -> another network of the run
    (a GAIL discriminator: ``discriminator.safetensors``). The safetensors files' sha256 go into
    ``state.json``, which is written last. Returns the checkpoint folder."""
    from safetensors.numpy import save as np_save
    from safetensors.torch import save

    optim = {}
    for prefix, opt in optimizers.items():
        optim.update(_optim_tensors(opt, prefix))
    files = {POLICY_FILE: save({k: v.contiguous() for k, v in policy.state_dict().items()}),
             VALUE_FILE: save({k: v.contiguous() for k, v in value.state_dict().items()}),
             OPTIM_FILE: save(optim),
             NORMALIZER_FILE: np_save({k: np.asarray(v, dtype=np.float64) for k, v in norm.state().items()})}
    if pending is not None:
        files[PENDING_FILE] = np_save(params_tensors(pending))
    for name, net in (extra or {}).items():
        files[name] = save({k: v.contiguous() for k, v in net.state_dict().items()})
    state = {**state, "sha256": {name: sha256_hex(data) for name, data in files.items()}}
    ck = Path(folder) / CHECKPOINT_SUBDIR
    with atomic_dir(ck) as tmp:
        for name, data in files.items():
            write_bytes(tmp / name, data)
        if log is not None:
            write_text(tmp / LOG_FILE, log)
        write_json(tmp / CONFIG_FILE, config)
        write_json(tmp / STATE_FILE, state)
    return ck


def load_checkpoint(folder: str | Path, policy: torch.nn.Module, value: torch.nn.Module,
                    optimizers: dict[str, torch.optim.Optimizer], norm: RunningNorm,
                    extra: dict[str, torch.nn.Module] | None = None) -> dict:
    """Load a run's checkpoint (written by :func:`save_checkpoint`) into the given networks (``extra``: file name
    -> network, as saved), optimisers and z-filter, in place; returns its ``state.json``. Anything that does not
    fit (a missing extra file among it) is an :class:`InputError`."""
    ck = _require(checkpoint_dir(folder))
    st = read_state(ck, training=True)
    sha = st.get("sha256", {})
    for net, name in ((policy, POLICY_FILE), (value, VALUE_FILE), *((n, k) for k, n in (extra or {}).items())):
        t = _tensors(ck, name, "pt", sha)
        with reading(ck / name, "does not fit this run's network"):
            net.load_state_dict(t)
    opt = _tensors(ck, OPTIM_FILE, "pt", sha)
    with reading(ck / OPTIM_FILE, "does not fit this run's optimiser"):
        for prefix, o in optimizers.items():
            _load_optim(o, prefix, opt)
    nm = read_normalizer(ck)
    if nm["mean"].shape != norm.mean.shape:
        raise InputError(ck / NORMALIZER_FILE, f"z-filter of {nm['mean'].size} inputs, this run's policy reads "
                         f"{norm.mean.size}")
    norm.load(nm)
    return st


def read_log(folder: str | Path) -> str | None:
    """The run's log stored in a checkpoint (``train_log.csv`` text), or ``None`` when it has none."""
    f = checkpoint_dir(folder) / LOG_FILE
    if not f.exists():
        return None
    try:
        return read_bytes(f).decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f, "not a text file") from None


def recover_checkpoint(run: str | Path) -> Path | None:
    """The newest complete checkpoint of a run folder, put in place as ``RUN/checkpoint``; the leftovers of
    interrupted saves (``.checkpoint.old``, ``.checkpoint.*.tmp``) are removed. ``None`` when the run has no
    complete checkpoint. A ``RUN/checkpoint`` with files missing is an :class:`InputError` (a save never
    leaves one)."""
    run = Path(run)
    ck = run / CHECKPOINT_SUBDIR
    found = [d for d in (ck, run / f".{CHECKPOINT_SUBDIR}.old", *sorted(run.glob(f".{CHECKPOINT_SUBDIR}.*.tmp")))
             if d.is_dir()]
    best, best_it = None, -1
    for d in found:
        missing = [f for f in _RUN_FILES if not (d / f).is_file()]
        if missing:
            if d == ck:
                raise InputError(ck / missing[0], "missing: the checkpoint is damaged (a save never leaves it so); "
                                 "move the folder away to start the run over")
            continue  # a save killed before it finished
        it = read_state(d).get("iteration", 0)
        if it > best_it:  # ties keep the earlier: checkpoint/ before .checkpoint.old before a temporary folder
            best, best_it = d, it
    if best is not None and best != ck:
        if ck.exists():
            shutil.rmtree(ck)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(best, 0o777 & ~mask)
        os.replace(best, ck)
    for d in found:
        if d != ck and d.exists():
            shutil.rmtree(d)
    return ck if best is not None else None


def read_state_dicts(folder: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The policy's and the value's state dicts (torch tensors) of a checkpoint or model folder."""
    ck = _require(checkpoint_dir(folder))
    sha = _sha(ck)
    return _tensors(ck, POLICY_FILE, "pt", sha), _tensors(ck, VALUE_FILE, "pt", sha)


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
    normalise ``obs`` with the checkpoint's z-filter first. ``env``: the environment settings it was trained
    with (physics substeps, fall margin), from its ``config.json``."""

    params: Params
    path: Path
    config: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)
    env: EnvConfig = field(default_factory=EnvConfig)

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
    """The inference policy of a PPO run (``RUN/checkpoint``) or of a model's ``policy/`` folder, validated:
    damaged files, weights that do not chain or do not fit the z-filter, and wrong config values are an
    :class:`InputError` naming the file."""
    ck = _require(checkpoint_dir(folder))
    state, config = read_state(ck), read_config(ck)
    sha = state.get("sha256", {})
    norm = read_normalizer(ck)
    pol, val = _tensors(ck, POLICY_FILE, "numpy", sha), _tensors(ck, VALUE_FILE, "numpy", sha)
    _check_mlp(pol, norm["mean"].size, None, ck / POLICY_FILE)
    _check_mlp(val, norm["mean"].size, 1, ck / VALUE_FILE)
    params = params_from(pol, val, norm["mean"], norm["var"], deterministic=True)
    return InferencePolicy(params, ck, config, state, env_config(config, ck / CONFIG_FILE))
