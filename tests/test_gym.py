"""Gymnasium: ``import egopose`` registers the ids without loading MuJoCo or torch; both envs pass
Gymnasium's own checker, with rgb_array rendering."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import egopose
from egopose.sim.features import StateLayout

IDS = ("egopose/Imitation-v0", "egopose/Estimation-v0")


def test_import_egopose_registers_the_ids_lazily(embedded_dataset):
    take = embedded_dataset.take_names[0]
    code = ("import sys, json, egopose\n"
            "heavy = [m for m in ('mujoco', 'torch', 'egopose.sim.gym_env') if m in sys.modules]\n"
            "import gymnasium as gym\n"
            f"ids = [i for i in {IDS!r} if i in gym.registry]\n"
            f"env = gym.make('egopose/Imitation-v0', dataset={str(embedded_dataset.path)!r}, takes=[{take!r}])\n"
            "obs, _ = env.reset(seed=0)\n"
            "print(json.dumps({'heavy': heavy, 'ids': ids, 'obs': len(obs)}))\n")
    env = {k: v for k, v in os.environ.items()}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.splitlines()[-1])
    assert out["heavy"] == []
    assert out["ids"] == list(IDS)
    assert out["obs"] == 2 * StateLayout(52).size


def _check(env):
    """Gymnasium's checker; its warnings fail the test too, except two pieces of advice that Gymnasium's own
    MuJoCo envs do not follow either: normalise the action space to [-1, 1] (the actions are radians) and
    bound the observation space (states are unbounded)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    advice = ("symmetric and normalized", "observation space minimum value is -infinity",
              "observation space maximum value is infinity")
    bad = [str(w.message) for w in caught if not any(a in str(w.message) for a in advice)]
    assert bad == []


def _frame_ok(frame, size=(160, 120)):
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape == (size[1], size[0], 3)
    assert frame.std() > 5  # a picture, not a blank buffer


def test_imitation_env_passes_the_checker_and_renders(embedded_dataset):
    env = gym.make(IDS[0], dataset=str(embedded_dataset.path), takes=embedded_dataset.take_names[:1],
                   render_mode="rgb_array", render_size=(160, 120))
    _check(env)
    env.reset(seed=1)
    first = env.render()
    _frame_ok(first)
    for _ in range(5):
        env.step(np.zeros(env.action_space.shape, np.float32))
    _frame_ok(env.render())
    env.close()
    with pytest.raises(ValueError, match="render_mode"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Gymnasium's own warning about the unknown mode comes first
        gym.make(IDS[0], dataset=str(embedded_dataset.path), takes=embedded_dataset.take_names[:1],
                 render_mode="ansi")


def test_estimation_env_with_a_guides_file(embedded_dataset, humanoid, tmp_path):
    from egopose.rl.estimation import guide_from_estimate
    from egopose.rl.guides import save_guides
    from egopose.sim.reference import load_references

    names = embedded_dataset.take_names[:2]
    lay = StateLayout(humanoid.num_hinges)
    rng = np.random.default_rng(0)
    guides = {}
    for n, ref in zip(names, load_references(embedded_dataset, names, humanoid)):
        z_hat = ref.state + rng.normal(0, 0.02, ref.state.shape)  # an "estimate" near the ground truth
        guides[n] = guide_from_estimate(z_hat, rng.normal(size=(len(z_hat), 8)), lay)
    save_guides(tmp_path / "g.npz", guides)
    env = gym.make(IDS[1], dataset=str(embedded_dataset.path), takes=names, guides=str(tmp_path / "g.npz"),
                   render_mode="rgb_array", render_size=(160, 120))
    _check(env)
    assert env.observation_space.shape == (2 * lay.size + 8,)
    obs, _ = env.reset(options={"take": 1, "start": 10})
    np.testing.assert_allclose(obs[lay.size:], np.asarray(guides[names[1]].obs[11], np.float32), rtol=1e-6)
    b = env.unwrapped.batch  # a zero action: PD targets are the estimate's next joint angles
    np.testing.assert_allclose(b.pd_targets(np.zeros((1, b.action_dim)))[0], guides[names[1]].base[11], rtol=1e-6)
    obs, r, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert 0.0 <= r <= 1.0 and not term
    _frame_ok(env.render())
    env.close()


def test_estimation_env_from_video_with_the_shipped_model(embedded_dataset):
    from egopose.pretrained import pretrained_dir
    from egopose.rl.checkpoint import load_policy

    take = min(embedded_dataset.take_names, key=lambda n: embedded_dataset.entry(n)["num_frames"])
    env = gym.make(IDS[1], dataset=str(embedded_dataset.path), takes=[take])
    policy = load_policy(pretrained_dir("estimator") / "policy")
    assert env.observation_space.shape == (policy.obs_dim,)  # what the shipped policy reads
    obs, _ = env.reset(seed=0)
    obs, r, term, trunc, _ = env.step(policy.act(obs[None])[0].astype(np.float32))
    assert np.isfinite(obs).all() and 0.0 <= r <= 1.0
    assert (embedded_dataset.path / "video" / "lab" / take / "ego.npy").exists()
    env.close()


def test_the_registry_is_the_package_list():
    assert tuple(egopose.GYM_ENVS) == IDS
    assert all(gym.spec(i).entry_point == egopose.GYM_ENVS[i] for i in IDS)


def test_a_residual_force_gym_env_steps_as_the_batch(embedded_dataset):
    """With residual force control the action space carries the root wrench, and a step of the Gymnasium env is
    the batch env's step: the same next state, reward (the wrench's penalty included) and terms."""
    import dataclasses

    from egopose.sim.env import EnvConfig, ImitationBatch

    cfg = dataclasses.replace(EnvConfig(), residual_force=0.5)
    env = gym.make(IDS[0], dataset=str(embedded_dataset.path), takes=embedded_dataset.take_names[:1], config=cfg)
    env.reset(seed=3, options={"take": 0, "start": 5})
    b = env.unwrapped.batch
    assert env.action_space.shape == (b.h.num_hinges + 6,)
    twin = ImitationBatch(b.h, b.refs, 1, cfg, seed=0)
    twin.reset_env(0, take=0, start=5)
    np.testing.assert_array_equal(twin.qpos, b.qpos)
    act = np.random.default_rng(0).uniform(-0.2, 0.2, env.action_space.shape)
    obs, reward, *_ , info = env.step(act.astype(np.float32))
    tobs, trew, *_ , tinfo = twin.step(act.astype(np.float32)[None].astype(float))
    np.testing.assert_allclose(b.qpos, twin.qpos, atol=1e-12)
    assert reward == pytest.approx(float(trew[0]), abs=1e-12)
    assert info["terms"]["force_bw"] == pytest.approx(float(tinfo["terms"]["force_bw"][0])) and info["terms"]["force_bw"] > 0
