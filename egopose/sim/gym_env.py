"""Gymnasium API for one humanoid imitating reference motion (the tracking task; with per-take guides, the
estimation task's env, which :class:`egopose.models.estimation_env.EstimationEnv` builds).

``import egopose`` registers the ids (entry-point strings, so nothing here is imported before
``gymnasium.make``); docs/gymnasium.md shows their use::

    gymnasium.make("egopose/Imitation-v0", dataset=DIR, takes=[...], render_mode="rgb_array")
    gymnasium.make("egopose/Estimation-v0", dataset=DIR, takes=[...], model=DIR | guides=FILE)
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np

from egopose.sim.env import EnvConfig, Guide, ImitationBatch

#: Size (width, height) of an ``rgb_array`` frame unless ``render_size`` says otherwise.
RENDER_SIZE = (480, 360)
#: The render camera follows the root from this distance (m), elevation and azimuth (degrees).
CAMERA_DISTANCE, CAMERA_ELEVATION, CAMERA_AZIMUTH = 3.5, -15.0, 135.0


class _HumanoidEnv(gym.Env):
    """One :class:`~egopose.sim.env.ImitationBatch` environment behind the Gymnasium API.

    Observation: Shape (obs_dim,), float32. Action: Shape (num_hinges,), float32 radians (PD targets, or a
    correction added to a base pose when the config's ``residual_action`` is on). ``info["terms"]`` carries
    every reward term by name. Episodes end when the humanoid falls (terminated) or after the config's
    horizon or at the take's end (truncated).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def _setup(self, batch: ImitationBatch, render_mode: str | None, render_size: tuple[int, int]) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: one of {self.metadata['render_modes']} or None")
        self.batch, self.cfg = batch, batch.cfg
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self._renderer: mujoco.Renderer | None = None
        high = np.full(batch.obs_dim, np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        lim = np.full(batch.action_dim, np.pi, dtype=np.float32)
        self.action_space = gym.spaces.Box(-lim, lim, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options``: ``take`` (index into the env's takes) and ``start`` (frame) pick the episode;
        otherwise both are sampled (takes in proportion to their length)."""
        super().reset(seed=seed)
        if seed is not None:
            self.batch.rng = np.random.default_rng(seed)
        opts = options or {}
        self.batch.reset_env(0, take=opts.get("take"), start=opts.get("start"))
        return self.batch.observe()[0].astype(np.float32), {}

    def step(self, action):
        b = self.batch
        act = np.asarray(action, dtype=float)[None]
        b.apply(act)
        terms = b.reward_terms()
        reward = b.step_reward(terms, act)
        terminated = bool(b.fallen()[0] or not np.isfinite(b.qpos).all())
        truncated = bool(b.t[0] >= b.limit[0]) and not terminated
        obs = np.nan_to_num(b.observe()[0]).astype(np.float32)
        return obs, float(reward[0]), terminated, truncated, {"terms": {k: float(v[0]) for k, v in terms.items()}}

    def render(self):
        """``rgb_array``: the humanoid from a camera following its root. Shape: (height, width, 3), uint8."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            w, h = self.render_size
            self._renderer = mujoco.Renderer(self.batch.m, height=h, width=w)
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = self.batch.kc.root_id
            cam.distance, cam.elevation, cam.azimuth = CAMERA_DISTANCE, CAMERA_ELEVATION, CAMERA_AZIMUTH
            self._camera = cam
        self._renderer.update_scene(self.batch.data[0], camera=self._camera)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


class ImitationEnv(_HumanoidEnv):
    """One humanoid imitating the takes of a dataset.

    Args:
        dataset: a dataset folder (default: the embedded CMU dataset, built on first use).
        takes: take names (default: all). config: the env config (default :class:`EnvConfig`: the
            observation holds the next reference frame, the action is PD targets).
        humanoid: an MJCF file (default: the shipped humanoid).
        guides: one :class:`~egopose.sim.env.Guide` per take, appended to the observation (and the base
            pose of residual actions): the video's part of the estimation task.
        render_mode: ``None`` or ``"rgb_array"``. render_size: (width, height) of a frame.
    """

    def __init__(self, dataset: str | None = None, takes: list[str] | None = None, config: EnvConfig | None = None,
                 humanoid: str | None = None, guides: list[Guide] | None = None, render_mode: str | None = None,
                 render_size: tuple[int, int] = RENDER_SIZE):
        from egopose.data.build import open_dataset
        from egopose.humanoid.model import Humanoid
        from egopose.sim.reference import load_references

        ds = open_dataset(dataset)
        h = Humanoid.load(humanoid)
        refs = load_references(ds, list(takes or ds.take_names), h)
        self._setup(ImitationBatch(h, refs, 1, config or EnvConfig(), guides=guides), render_mode, render_size)
