"""VGAIL (paper Sec. 4.2): torque actuation, the GAIL discriminator and reward, the learner's advantages, and
the training command end to end (exact resume with the discriminator), reduced to seconds."""

from __future__ import annotations

import json
import shutil

import mujoco
import numpy as np
import pytest
import torch

from egopose.rl.gail import (Discriminator, GailConfig, discriminator_loss, expert_inputs, gail_reward,
                             update_discriminator)


def test_torque_actuation_applies_the_action_times_the_limit(humanoid):
    from egopose.sim.env import EnvConfig, pd_model

    m = pd_model(humanoid, actuation="torque")
    d = mujoco.MjData(m)
    d.qpos[:] = humanoid.model.qpos0
    d.qvel[:] = np.random.default_rng(0).normal(size=m.nv)  # no damping either: torques do not depend on q̇
    d.ctrl[:] = np.linspace(-1.5, 1.5, m.nu)
    mujoco.mj_forward(m, d)
    dof = m.jnt_dofadr[m.actuator_trnid[:, 0]]
    limit = np.abs(humanoid.model.actuator_forcerange).max(axis=1)
    np.testing.assert_allclose(d.qfrc_actuator[dof], np.clip(d.ctrl, -1, 1) * limit, rtol=0, atol=1e-9)
    assert humanoid.model.actuator_biastype[0] != m.actuator_biastype[0]  # the humanoid's own model is untouched
    with pytest.raises(ValueError, match="torque actuation"):
        EnvConfig(actuation="torque", residual_action=True)
    with pytest.raises(ValueError, match="actuation must be"):
        EnvConfig(actuation="muscles")


def test_gail_reward_and_discriminator():
    logit = np.array([-30.0, -1.0, 0.0, 2.0, 40.0])
    d = 1.0 / (1.0 + np.exp(-logit[:4]))
    np.testing.assert_allclose(gail_reward(logit)[:4], -np.log(1.0 - d), rtol=1e-3)  # 1 − d cancels at −30
    np.testing.assert_allclose(gail_reward(logit)[:4], np.logaddexp(0.0, logit[:4]), rtol=1e-12)
    assert gail_reward(logit, clip=10.0)[4] == 10.0 and np.all(np.diff(gail_reward(logit)) > 0)
    # expert and policy inputs that differ in one coordinate: the updates learn to tell them apart
    rng = np.random.default_rng(0)
    expert = rng.normal(size=(2000, 5))
    policy = rng.normal(size=(2000, 5))
    policy[:, 2] += 3.0
    torch.manual_seed(0)
    disc = Discriminator(5, (32, 32))
    disc.set_statistics(expert)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    cfg = GailConfig(hidden=(32, 32), epochs=5, minibatch=256)
    first = update_discriminator(disc, opt, expert, policy, cfg, rng)
    second = update_discriminator(disc, opt, expert, policy, cfg, rng)
    assert 0.3 < first["d_accuracy"] < 0.7 and second["d_accuracy"] > 0.85  # the Bayes rate: Φ(1.5) = 0.93
    with torch.no_grad():
        r_exp = gail_reward(disc(torch.as_tensor(expert[:200], dtype=torch.float32))).mean()
        r_pol = gail_reward(disc(torch.as_tensor(policy[:200], dtype=torch.float32))).mean()
        loss = float(discriminator_loss(disc, torch.as_tensor(expert, dtype=torch.float32),
                                        torch.as_tensor(policy, dtype=torch.float32)))
    assert r_exp > 3 * r_pol and loss < 0.35  # from ln 2 = 0.69 untrained; the overlap keeps it above ~0.17
    # the expert input of a transition t -> t + 1: frame t + 1's state and guide
    z = [np.arange(12.0).reshape(4, 3)]
    g = [100 + np.arange(8.0).reshape(4, 2)]
    x = expert_inputs(z, g)
    assert x.shape == (3, 5) and x[0].tolist() == [3, 4, 5, 102, 103]


