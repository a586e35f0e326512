"""The simulation: rewards by hand (Eq. 2-7), PD torques (Eq. 1), heading-frame invariance, determinism."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from egopose.geometry import quat_from_axis_angle, quat_mul, quat_rotate
from egopose.sim import rewards as R
from egopose.sim.env import EnvConfig, ImitationBatch, inference_env_config
from egopose.sim.features import StateLayout, end_effector_vectors, state_vector
from egopose.sim.reference import load_references

I = np.array([1.0, 0, 0, 0])


def aa(axis, angle):
    return quat_from_axis_angle(np.array(axis, float), np.array(angle))


def test_reward_terms_by_hand():
    q = np.stack([aa([1, 0, 0], 0.3), aa([0, 1, 0], 0.4), I])
    assert R.pose_reward(q, np.stack([I, I, I])) == pytest.approx(np.exp(-2 * (0.09 + 0.16)))
    ee = np.array([[0.1, 0, 0], [0, 0.2, 0]])
    assert R.end_effector_reward(ee, np.zeros((2, 3))) == pytest.approx(np.exp(-20 * (0.01 + 0.04)))
    assert R.root_pose_reward(np.array(1.0), np.array(0.9), aa([0, 1, 0], 0.05), I) == pytest.approx(
        np.exp(-300 * (0.01 + 0.0025)))
    assert R.root_velocity_reward(np.array([1.0, 0, 0]), np.zeros(3), np.array([0, 0, 2.0]), np.zeros(3)) == \
        pytest.approx(np.exp(-1 - 0.1 * 4))
    terms = {"pose": 1.0, "end_effector": 0.5, "root_pose": 0.2, "root_velocity": 0.1}
    assert R.total_reward(terms, R.RewardWeights()) == pytest.approx(0.5 + 0.15 + 0.02 + 0.01)
    assert R.total_reward(terms, R.RewardWeights(0.3, 0.5, 0.1, 0.1)) == pytest.approx(0.3 + 0.25 + 0.02 + 0.01)
    np.testing.assert_allclose(R.decay_factor(np.array([0, 45, 90]), 90), [1.0, 0.5, 0.0])
    # the relative quaternion's angle is symmetric and ignores the sign of q
    a, b = aa([0, 0, 1], 0.7), aa([1, 1, 0], -0.2)
    assert R.quat_diff_angle(a, b) == pytest.approx(R.quat_diff_angle(b, -a))


def test_pd_torque_is_equation_1(humanoid):
    m = humanoid.model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    d.qpos[:] = m.qpos0
    d.qpos[7:] += rng.normal(0, 0.5, m.nq - 7)
    d.qvel[:] = rng.normal(0, 2.0, m.nv)
    a = rng.normal(0, 1.0, m.nu)
    d.ctrl[:] = a
    mujoco.mj_forward(m, d)
    tau = humanoid.kp * (a - d.qpos[7:]) - humanoid.kd * d.qvel[6:]
    np.testing.assert_allclose(d.actuator_force, np.clip(tau, -humanoid.torque_limit, humanoid.torque_limit),
                               atol=1e-9)
    assert (np.abs(tau) > humanoid.torque_limit).any()  # the example exercises the limits too
    # actuators drive the hinges one to one, in hinge order
    assert [m.actuator(i).name for i in range(m.nu)] == [h.name for h in humanoid.hinges]


def test_state_is_heading_and_position_invariant(humanoid, embedded_dataset):
    t = embedded_dataset.take(embedded_dataset.take_names[0])
    qpos, qvel = t.qpos[100].copy(), t.qvel[100].copy()
    z = state_vector(qpos, qvel)
    yaw = aa([0, 0, 1], 1.234)
    q2, v2 = qpos.copy(), qvel.copy()
    q2[:3] = quat_rotate(yaw, qpos[:3]) + np.array([3.0, -2.0, 0.0])
    q2[3:7] = quat_mul(yaw, qpos[3:7])
    v2[:3] = quat_rotate(yaw, qvel[:3])  # world linear velocity turns; body angular velocity does not
    np.testing.assert_allclose(state_vector(q2, v2), z, atol=1e-10)
    lay = StateLayout(humanoid.num_hinges)
    assert lay.size == z.size == 115
    np.testing.assert_allclose(z[lay.hinge_pos], qpos[7:])
    # end-effector vectors too
    d = mujoco.MjData(humanoid.model)
    out = []
    for q in (qpos, q2):
        d.qpos[:] = q
        mujoco.mj_kinematics(humanoid.model, d)
        out.append(end_effector_vectors(d.xpos, humanoid.body_id("root"), list(humanoid.end_effectors.values()),
                                        q[3:7]))
    np.testing.assert_allclose(out[0], out[1], atol=1e-10)


@pytest.fixture(scope="module")
def refs(humanoid, embedded_dataset):
    return load_references(embedded_dataset, embedded_dataset.take_names[:4], humanoid)


def test_env_is_deterministic(humanoid, refs):
    def run(seed):
        env = ImitationBatch(humanoid, refs, 3, EnvConfig(residual_action=True), seed=seed)
        obs = [env.reset()]
        rng = np.random.default_rng(5)
        rews = []
        for _ in range(20):
            o, r, *_ = env.step(rng.normal(0, 0.1, (3, env.action_dim)))
            obs.append(o)
            rews.append(r)
        return np.array(obs), np.array(rews)

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_reference_start_scores_full_reward(humanoid, refs):
    """At the reference state itself every term is 1 (up to the velocity terms' finite differences)."""
    env = ImitationBatch(humanoid, refs, 1, EnvConfig(), seed=0)
    env.reset_env(0, take=0, start=50)
    terms = env.reward_terms()
    for k in ("pose", "end_effector", "root_pose"):
        assert terms[k][0] == pytest.approx(1.0, abs=1e-9)


def test_lift_raises_a_sunken_state_out_of_the_floor_only(humanoid, refs):
    from egopose.sim.env import floor_penetration

    env = ImitationBatch(humanoid, refs, 1, EnvConfig(), seed=0)
    env.reset_env(0, take=0, start=10)
    q = env.qpos[0].copy()
    v = env.qvel[0].copy()
    sunk = q.copy()
    sunk[2] -= 0.04  # 4 cm into the floor, as F's estimates typically are
    env._set_state(0, sunk, v)
    deep = floor_penetration(env.m, env.data[0])
    assert deep > 0.03
    env._set_state(0, sunk, v, lift=True)
    assert floor_penetration(env.m, env.data[0]) < 1e-6
    assert env.qpos[0, 2] == pytest.approx(sunk[2] + deep)
    np.testing.assert_array_equal(np.delete(env.qpos[0], 2), np.delete(sunk, 2))  # only the height moved
    np.testing.assert_array_equal(env.qvel[0], v)
    high = q.copy()
    high[2] += 0.05  # in the air: left as it is
    env._set_state(0, high, v, lift=True)
    assert env.qpos[0, 2] == high[2]


def test_velocity_target_is_pd_with_the_references_velocity(humanoid, refs):
    """With ``velocity_target`` the actuators apply τ = kp(a − q) + kd(q̇* − q̇), q̇* the next reference frame's
    hinge velocities (clipped to the same limits), through a ctrl offset of (kd/kp)·q̇*."""
    lay = StateLayout(humanoid.num_hinges)
    env = ImitationBatch(humanoid, refs, 1, EnvConfig(residual_action=True, velocity_target=True), seed=0)
    env.reset_env(0, take=0, start=40)
    a = np.random.default_rng(3).normal(0, 0.05, (1, humanoid.num_hinges))
    ctrl = env.pd_targets(a)[0]
    row = env._rows(env.frame() + 1)[0]
    q_ref, v_ref = env._ref["qpos"][row, 7:], env._ref["state"][row][lay.hinge_vel]
    np.testing.assert_allclose(env.kd_over_kp, 0.1)  # the builder's kd = 0.1 kp
    np.testing.assert_allclose(ctrl, q_ref + a[0] + 0.1 * v_ref, atol=1e-12)
    d = env.data[0]
    d.ctrl[:] = ctrl
    mujoco.mj_forward(env.m, d)
    tau = humanoid.kp * (q_ref + a[0] - d.qpos[7:]) + humanoid.kd * (v_ref - d.qvel[6:])
    np.testing.assert_allclose(d.actuator_force, np.clip(tau, -humanoid.torque_limit, humanoid.torque_limit),
                               atol=1e-8)
    off = ImitationBatch(humanoid, refs, 1, EnvConfig(residual_action=True), seed=0)
    off.reset_env(0, take=0, start=40)
    np.testing.assert_allclose(off.pd_targets(a)[0], q_ref + a[0], atol=1e-12)
    assert not off.velocity_lead(v_ref).any()
    with pytest.raises(ValueError, match="residual_action"):
        EnvConfig(velocity_target=True)


def test_velocity_target_removes_the_damping_lag(humanoid, refs):
    """Following a moving reference with zero action, the hinges trail it by about (kd/kp)·q̇ under the paper's PD
    law; with the target velocity they follow it more closely (the first 8 steps of a walk, before any fall)."""
    lay = StateLayout(humanoid.num_hinges)

    def error(velocity_target):
        env = ImitationBatch(humanoid, refs, 1, EnvConfig(residual_action=True, velocity_target=velocity_target),
                             seed=0)
        env.reset_env(0, take=0, start=60)
        errs = []
        for _ in range(8):
            env.step(np.zeros((1, humanoid.num_hinges)))
            row = env._rows(env.frame())[0]
            errs.append(np.linalg.norm(env.qpos[0, 7:] - env._ref["state"][row][lay.hinge_pos]))
        return float(np.mean(errs))

    plain, lead = error(False), error(True)
    assert lead < 0.85 * plain, (plain, lead)


def test_velocity_target_step_steers_to_the_velocity_into_the_target_frame(humanoid, refs):
    """With ``velocity_target_step`` q̇* is the current frame's forward-difference velocity — the step's own, from
    frame f − 1 to the target f — not the target frame's (onward from f); the pose target is unchanged."""
    lay = StateLayout(humanoid.num_hinges)
    env = ImitationBatch(humanoid, refs, 1, EnvConfig(residual_action=True, velocity_target=True,
                                                      velocity_target_step=True), seed=0)
    env.reset_env(0, take=0, start=40)
    a = np.random.default_rng(4).normal(0, 0.05, (1, humanoid.num_hinges))
    now, nxt = env._rows(env.frame())[0], env._rows(env.frame() + 1)[0]
    q_ref, v_step = env._ref["qpos"][nxt, 7:], env._ref["state"][now][lay.hinge_vel]
    np.testing.assert_allclose(v_step, (q_ref - env._ref["qpos"][now, 7:]) * 30.0, atol=1e-9)
    np.testing.assert_allclose(env.pd_targets(a)[0], q_ref + a[0] + 0.1 * v_step, atol=1e-12)
    with pytest.raises(ValueError, match="velocity_target_step"):
        EnvConfig(residual_action=True, velocity_target_step=True)


def test_the_steps_velocity_keeps_the_humanoid_on_the_target_frame(humanoid, refs):
    """Zero action, the first 8 steps of a walk from three start frames: steering to the step's velocity puts the
    hinges nearer the target frame than steering to the target frame's own (onward) velocity, and than the paper's
    PD law; and nearer the target than the frame after it."""
    def errors(**kw):
        e = {d: [] for d in (0, 1)}
        env = ImitationBatch(humanoid, refs, 1, EnvConfig(residual_action=True, **kw), seed=0)
        for start in (20, 60, 100):
            env.reset_env(0, take=0, start=start)
            for _ in range(8):
                env.step(np.zeros((1, humanoid.num_hinges)))
                for d in e:
                    e[d].append(np.linalg.norm(env.qpos[0, 7:] - env._ref["qpos"][env._rows(env.frame() + d)[0], 7:]))
        return {d: float(np.mean(v)) for d, v in e.items()}

    plain, onward = errors(), errors(velocity_target=True)
    step = errors(velocity_target=True, velocity_target_step=True)
    assert step[0] < 0.85 * onward[0] and onward[0] < plain[0], (plain, onward, step)
    assert step[0] < step[1], step


def test_pd_interpolate_moves_the_pose_target_linearly_within_the_step(humanoid, refs):
    """With ``pd_interpolate`` the first step after a state is set holds its targets (as without it); later steps
    move the pose part of the ctrl from the last step's pose targets to this one's over the substeps and add this
    step's velocity lead whole: the same physics as stepping a copy of the state substep by substep with those ctrls
    by hand, and not the held targets' physics."""
    H = humanoid.num_hinges
    cfg = EnvConfig(residual_action=True, velocity_target=True, velocity_target_step=True)
    rng = np.random.default_rng(5)
    a1, a2 = rng.normal(0, 0.05, (1, H)), rng.normal(0, 0.05, (1, H))
    held = ImitationBatch(humanoid, refs, 1, cfg, seed=0)
    moved = ImitationBatch(humanoid, refs, 1, dataclasses.replace(cfg, pd_interpolate=True), seed=0)
    for env in (held, moved):
        env.reset_env(0, take=0, start=40)
    lead1 = moved.target_lead()[0]
    for env in (held, moved):
        env.step(a1)
    np.testing.assert_allclose(moved.qpos, held.qpos, atol=1e-9)  # the first step: held (up to rounding)
    p1 = moved.last_pose_targets[0].copy()
    np.testing.assert_allclose(p1 + lead1, held.data[0].ctrl, atol=1e-12)
    d = mujoco.MjData(moved.m)                              # by hand, from the state after step 1
    d.qpos[:], d.qvel[:] = moved.data[0].qpos, moved.data[0].qvel
    mujoco.mj_forward(moved.m, d)
    t2, lead2 = moved.pd_targets(a2)[0], moved.target_lead()[0]
    assert np.abs(lead2).max() > 1e-3 and np.abs(lead2 - lead1).max() > 1e-4  # a lead that changes between steps
    K = cfg.substeps
    for k in range(1, K + 1):
        d.ctrl[:] = p1 + k / K * (t2 - lead2 - p1) + lead2
        mujoco.mj_step(moved.m, d)
    for env in (held, moved):
        env.step(a2)
    np.testing.assert_allclose(moved.qpos[0], d.qpos, atol=1e-12)
    np.testing.assert_allclose(moved.data[0].ctrl, t2, atol=1e-12)  # the last substep's ctrl is the target itself
    assert np.abs(moved.qpos[0] - held.qpos[0]).max() > 1e-4
    moved.reset_env(0, take=0, start=40)                    # a state set: the next step holds again
    assert np.isnan(moved.last_pose_targets).all()
    assert inference_env_config(moved.cfg).pd_interpolate and not inference_env_config(held.cfg).pd_interpolate
    with pytest.raises(ValueError, match="pd_interpolate"):
        EnvConfig(actuation="torque", pd_interpolate=True)


def test_fall_terminates(humanoid, refs):
    env = ImitationBatch(humanoid, refs, 1, EnvConfig(), seed=0)
    env.reset_env(0, take=0, start=10)
    q = env.qpos[0].copy()
    q[2] = 0.15  # lying on the floor
    q[3:7] = aa([0, 1, 0], np.pi / 2)
    env._set_state(0, q, np.zeros(humanoid.nv))
    assert env.fallen()[0]
    _, _, term, trunc, _ = env.step(np.zeros((1, env.action_dim)))
    assert term[0] and not trunc[0]


def test_gymnasium_api(embedded_dataset):
    env = gym.make("egopose/Imitation-v0", dataset=str(embedded_dataset.path),
                   takes=embedded_dataset.take_names[:2])
    obs, _ = env.reset(seed=3)
    assert obs.shape == env.observation_space.shape
    obs, r, term, trunc, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert 0.0 <= r <= 1.0 and set(info["terms"]) == set(R.TERMS)
    env.close()
