"""Gymnasium API for one imitation environment: ``gymnasium.make("egopose/Imitation-v0", dataset=DIR)``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from egopose.sim.env import EnvConfig, ImitationBatch

ENV_ID = "egopose/Imitation-v0"


class ImitationEnv(gym.Env):
    """One humanoid imitating the takes of a dataset (see :class:`~egopose.sim.env.ImitationBatch`).

    ``info`` carries every reward term by name (``info["terms"]``).
    """

    metadata = {"render_modes": []}

    def __init__(self, dataset: str | None = None, takes: list[str] | None = None, config: EnvConfig | None = None,
                 humanoid: str | None = None):
        from egopose.data.dataset import Dataset
        from egopose.humanoid.model import Humanoid
        from egopose.sim.reference import load_references

        if dataset is None:
            from egopose.data.build import build_embedded, default_dataset_dir

            d = default_dataset_dir()
            ds = Dataset(d) if (d / "manifest.json").exists() else build_embedded(d, progress=False)
        else:
            ds = Dataset(dataset)
        h = Humanoid.load(humanoid)
        refs = load_references(ds, takes or ds.take_names, h)
        self.cfg = config or EnvConfig()
        self.batch = ImitationBatch(h, refs, 1, self.cfg)
        high = np.full(self.batch.obs_dim, np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        lim = np.full(self.batch.action_dim, np.pi, dtype=np.float32)
        self.action_space = gym.spaces.Box(-lim, lim, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.batch.rng = np.random.default_rng(seed)
        opts = options or {}
        self.batch.reset_env(0, take=opts.get("take"), start=opts.get("start"))
        return self.batch.observe()[0].astype(np.float32), {}

    def step(self, action):
        b = self.batch
        b.simulate(b.pd_targets(np.asarray(action, dtype=float)[None]))
        terms = b.reward_terms()
        from egopose.sim import rewards as R

        reward = R.total_reward(terms, self.cfg.weights)
        if self.cfg.decay:
            reward = reward * R.decay_factor(b.t - 1, self.cfg.horizon)
        terminated = bool(b.fallen()[0] or not np.isfinite(b.qpos).all())
        truncated = bool(b.t[0] >= b.limit[0]) and not terminated
        obs = np.nan_to_num(b.observe()[0]).astype(np.float32)
        return obs, float(reward[0]), terminated, truncated, {"terms": {k: float(v[0]) for k, v in terms.items()}}


def register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="egopose.sim.gym_env:ImitationEnv")


register()
