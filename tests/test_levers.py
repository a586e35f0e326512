"""The tracker's levers (issue 14): the half-angle pose reward, the authors' PD gains, residual force control
and the KL-adaptive learning rate — by hand, and residual force control's physics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from egopose.geometry import quat_from_axis_angle
from egopose.rl.ppo import adapt_learning_rate, gaussian_kl
from egopose.sim import rewards as R
from egopose.sim.env import AUTHORS_KP, RFC_DIM, EnvConfig, ImitationBatch, pd_model
from egopose.sim.reference import load_references


def test_half_angle_pose_reward_by_hand():
    q = np.stack([quat_from_axis_angle(np.array([1.0, 0, 0]), np.array(0.6)), np.array([1.0, 0, 0, 0])])
    ref = np.stack([np.array([1.0, 0, 0, 0])] * 2)
    assert R.pose_reward(q, ref) == pytest.approx(np.exp(-2 * 0.36))
    assert R.pose_reward(q, ref, half_angle=True) == pytest.approx(np.exp(-2 * 0.09))
    assert R.pose_reward(q, ref, sharpness=0.5) == pytest.approx(np.exp(-0.5 * 0.36))
    assert R.pose_reward(q, ref, half_angle=True, sharpness=0.5) == pytest.approx(np.exp(-0.5 * 0.09))
    with pytest.raises(ValueError, match="pose_sharpness"):
        EnvConfig(pose_sharpness=-1.0)


def test_end_effector_sharpness_by_hand():
    """Eq. 4 with k = 20 (the paper's default) and k = 5: two end effectors 0.3 m and 0.4 m off, Σ‖e − ê‖² = 0.25."""
    ee = np.zeros((2, 3))
    ref = np.array([[0.3, 0, 0], [0, 0, 0.4]])
    assert R.end_effector_reward(ee, ref) == pytest.approx(np.exp(-20 * 0.25))
    assert R.end_effector_reward(ee, ref, sharpness=5.0) == pytest.approx(np.exp(-5 * 0.25))
    with pytest.raises(ValueError, match="ee_sharpness"):
        EnvConfig(ee_sharpness=float("nan"))


def test_residual_force_reward_by_hand():
    u = np.array([[0.0] * 6, [1.0, 0, 0, 0, 0, 2.0]])
    np.testing.assert_allclose(R.residual_force_reward(u), [1.0, np.exp(-5.0)])


def test_authors_gains(humanoid):
    before = humanoid.model.actuator_gainprm[:, 0].copy()
    m = pd_model(humanoid, "authors")
    assert pd_model(humanoid, "builder") is humanoid.model
    seen = set()
    for a in range(m.nu):
        body = m.body(m.jnt_bodyid[m.actuator_trnid[a, 0]]).name
        role = humanoid.role(body)
        kp, kd, limit = m.actuator_gainprm[a, 0], -m.actuator_biasprm[a, 2], m.actuator_forcerange[a, 1]
        assert -m.actuator_biasprm[a, 1] == kp and kd == pytest.approx(0.1 * kp)
        if role.startswith("thigh"):
            assert (kp, limit) == (250.0, 200.0)
        elif role.startswith("shin"):
            assert (kp, limit) == (250.0, 150.0)
        elif role.startswith("foot"):
            assert (kp, limit) == (200.0, 90.0)
        elif role.startswith("spine"):
            assert (kp, limit) == (500.0, 500.0)
        seen.add(role.split(":")[0].removesuffix("_l").removesuffix("_r"))
    assert seen == set(AUTHORS_KP)
    np.testing.assert_array_equal(humanoid.model.actuator_gainprm[:, 0], before)  # the humanoid's own model is untouched
    with pytest.raises(ValueError):
        pd_model(humanoid, "other")


def test_kl_and_adaptive_rate_by_hand():
    old = torch.zeros(2, 3)
    new = torch.tensor([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    log_std = torch.full((3,), float(np.log(0.1)))
    assert float(gaussian_kl(old, new, log_std)) == pytest.approx(((0.01 + 0.04) / (2 * 0.01)) / 2)
    assert adapt_learning_rate(1e-4, 0.05, 0.01, 1e-6, 1e-3) == pytest.approx(1e-4 / 1.5)
    assert adapt_learning_rate(1e-4, 0.001, 0.01, 1e-6, 1e-3) == pytest.approx(1.5e-4)
    assert adapt_learning_rate(1e-4, 0.01, 0.01, 1e-6, 1e-3) == 1e-4
    assert adapt_learning_rate(1e-6, 1.0, 0.01, 1e-6, 1e-3) == 1e-6  # clamped


@pytest.fixture(scope="module")
def refs(embedded_dataset, humanoid):
    return load_references(embedded_dataset, embedded_dataset.take_names[:1], humanoid)


def _com_z(env, i):
    d = env.data[i]
    m = env.m
    return float(np.sum(m.body_mass[:, None] * d.xipos, axis=0)[2] / np.sum(m.body_mass))


def test_a_residual_force_of_one_body_weight_holds_the_centre_of_mass(humanoid, refs):
    """Lifted into the air (no contacts), gravity pulls the centre of mass down at g; a root force of
    exactly one body weight upward cancels that, whatever the root's orientation (the force is given in
    the root's frame)."""
    cfg = EnvConfig(obs_reference=False, residual_action=True, residual_force=1.0, horizon=50)
    env = ImitationBatch(humanoid, refs, 2, cfg)
    assert env.action_dim == humanoid.num_hinges + RFC_DIM
    for i in range(2):
        env.reset_env(i, take=0, start=0)
        q = env.qpos[i].copy()
        q[2] += 3.0  # well above the floor
        env._set_state(i, q, np.zeros(humanoid.nv))
    z0 = [_com_z(env, i) for i in range(2)]
    act = np.zeros((2, env.action_dim))
    # the world's +z in env 1's root frame: its root is tilted, so the command is rotated back
    from egopose.geometry import quat_conj, quat_rotate

    act[0, humanoid.num_hinges + 2] = 1.0
    act[1, humanoid.num_hinges:humanoid.num_hinges + 3] = quat_rotate(quat_conj(env.qpos[1, 3:7]), np.array([0.0, 0, 1]))
    env.simulate(env.pd_targets(act[:, :humanoid.num_hinges]), env.residual_wrench(act))
    dt = env.dt
    for i in range(2):
        drop = z0[i] - _com_z(env, i)
        assert abs(drop) < 0.02 * 0.5 * 9.81 * dt ** 2 + 1e-4, drop  # free fall would drop 0.5 g dt²
    # without the force it falls freely
    env2 = ImitationBatch(humanoid, refs, 1, dataclasses.replace(cfg, residual_force=0.0))
    env2.reset_env(0, take=0, start=0)
    q = env2.qpos[0].copy()
    q[2] += 3.0
    env2._set_state(0, q, np.zeros(humanoid.nv))
    z = _com_z(env2, 0)
    env2.simulate(env2.pd_targets(np.zeros((1, humanoid.num_hinges))))
    n = cfg.substeps  # semi-implicit Euler over n substeps: the drop is ½ g dt² (1 + 1/n)
    assert z - _com_z(env2, 0) == pytest.approx(0.5 * 9.81 * env2.dt ** 2 * (1 + 1 / n), rel=1e-3)


def test_rfc_step_logs_its_force_and_penalty(humanoid, refs):
    cfg = EnvConfig(obs_reference=False, residual_action=True, residual_force=0.2)
    env = ImitationBatch(humanoid, refs, 1, cfg, seed=0)
    env.reset()
    act = np.zeros((1, env.action_dim))
    act[0, -6:] = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
    _, r, _, _, info = env.step(act)
    assert info["terms"]["force_bw"][0] == pytest.approx(0.2 * 0.5)
    assert info["terms"]["residual_force"][0] == pytest.approx(np.exp(-0.25))
    base = R.total_reward({k: info["terms"][k] for k in R.TERMS}, cfg.weights)
    assert r[0] == pytest.approx(base[0] + cfg.residual_force_weight * np.exp(-0.25))


def test_inference_steps_the_physics_its_policy_trained_in(humanoid):
    """Estimation and forecasting step the PD gains, joint ranges and self-collision of the policy's training
    env (they used to take the defaults whatever the policy trained with)."""
    import copy

    from egopose.infer.estimate import EstimationModel
    from egopose.infer.stepper import EstimationStepper
    from egopose.pipelines import default_model_dir
    from egopose.sim.env import inference_env_config

    trained = EnvConfig(gains="authors", joint_ranges="data", self_collision=True, substeps=10, fall_margin=0.2,
                        init_noise=0.3, pose_half_angle=True, horizon=120)
    cfg = inference_env_config(trained)
    assert (cfg.gains, cfg.joint_ranges, cfg.self_collision, cfg.substeps, cfg.fall_margin) == (
        "authors", "data", True, 10, 0.2)
    assert cfg.horizon > 10 ** 8 and not cfg.obs_reference and cfg.init_noise == 0.0
    assert inference_env_config(None) == inference_env_config(EnvConfig())
    model = EstimationModel.load(default_model_dir())
    policy = copy.copy(model.policy)
    policy.env = dataclasses.replace(model.policy.env or EnvConfig(), gains="authors")
    st = EstimationStepper(model, policy=policy)
    st.start_state(humanoid.model.qpos0.copy(), np.zeros(humanoid.nv))
    np.testing.assert_array_equal(st.env.m.actuator_gainprm[:, 0], pd_model(humanoid, "authors").actuator_gainprm[:, 0])
    plain = EstimationStepper(model)
    plain.start_state(humanoid.model.qpos0.copy(), np.zeros(humanoid.nv))
    assert plain.env.m is model.humanoid.model     # the shipped policy trained with the builder's gains


def test_estimation_with_a_velocity_target_policy_adds_fs_velocity_lead(humanoid):
    """A policy trained with ``velocity_target`` is simulated with it: the PD targets of a step are ẑ_{t+1}'s
    hinge angles + the action + (kd/kp) · ẑ_{t+1}'s hinge velocities."""
    import copy

    from egopose.infer.estimate import EstimationModel
    from egopose.infer.stepper import EstimationStepper
    from egopose.pipelines import default_model_dir
    from egopose.sim.features import StateLayout
    from egopose.sim.env import inference_env_config

    assert inference_env_config(EnvConfig(residual_action=True, velocity_target=True)).velocity_target
    model = EstimationModel.load(default_model_dir())
    lay = StateLayout(humanoid.num_hinges)
    rng = np.random.default_rng(0)
    z = np.zeros(lay.size)
    z[lay.root_height], z[lay.root_quat] = 0.9, (1.0, 0.0, 0.0, 0.0)
    z_next = z.copy()
    z_next[lay.hinge_pos] = rng.normal(0, 0.1, humanoid.num_hinges)
    z_next[lay.hinge_vel] = rng.normal(0, 2.0, humanoid.num_hinges)
    phi = np.zeros(model.policy.obs_dim - 2 * lay.size)
    sent = {}
    for on in (False, True):
        policy = copy.copy(model.policy)
        policy.env = dataclasses.replace(model.policy.env or EnvConfig(), velocity_target=on)
        st = EstimationStepper(model, policy=policy)
        st.start(z, phi)
        st.env.simulate = lambda targets, wrench=None, lead=None, on=on: sent.__setitem__(on, targets[0].copy())
        act = st.advance(z_next, phi)
        sent[on] = sent[on] - act
    np.testing.assert_allclose(sent[False], z_next[lay.hinge_pos], atol=1e-12)
    np.testing.assert_allclose(sent[True], z_next[lay.hinge_pos] + 0.1 * z_next[lay.hinge_vel], atol=1e-12)
    # velocity_target_step: the lead is ẑ_t's velocities (given to start, then to check), as in training
    z_now = z.copy()
    z_now[lay.hinge_vel] = rng.normal(0, 2.0, humanoid.num_hinges)
    policy = copy.copy(model.policy)
    policy.env = dataclasses.replace(model.policy.env or EnvConfig(), velocity_target=True, velocity_target_step=True)
    assert inference_env_config(policy.env).velocity_target_step
    st = EstimationStepper(model, policy=policy)
    st.start(z_now, phi)
    real_simulate = st.env.simulate
    st.env.simulate = lambda targets, wrench=None, lead=None: sent.__setitem__("step", targets[0].copy())
    act = st.advance(z_next, phi)
    np.testing.assert_allclose(sent["step"] - act, z_next[lay.hinge_pos] + 0.1 * z_now[lay.hinge_vel], atol=1e-12)
    real_simulate(np.zeros((1, humanoid.num_hinges)))
    st.frame += 1
    st.check(z_next, z, phi)
    act = st.advance(z, phi)
    np.testing.assert_allclose(sent["step"] - act, z[lay.hinge_pos] + 0.1 * z_next[lay.hinge_vel], atol=1e-12)


def test_a_tracker_warm_started_into_residual_force_control_acts_as_its_source(tmp_path, embedded_dataset):
    """``train tracker --init-from SRC --residual-force S``: the hinge outputs are the source's, the wrench's 6
    outputs start at a zero mean (so the first collection is the source's motion), the value is the source's;
    a paper-mode run cannot be warm-started from a residual-force one, nor across the PD law."""
    from egopose.errors import InputError
    from egopose.pipelines.train import _check_residual_force_source, _check_tracker_source
    from egopose.rl.ppo import PPOConfig
    from egopose.rl.tracking import TRACKING_ENV
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    names = embedded_dataset.take_names[:1]
    base = dict(dataset=str(embedded_dataset.path), takes=tuple(names), steps_per_iter=64, num_workers=1,
                envs_per_worker=2, inline=True)
    src = Trainer(PPOTrainConfig(out=str(tmp_path / "src"), iterations=1, env=TRACKING_ENV,
                                 ppo=PPOConfig(epochs=1, minibatch=64), **base), progress=False)
    src.train()
    rfc_env = dataclasses.replace(TRACKING_ENV, residual_force=0.5)
    _check_tracker_source(tmp_path / "src", rfc_env)
    dst = Trainer(PPOTrainConfig(out=str(tmp_path / "dst"), iterations=0, env=rfc_env, init_from=str(tmp_path / "src"),
                                 keep_normalizer=True, **base), progress=False)
    H = src.policy.net[-1].out_features
    assert dst.policy.net[-1].out_features == H + RFC_DIM
    x = torch.randn(7, src.policy.net[0].in_features)
    with torch.no_grad():
        mu, mu0 = dst.policy.net(x), src.policy.net(x)
        np.testing.assert_allclose(mu[:, :H].numpy(), mu0.numpy(), atol=1e-6)
        assert torch.count_nonzero(mu[:, H:]) == 0
        np.testing.assert_allclose(dst.value.net(x).numpy(), src.value.net(x).numpy(), atol=1e-6)
    np.testing.assert_array_equal(dst.norm.mean, src.norm.mean)
    assert dst.norm.count == src.norm.count
    dst.save()
    with pytest.raises(InputError, match="residual-force one"):
        _check_tracker_source(tmp_path / "dst", TRACKING_ENV)
    with pytest.raises(InputError, match="velocity-target"):
        _check_tracker_source(tmp_path / "src", dataclasses.replace(rfc_env, velocity_target=True))
    # an estimation policy warm-started from it must use the same S
    _check_residual_force_source(tmp_path / "dst", 0.5)
    _check_residual_force_source(tmp_path / "src", 0.0)
    with pytest.raises(InputError, match="S = 0.5"):
        _check_residual_force_source(tmp_path / "dst", 0.25)


def test_estimation_with_a_residual_force_policy_pushes_the_root(humanoid):
    """A residual-force estimation policy's last 6 outputs become the root wrench at inference (world frame,
    S body weights per unit), its first H the correction; the step's force is reported in body weights; with the
    correction scaled to 0 no wrench pushes."""
    import copy

    from egopose.geometry import quat_rotate
    from egopose.infer.estimate import EstimationModel
    from egopose.infer.stepper import EstimationStepper
    from egopose.pipelines import default_model_dir
    from egopose.sim.features import StateLayout

    model = EstimationModel.load(default_model_dir())
    lay, H = StateLayout(humanoid.num_hinges), humanoid.num_hinges
    rng = np.random.default_rng(1)
    z = np.zeros(lay.size)
    z[lay.root_height] = 0.9
    z[lay.root_quat] = quat_from_axis_angle(np.array([0, 0, 1.0]), np.array(0.7))  # a turned root: frames differ
    z_next = z.copy()
    z_next[lay.hinge_pos] = rng.normal(0, 0.1, H)
    phi = np.zeros(model.policy.obs_dim - 2 * lay.size)
    a = rng.normal(0, 0.3, H + RFC_DIM)

    class Pushing:
        env = EnvConfig(residual_action=True, residual_force=0.5)
        obs_dim, path = model.policy.obs_dim, model.policy.path

        def act(self, obs):
            return a[None].copy()

        def value(self, obs):
            return np.ones(len(obs))

    for scale in (1.0, 0.0):
        st = EstimationStepper(model, policy=Pushing(), action_scale=scale)
        st.start(z, phi)
        q_root = st.env.qpos[0, 3:7].copy()
        sent = {}
        st.env.simulate = lambda targets, wrench=None, lead=None: sent.update(targets=targets[0].copy(), wrench=wrench)
        corr = st.advance(z_next, phi)
        assert corr.shape == (H,)
        np.testing.assert_allclose(sent["targets"], z_next[lay.hinge_pos] + scale * a[:H], atol=1e-12)
        u = scale * a[H:] * 0.5 * st.env._weight
        np.testing.assert_allclose(sent["wrench"][0], np.concatenate([quat_rotate(q_root, u[:3]), quat_rotate(q_root, u[3:])]),
                                   atol=1e-9)
        assert st.force_bw == pytest.approx(scale * 0.5 * np.linalg.norm(a[H:H + 3]))