def test_learner_advantages_equal_the_workers_for_the_same_reward(embedded_dataset):
    from egopose.rl.checkpoint import params_from
    from egopose.rl.networks import GaussianPolicy, ValueNet
    from egopose.rl.rollout import RolloutWorker, WorkerSpec, recompute_advantages
    from egopose.sim.env import EnvConfig

    takes = tuple(embedded_dataset.split("single-subject", "47")["train"])
    spec = WorkerSpec(str(embedded_dataset.path), takes, EnvConfig(horizon=20), num_envs=3, transitions=True)
    w = RolloutWorker(spec, 0)
    torch.manual_seed(0)
    obs_dim = 2 * w.env.layout.size
    pi, v = GaussianPolicy(obs_dim, w.env.action_dim), ValueNet(obs_dim)
    p = params_from(pi.state_dict(), v.state_dict(), np.zeros(obs_dim), np.ones(obs_dim), 5.0, False)
    b = w.collect(p, 90, 0.95, 0.95)
    adv, ret = recompute_advantages(b, b["rew"], 0.95, 0.95)
    np.testing.assert_allclose(adv, b["adv"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ret, b["ret"], rtol=0, atol=1e-12)
    S = w.env.layout.size
    assert b["gail_x"].shape == (len(b["obs"]), obs_dim) and np.isfinite(b["gail_x"]).all()
    # a row whose episode goes on: the discriminator's state is the next row's own state
    n, row = b["num_envs"], int(np.flatnonzero(b["has_next"])[0])
    seen = b["obs"][row + n][:S]  # the z-filter above is the identity, clipped at ±5
    inside = np.abs(seen) < 4.99
    assert inside.sum() > S // 2
    np.testing.assert_allclose(b["gail_x"][row, :S][inside], seen[inside], atol=1e-4)


@pytest.fixture(scope="module")
def tiny_model(embedded_dataset, tmp_path_factory):
    """An estimation model folder (F, guides) of the embedded data, F trained for a few steps."""
    from egopose.cli import main
    from egopose.data.protocols import training_takes
    from egopose.pipelines import default_model_dir
    from egopose.video.render import RenderConfig, render_dataset

    ds = embedded_dataset
    render_dataset(ds.path, "lab", seed=0, takes=training_takes(ds), config=RenderConfig(side=False, mp4=False))
    model = tmp_path_factory.mktemp("vgail") / "model"
    assert main(["train", "regressor", "--data", str(ds.path), "--out", str(model), "--steps", "10",
                 "--encoder", str(default_model_dir() / "encoder")]) == 0
    return model


def _vgail(model, iterations):
    from egopose.cli import main

    return main(["train", "estimator", "--out", str(model), "--vgail", "--iterations", str(iterations), "--steps", "96",
                 "--workers", "1", "--envs", "3", "--action-std", "0.1"])


def test_vgail_trains_resumes_exactly_and_estimates_with_torques(tiny_model, tmp_path, embedded_dataset):
    from egopose.cli import main
    from egopose.data.protocols import training_takes

    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    for d in (straight, resumed):
        shutil.copytree(tiny_model, d, ignore=shutil.ignore_patterns("policy"))
    assert _vgail(straight, 3) == 0
    assert _vgail(resumed, 2) == 0 and _vgail(resumed, 3) == 0  # stopped after 2, resumed to 3
    ck = straight / "policy" / "checkpoint"
    cfg = json.loads((ck / "config.json").read_text())
    assert cfg["env"]["actuation"] == "torque" and cfg["env"]["residual_action"] is False and cfg["gail"]["lr"] > 0
    from safetensors.numpy import load_file

    for f in ("policy", "value", "discriminator"):
        a, b = load_file(str(ck / f"{f}.safetensors")), load_file(str(resumed / "policy" / "checkpoint" / f"{f}.safetensors"))
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    rows = [r.split(",") for r in (straight / "policy" / "train_log.csv").read_text().splitlines()]
    head = rows[0]
    assert {"d_loss", "d_accuracy", "gail_reward", "r_pose"} <= set(head) and len(rows) == 4
    assert all(float(r[head.index("gail_reward")]) > 0 for r in rows[1:])
    # the model estimates: the stepper applies the policy's torques, every frame gets a pose
    take = training_takes(embedded_dataset)[0]
    out = tmp_path / "r.npz"
    assert main(["estimate", str(embedded_dataset.video_dir("lab", take)), "--model", str(straight), "--out",
                 str(out)]) == 0
    assert np.load(out)["qpos"].shape[0] == embedded_dataset.entry(take)["num_frames"]
    # no warm start from a PD policy
    from egopose.pretrained import pretrained_dir

    assert main(["train", "estimator", "--out", str(tmp_path / "straight"), "--vgail", "--init-from",
                 str(pretrained_dir("tracker")), "--iterations", "4"]) == 2


def test_a_model_folder_can_name_its_encoder_instead_of_carrying_it(tiny_model, tmp_path):
    from egopose.errors import InputError
    from egopose.infer.estimate import EstimationModel
    from egopose.pipelines import default_model_dir

    ref = tmp_path / "ref"
    shutil.copytree(tiny_model, ref, ignore=shutil.ignore_patterns("encoder", "policy"))
    full = EstimationModel.load(tiny_model, require_policy=False)
    meta = json.loads((ref / "model.json").read_text())
    rel = str(default_model_dir() / "encoder")  # the shipped encoder: the one the tiny model copied
    (ref / "model.json").write_text(json.dumps({**meta, "encoder": rel, "encoder_sha256": full.encoder.weights_sha256}))
    m = EstimationModel.load(ref, require_policy=False)
    assert m.encoder.weights_sha256 == full.encoder.weights_sha256
    (ref / "model.json").write_text(json.dumps({**meta, "encoder": rel, "encoder_sha256": "0" * 64}))
    with pytest.raises(InputError, match="model.json"):
        EstimationModel.load(ref, require_policy=False)
