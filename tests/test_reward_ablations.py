"""The paper's Table 2 reward ablations: the partial rewards (r_q + r_e, r_q) and DeepMimic's reward — by hand,
in the env (what a world-frame reward sees that Eq. 2 does not), and through ``egopose train estimator``."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from egopose.geometry import quat_from_axis_angle
from egopose.sim import rewards as R
from egopose.sim.env import EnvConfig, ImitationBatch
from egopose.sim.features import center_of_mass
from egopose.sim.reference import load_references

I = np.array([1.0, 0, 0, 0])


def test_partial_weights_keep_the_terms_and_sum_to_one():
    w = R.RewardWeights()  # (0.5, 0.3, 0.1, 0.1)
    assert R.partial_weights(w, "paper") == w
    b = R.partial_weights(w, "pose+ee")
    assert (b.pose, b.end_effector, b.root_pose, b.root_velocity) == pytest.approx((0.625, 0.375, 0.0, 0.0))
    c = R.partial_weights(w, "pose")
    assert (c.pose, c.end_effector, c.root_pose, c.root_velocity) == (1.0, 0.0, 0.0, 0.0)
    terms = {"pose": np.array(0.8), "end_effector": np.array(0.4), "root_pose": np.array(0.2),
             "root_velocity": np.array(0.1)}
    assert R.total_reward(terms, b) == pytest.approx(0.625 * 0.8 + 0.375 * 0.4)
    assert R.total_reward(terms, c) == pytest.approx(0.8)
    with pytest.raises(ValueError):
        R.partial_weights(w, "deepmimic")  # not a partial Eq. 2
    with pytest.raises(ValueError):
        R.partial_weights(R.RewardWeights(0.0, 0.0, 0.5, 0.5), "pose+ee")  # nothing left to weigh


def test_deepmimic_terms_by_hand():
    x = np.array([1.0, 0, 0])
    quats = np.stack([quat_from_axis_angle(x, np.array(0.3)), quat_from_axis_angle(x, np.array(-0.4)), I])
    assert R.deepmimic_pose_reward(quats, np.stack([I, I, I])) == pytest.approx(np.exp(-2 * (0.09 + 0.16)))
    assert R.deepmimic_velocity_reward(np.array([1.0, -2.0, 0.5]), np.array([0.0, 0.0, 0.5])) == pytest.approx(
        np.exp(-0.1 * 5.0))
    ee, ref_ee = np.zeros((4, 3)), np.zeros((4, 3))
    ee[0, 0], ee[3, 2] = 0.1, -0.2
    assert R.deepmimic_end_effector_reward(ee, ref_ee) == pytest.approx(np.exp(-40 * 0.05))
    assert R.deepmimic_com_reward(np.array([0.1, 0.2, 0.0]), np.zeros(3)) == pytest.approx(np.exp(-10 * 0.05))
    terms = {"dm_pose": np.array(1.0), "dm_velocity": np.array(0.5), "dm_end_effector": np.array(0.2),
             "dm_com": np.array(0.0)}
    assert R.deepmimic_total_reward(terms) == pytest.approx(0.65 + 0.05 + 0.03)


def test_center_of_mass_is_the_mass_weighted_mean(humanoid):
    m = humanoid.model
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[0:3] = [0.3, -0.2, 1.0]
    mujoco.mj_forward(m, d)  # mj_forward also fills subtree_com: MuJoCo's own whole-body centre of mass
    np.testing.assert_allclose(center_of_mass(d.xipos, m.body_mass), d.subtree_com[0], atol=1e-12)
    two = np.stack([d.xipos, d.xipos + [1.0, 0.0, 0.0]])  # batched, and a rigid shift moves it rigidly
    np.testing.assert_allclose(center_of_mass(two, m.body_mass)[1] - center_of_mass(two, m.body_mass)[0],
                               [1.0, 0.0, 0.0], atol=1e-12)


@pytest.fixture(scope="module")
def refs(embedded_dataset, humanoid):
    return load_references(embedded_dataset, embedded_dataset.take_names[:1], humanoid)


def _env(humanoid, refs, reward):
    return ImitationBatch(humanoid, refs, 1, EnvConfig(obs_reference=False, residual_action=True, reward=reward),
                          seed=0)


def test_every_reward_is_one_in_the_reference_state(humanoid, refs):
    for reward, names in (("paper", R.TERMS), ("deepmimic", R.DEEPMIMIC_TERMS)):
        env = _env(humanoid, refs, reward)
        env.reset_env(0, take=0, start=40)
        terms = env.reward_terms()
        assert set(terms) == set(names)
        for k in names:
            if k != "root_velocity":  # a backward difference from a state with no predecessor
                assert terms[k][0] == pytest.approx(1.0, abs=1e-9), (reward, k)


def test_deepmimic_sees_a_shift_of_the_whole_body_that_eq2_does_not(humanoid, refs):
    """Eq. 2 is measured in the root's heading frame, DeepMimic's end effectors and centre of mass in the world:
    moving the humanoid 0.1 m along x leaves Eq. 2's pose, end-effector and root-pose terms at 1 and costs
    DeepMimic's exactly exp(-40 E 0.01) and exp(-10 0.01)."""
    out = {}
    for reward in ("paper", "deepmimic"):
        env = _env(humanoid, refs, reward)
        env.reset_env(0, take=0, start=40)
        q = env.qpos[0].copy()
        q[0] += 0.1
        env._set_state(0, q, env.qvel[0].copy())
        out[reward] = env.reward_terms()
    assert out["paper"]["pose"][0] == pytest.approx(1.0) and out["paper"]["end_effector"][0] == pytest.approx(1.0)
    assert out["paper"]["root_pose"][0] == pytest.approx(1.0)
    dm = out["deepmimic"]
    E = len(humanoid.end_effectors)
    assert dm["dm_pose"][0] == pytest.approx(1.0) and dm["dm_velocity"][0] == pytest.approx(1.0)
    assert dm["dm_end_effector"][0] == pytest.approx(np.exp(-40 * E * 0.01))
    assert dm["dm_com"][0] == pytest.approx(np.exp(-10 * 0.01))


