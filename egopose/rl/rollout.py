"""Rollout workers: each owns a batch of environments and runs the policy in NumPy (no torch needed),
so that a worker costs little more than its physics. The same class runs in-process, in a local
process, or as a Ray actor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egopose.errors import InputError
from egopose.rl.normalizer import DEFAULT_CLIP, moments, normalize
from egopose.rl.ppo import gae


#: One thread per numeric library in a rollout worker process (set by ``pool.py``). A worker's matrices are
#: (16, ~360): too small to split, and with as many workers as cores the libraries' spinning helper threads
#: fight over the cores (docs/sim.md "Threads in the rollout workers": 2 workers on 2 cores, ~600 samples/s
#: with the libraries' defaults, ~1,450 with one thread each).
WORKER_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker needs to build its environments (picklable, sent to processes/Ray)."""

    dataset: str
    takes: tuple[str, ...]
    env_cfg: object                 # egopose.sim.env.EnvConfig
    num_envs: int = 16
    humanoid: str | None = None     # MJCF path (default humanoid if None)
    guides: str | None = None       # .npz of per-take video guides (egopose.rl.guides.save_guides)
    take_weights: tuple[float, ...] | None = None   # per-take sampling factors (sim.env.take_probabilities)
    transitions: bool = False       # also send each step's discriminator input and GAE inputs (GAIL)


