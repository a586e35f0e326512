"""Gymnasium API for one humanoid: the tracking task and the estimation task.

``import egopose`` registers both ids (entry-point strings, so nothing here is imported before
``gymnasium.make``); docs/gymnasium.md shows their use::

    gymnasium.make("egopose/Imitation-v0", dataset=DIR, takes=[...], render_mode="rgb_array")
    gymnasium.make("egopose/Estimation-v0", dataset=DIR, takes=[...], model=DIR | guides=FILE)
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

from egopose.sim import rewards as R
from egopose.sim.env import EnvConfig, Guide, ImitationBatch

#: Size (width, height) of an ``rgb_array`` frame unless ``render_size`` says otherwise.
RENDER_SIZE = (480, 360)
#: The render camera follows the root from this distance (m), elevation and azimuth (degrees).
CAMERA_DISTANCE, CAMERA_ELEVATION, CAMERA_AZIMUTH = 3.5, -15.0, 135.0


def _dataset(path: str | Path | None):
    from egopose.data.dataset import Dataset

    if path is not None:
        return Dataset(path)
    from egopose.data.build import build_embedded, default_dataset_dir

    d = default_dataset_dir()
    return Dataset(d) if (d / "manifest.json").exists() else build_embedded(d, progress=False)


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
        b.simulate(b.pd_targets(np.asarray(action, dtype=float)[None]))
        terms = b.reward_terms()
        reward = R.total_reward(terms, self.cfg.weights)
        if self.cfg.decay:
            reward = reward * R.decay_factor(b.t - 1, self.cfg.horizon)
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
    """The tracking task: one humanoid imitating the takes of a dataset (the issue-4 tracking policy's env).

    Args:
        dataset: a dataset folder (default: the embedded CMU dataset, built on first use).
        takes: take names (default: all). config: the env config (default :class:`EnvConfig`: the
            observation holds the next reference frame, the action is PD targets).
        humanoid: an MJCF file (default: the shipped humanoid).
    """

    def __init__(self, dataset: str | None = None, takes: list[str] | None = None, config: EnvConfig | None = None,
                 humanoid: str | None = None, render_mode: str | None = None,
                 render_size: tuple[int, int] = RENDER_SIZE):
        from egopose.humanoid.model import Humanoid
        from egopose.sim.reference import load_references

        ds = _dataset(dataset)
        h = Humanoid.load(humanoid)
        refs = load_references(ds, takes or ds.take_names, h)
        self._setup(ImitationBatch(h, refs, 1, config or EnvConfig()), render_mode, render_size)


class EstimationEnv(_HumanoidEnv):
    """The estimation task (:mod:`egopose.rl.estimation`): the observation is z_t, then the video guide of
    the next frame (the state regressor F's estimate ẑ_{t+1} and its visual context φ_{t+1}); the action is a
    correction added to ẑ_{t+1}'s joint angles; rewards compare with the take's ground truth.

    Args:
        dataset, takes, humanoid: as for :class:`ImitationEnv`.
        guides: a guides file (:func:`~egopose.rl.estimation.save_guides`, e.g. a model folder's
            ``guides_train.npz``) with every take's guide.
        model: without ``guides``, an estimation model folder (default: the shipped one) whose F computes the
            guides from each take's ``family`` video (rendered first where the dataset has none).
        config: default :data:`~egopose.rl.estimation.ESTIMATION_ENV`.
    """

    def __init__(self, dataset: str | None = None, takes: list[str] | None = None, guides: str | None = None,
                 model: str | None = None, family: str = "lab", config: EnvConfig | None = None,
                 humanoid: str | None = None, render_mode: str | None = None,
                 render_size: tuple[int, int] = RENDER_SIZE):
        from egopose.humanoid.model import Humanoid
        from egopose.rl.estimation import ESTIMATION_ENV, load_guides
        from egopose.sim.reference import load_references

        ds = _dataset(dataset)
        names = list(takes or ds.take_names)
        h = Humanoid.load(humanoid)
        refs = load_references(ds, names, h)
        if guides is not None:
            gs = load_guides(guides, names)
        else:
            gs = guides_from_video(ds, names, h, model, family)
        self._setup(ImitationBatch(h, refs, 1, config or ESTIMATION_ENV, guides=gs), render_mode, render_size)


def guides_from_video(ds, takes: list[str], humanoid, model: str | Path | None = None,
                      family: str = "lab") -> list[Guide]:
    """Each take's guide from its ``family`` video through an estimation model's encoder and F (default: the
    shipped model); takes without rendered video are rendered first."""
    from egopose.features.cnn import load_encoder
    from egopose.models.estimator import take_psi
    from egopose.models.regressor import load_regressor
    from egopose.pretrained import pretrained_dir
    from egopose.rl.estimation import guide_from_estimate
    from egopose.sim.features import StateLayout

    d = Path(model) if model is not None else pretrained_dir("estimator")
    missing = [n for n in takes if not (ds.path / "video" / family / n / "ego.npy").exists()]
    if missing:
        from egopose.video.render import render_dataset

        render_dataset(ds.path, family, seed=0, takes=missing, progress=False)
    enc, reg = load_encoder(d / "encoder"), load_regressor(d / "regressor")
    layout = StateLayout(humanoid.num_hinges)
    return [guide_from_estimate(*reg.predict(take_psi(ds.path, family, n, enc)), layout) for n in takes]