def test_the_step_reward_is_the_configured_one(humanoid, refs):
    act = np.zeros((1, humanoid.num_hinges))
    rewards, terms = {}, {}
    for reward in ("paper", "pose+ee", "pose", "deepmimic"):
        env = _env(humanoid, refs, reward)
        env.reset_env(0, take=0, start=40)
        _, r, _, _, info = env.step(act)
        rewards[reward], terms[reward] = float(r[0]), {k: float(v[0]) for k, v in info["terms"].items()}
    t = terms["paper"]
    assert terms["pose"] == t and terms["pose+ee"] == t  # the same physics and terms, other weights
    assert rewards["paper"] == pytest.approx(0.5 * t["pose"] + 0.3 * t["end_effector"] + 0.1 * t["root_pose"]
                                             + 0.1 * t["root_velocity"])
    assert rewards["pose+ee"] == pytest.approx(0.625 * t["pose"] + 0.375 * t["end_effector"])
    assert rewards["pose"] == pytest.approx(t["pose"])
    d = terms["deepmimic"]
    assert rewards["deepmimic"] == pytest.approx(0.65 * d["dm_pose"] + 0.1 * d["dm_velocity"]
                                                 + 0.15 * d["dm_end_effector"] + 0.1 * d["dm_com"])
    assert 0 < rewards["deepmimic"] < 1


def test_an_unknown_reward_is_refused():
    with pytest.raises(ValueError, match="reward must be one of"):
        EnvConfig(reward="other")
    assert dataclasses.replace(EnvConfig(), reward="deepmimic").reward == "deepmimic"


def test_train_estimator_passes_the_reward(monkeypatch, tmp_path):
    import egopose.pipelines as P
    from egopose.cli import main

    seen = []
    monkeypatch.setattr(P, "train_estimator", lambda *a, **k: seen.append(k["reward"]))
    assert main(["train", "estimator", "--out", str(tmp_path), "--reward", "deepmimic"]) in (0, None)
    assert main(["train", "estimator", "--out", str(tmp_path)]) in (0, None)
    assert seen == ["deepmimic", "paper"]


@pytest.mark.parametrize("term, field, k", [("pose", "pose_sharpness", (2.0, 0.5)),
                                            ("end_effector", "ee_sharpness", (20.0, 5.0))])
def test_a_kernel_sharpness_reaches_the_env_reward(humanoid, refs, term, field, k):
    """Eq. 3 with k = 0.5 is Eq. 3 with k = 2 to the power 1/4, Eq. 4 with k = 5 is Eq. 4 with k = 20 to the power
    1/4, on the same perturbed state; the other terms are unchanged."""
    out = []
    for kk in k:
        env = ImitationBatch(humanoid, refs, 1, EnvConfig(obs_reference=False, residual_action=True, **{field: kk}),
                             seed=0)
        env.reset_env(0, take=0, start=40)
        q = env.qpos[0].copy()
        q[7:] += 0.1
        env._set_state(0, q, env.qvel[0].copy())
        out.append({n: float(v[0]) for n, v in env.reward_terms().items()})
    assert 0 < out[0][term] < 0.95 and out[1][term] == pytest.approx(out[0][term] ** 0.25)
    assert all(out[1][n] == out[0][n] for n in out[0] if n != term)