def mlp_forward(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """ReLU MLP in NumPy: weights as (W (out, in), b (out,)) per layer, ReLU between layers."""
    for k, (w, b) in enumerate(layers):
        x = x @ w.T + b
        if k < len(layers) - 1:
            np.maximum(x, 0.0, out=x)
    return x


@dataclass
class Params:
    """Policy/value weights and normaliser statistics for one collection round (built by
    :func:`egopose.rl.checkpoint.params_from`)."""

    policy: list[tuple[np.ndarray, np.ndarray]]
    value: list[tuple[np.ndarray, np.ndarray]]
    log_std: np.ndarray
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip: float = DEFAULT_CLIP
    deterministic: bool = False

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The policy's and value's input: obs (N, S) through the z-filter
        (:func:`~egopose.rl.normalizer.normalize`). Shape: (N, S)"""
        return normalize(obs, self.obs_mean, self.obs_std, self.clip)


class RolloutWorker:
    def __init__(self, spec: WorkerSpec, seed: int):
        from egopose.data.dataset import Dataset
        from egopose.humanoid.model import Humanoid
        from egopose.sim.env import ImitationBatch
        from egopose.sim.reference import load_references

        h = Humanoid.load(spec.humanoid)
        refs = load_references(Dataset(spec.dataset), list(spec.takes), h)
        guides = None
        if spec.guides is not None:
            from egopose.rl.guides import load_guides

            guides = load_guides(spec.guides, list(spec.takes))
            for n, g, r in zip(spec.takes, guides, refs):
                if len(g.obs) != r.num_frames:
                    raise InputError(spec.guides, f"the guides of take {n} have {len(g.obs)} frames, the take "
                                     f"{r.num_frames} (guides of another dataset?)")
        self.env = ImitationBatch(h, refs, spec.num_envs, spec.env_cfg, seed=seed, guides=guides,
                                  take_weights=None if spec.take_weights is None else np.array(spec.take_weights))
        self.rng = np.random.default_rng(seed + 7919)
        self.spec = spec

    @staticmethod
    def thread_settings() -> dict:
        """The thread settings this worker's process runs with: the numeric libraries' environment
        variables and, when torch is loaded, its intra-op thread count (a pool sets them: ``pool.py``)."""
        import os
        import sys

        out = {k: os.environ.get(k) for k in WORKER_THREAD_ENV}
        out["torch_threads"] = sys.modules["torch"].get_num_threads() if "torch" in sys.modules else None
        return out

    def get_rng_state(self) -> dict:
        return {"env": self.env.rng.bit_generator.state, "act": self.rng.bit_generator.state}

    def set_rng_state(self, s: dict) -> None:
        self.env.rng.bit_generator.state = s["env"]
        self.rng.bit_generator.state = s["act"]

    def collect(self, p: Params, num_steps: int, gamma: float, lam: float) -> dict:
        """Run fresh episodes for ``num_steps`` samples (rounded up to whole env steps); GAE per env.

        The batch: ``obs`` (N, S) normalised float32, ``act`` (N, A) float32, ``logp``, ``adv``, ``ret``,
        ``rew`` (N,), ``has_next`` (N,) bool, N = T × ``num_envs`` rows ordered step-major (row t·n + i: env i
        at step t); ``obs_moments``: (mean (S,), var (S,), count) of the raw observations for the z-filter
        (:meth:`~egopose.rl.normalizer.RunningNorm.merge`); ``terms``, ``ep_len``, ``ep_ret``, ``falls``,
        ``samples``. The raw observations and the next observations are not sent (:func:`next_observations`
        rebuilds the latter): they would triple what a worker pickles to the learner. With
        ``WorkerSpec.transitions`` (GAIL, :mod:`egopose.rl.gail`) also ``gail_x`` (N, S + G) float32, the state after
        each step ⊕ the guide part of the observation before it, and GAE's inputs ``val``, ``next_val``, ``term``,
        ``end`` (N,), so that the learner can recompute the advantages with its own reward
        (:func:`recompute_advantages`)."""
        env = self.env
        n = env.n
        T = -(-num_steps // n)
        obs = env.reset()
        std = np.exp(p.log_std)
        buf = {k: [] for k in ("obs_raw", "obs", "act", "logp", "val", "rew", "term", "end", "next_val", "gail_x")}
        state_dim = env.layout.size
        terms = {}
        ep_len, ep_ret, falls = [], [], 0
        ret_acc = np.zeros(n)
        for t in range(T):
            x = p.normalize(obs)
            mean = mlp_forward(p.policy, x)
            noise = np.zeros_like(mean) if p.deterministic else self.rng.standard_normal(mean.shape)
            act = mean + std * noise
            logp = (-0.5 * noise ** 2 - p.log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
            val = mlp_forward(p.value, x)[:, 0]
            nobs, rew, term, trunc, info = env.step(act)
            end = term | trunc
            true_end = end.copy()
            if t == T - 1:
                trunc = trunc | ~end  # the iteration cuts every running episode: bootstrap them
                end = np.ones(n, dtype=bool)
            # V of the next state: where no episode ended, that is the next step's V(s_t+1) of the same
            # observations (filled in below, the same numbers: same rows, same batch shape); else computed here
            next_val = None
            if end.any():
                final = np.nan_to_num(np.where(end[:, None], info["final_obs"], nobs))
                next_val = mlp_forward(p.value, p.normalize(final))[:, 0]
            if self.spec.transitions:  # z_{t+1} (before any reset: the final observation) ⊕ guide_{t+1}
                after = np.nan_to_num(info["final_obs"][:, :state_dim])
                buf["gail_x"].append(np.concatenate([after, obs[:, state_dim:]], axis=1).astype(np.float32))
            for k, v in (("obs_raw", obs), ("obs", x), ("act", act), ("logp", logp), ("val", val), ("rew", rew),
                         ("term", term), ("end", end), ("next_val", next_val)):
                buf[k].append(v)
            for k, v in info["terms"].items():
                terms.setdefault(k, []).append(v)
            ret_acc += rew
            for i in np.flatnonzero(true_end):  # completed episodes only (not the ones the iteration cuts)
                ep_len.append(int(info["done_len"][i]))
                ep_ret.append(float(ret_acc[i]))
                ret_acc[i] = 0.0
            falls += int(term.sum())
            obs = nobs
        for t, v in enumerate(buf["next_val"]):
            if v is None:  # no episode ended at step t (< T - 1): s_t+1 is step t + 1's observation
                buf["next_val"][t] = buf["val"][t + 1]
        arr = {k: np.stack(v) for k, v in buf.items() if v}  # (T, n, ...)
        adv, ret = gae(arr["rew"], arr["val"], arr["next_val"], arr["term"], arr["end"], gamma, lam)
        flat = lambda a: a.reshape(T * n, *a.shape[2:])  # noqa: E731
        extra = {}
        if self.spec.transitions:
            extra = {"gail_x": flat(arr["gail_x"]), **{k: flat(arr[k]) for k in ("val", "next_val", "term", "end")}}
        return {
            **extra,
            "obs": flat(arr["obs"]).astype(np.float32), "act": flat(arr["act"]).astype(np.float32),
            "logp": flat(arr["logp"]), "adv": flat(adv), "ret": flat(ret), "rew": flat(arr["rew"]),
            "has_next": ~flat(arr["end"]), "num_envs": n, "obs_moments": moments(flat(arr["obs_raw"])),
            "terms": {k: float(np.mean(v)) for k, v in terms.items()},
            "ep_len": ep_len, "ep_ret": ep_ret, "falls": falls, "samples": T * n,
        }


def next_observations(batch: dict) -> np.ndarray:
    """The same episode's next observation of every row of a :meth:`RolloutWorker.collect` batch (the
    policy-smoothness term): row t·n + i is followed by row (t+1)·n + i; the last step's rows, which have no
    next step in the batch, are zeros (unused: ``has_next`` is false there). Shape: like ``batch["obs"]``"""
    obs, n = batch["obs"], batch["num_envs"]
    return np.concatenate([obs[n:], np.zeros((min(n, len(obs)), *obs.shape[1:]), obs.dtype)])


def recompute_advantages(batch: dict, rewards: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE of a :meth:`RolloutWorker.collect` batch sent with ``transitions``, with other per-step ``rewards``
    (N,) in place of the env's: the same values, bootstraps and episode ends. -> (adv (N,), ret (N,))"""
    n = batch["num_envs"]
    shape = (-1, n)
    adv, ret = gae(rewards.reshape(shape), batch["val"].reshape(shape), batch["next_val"].reshape(shape),
                   batch["term"].reshape(shape), batch["end"].reshape(shape), gamma, lam)
    return adv.reshape(-1), ret.reshape(-1)
