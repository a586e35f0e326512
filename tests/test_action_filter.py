"""The low-pass on the policy's correction (``EnvConfig.action_filter``; not in the paper): by hand, in the env's
physics, across resets, at inference and through the CLI."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from egopose.sim.env import EnvConfig, ImitationBatch, action_filter_alpha, inference_env_config, low_pass_action
from egopose.sim.reference import load_references


@pytest.fixture(scope="module")
def refs(embedded_dataset, humanoid):
    return load_references(embedded_dataset, embedded_dataset.take_names[:1], humanoid)


def test_low_pass_by_hand():
    prev = np.array([[1.0, 2.0], [1.0, 2.0]])
    a = np.array([[3.0, -4.0], [3.0, -4.0]])
    out = low_pass_action(prev, a, 0.25, np.array([False, True]))
    np.testing.assert_allclose(out[0], [0.25 * 1 + 0.75 * 3, 0.25 * 2 - 0.75 * 4])
    np.testing.assert_array_equal(out[1], a[1])  # a fresh env applies the action itself


def test_the_config_is_checked():
    for bad in (1.0, -0.1, float("nan"), True):
        with pytest.raises(ValueError, match="action_filter"):
            EnvConfig(residual_action=True, action_filter=bad)
    assert EnvConfig(action_filter=0.5).action_filter == 0.5  # an absolute policy: the PD target is low-passed
    assert inference_env_config(EnvConfig(residual_action=True, action_filter=0.5)).action_filter == 0.5
    assert inference_env_config(EnvConfig()).action_filter == 0.0


def test_the_legs_and_the_upper_body(humanoid):
    """``Humanoid.leg_hinges`` marks the hinges of thighs, shins and feet (14 of the default humanoid's 52: 3 + 1 + 3
    per side); ``action_filter_upper`` sets the α of every other hinge, the legs keeping ``action_filter``'s;
    unset, every hinge has ``action_filter``'s; inference keeps it; a bad value is refused."""
    legs = humanoid.leg_hinges
    assert legs.shape == (humanoid.num_hinges,) and legs.sum() == 14 and humanoid.num_hinges == 52
    roles = [humanoid.role(h.body) for h in humanoid.hinges]
    assert {r for r, leg in zip(roles, legs) if leg} == {"thigh_l", "thigh_r", "shin_l", "shin_r", "foot_l", "foot_r"}
    assert not any(r.startswith(("thigh", "shin", "foot")) for r, leg in zip(roles, legs) if not leg)
    np.testing.assert_array_equal(action_filter_alpha(humanoid, EnvConfig(action_filter=0.5)), np.full(52, 0.5))
    both = action_filter_alpha(humanoid, EnvConfig(action_filter=0.5, action_filter_upper=0.9))
    np.testing.assert_array_equal(both, np.where(legs, 0.5, 0.9))
    upper_only = action_filter_alpha(humanoid, EnvConfig(action_filter_upper=0.8))
    np.testing.assert_array_equal(upper_only, np.where(legs, 0.0, 0.8))
    assert inference_env_config(EnvConfig(action_filter=0.5, action_filter_upper=0.9)).action_filter_upper == 0.9
    assert inference_env_config(EnvConfig()).action_filter_upper is None
    for bad in (1.0, -0.1, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="action_filter_upper"):
            EnvConfig(action_filter_upper=bad)


def test_the_upper_body_low_pass_by_hand(humanoid, refs):
    """α = 0.3 on the legs and 0.8 elsewhere: after two steps every hinge's applied action is its own α's mix of
    the two actions (by hand), and the state is the plain env's given those targets."""
    rng = np.random.default_rng(2)
    acts = rng.normal(0, 0.2, (2, 1, humanoid.num_hinges))
    cfg = EnvConfig(obs_reference=False, residual_action=True, action_filter=0.3, action_filter_upper=0.8)
    f = ImitationBatch(humanoid, refs, 1, cfg, seed=0)
    f.reset_env(0, take=0, start=40)
    plain = _pair(humanoid, refs, 0.0)
    alpha = np.where(humanoid.leg_hinges, 0.3, 0.8)
    second = alpha * acts[0] + (1 - alpha) * acts[1]
    legs = humanoid.leg_hinges
    np.testing.assert_allclose(second[0, legs], 0.3 * acts[0, 0, legs] + 0.7 * acts[1, 0, legs])
    np.testing.assert_allclose(second[0, ~legs], 0.8 * acts[0, 0, ~legs] + 0.2 * acts[1, 0, ~legs])
    for a, b in zip(acts, [acts[0], second]):
        f.step(a)
        plain.step(b)
        np.testing.assert_allclose(f.applied, b, atol=1e-12)
    np.testing.assert_array_equal(f.qpos, plain.qpos)


def _pair(humanoid, refs, alpha, residual=True):
    cfg = EnvConfig(obs_reference=False, residual_action=residual, action_filter=alpha)
    env = ImitationBatch(humanoid, refs, 1, cfg, seed=0)
    env.reset_env(0, take=0, start=40)
    return env


@pytest.mark.parametrize("residual", [True, False], ids=["correction", "pd-target"])
def test_the_filtered_env_is_the_plain_env_given_the_filtered_actions(humanoid, refs, residual):
    """Actions a1, a2, a3 through a filter of α = 0.6 reach exactly the state of an unfiltered env given a1,
    0.6 a1 + 0.4 a2, 0.6 (0.6 a1 + 0.4 a2) + 0.4 a3 — a residual policy's corrections or an absolute policy's PD
    targets alike; after a reset the filter starts again from the action."""
    rng = np.random.default_rng(1)
    acts = rng.normal(0, 0.2, (3, 1, humanoid.num_hinges))
    if not residual:  # absolute targets: near the reference pose, so the humanoid does something sensible
        acts = acts + refs[0].qpos[41, 7:]
    f, plain = _pair(humanoid, refs, 0.6, residual), _pair(humanoid, refs, 0.0, residual)
    applied = [acts[0]]
    for a in acts[1:]:
        applied.append(0.6 * applied[-1] + 0.4 * a)
    for a, b in zip(acts, applied):
        f.step(a)
        plain.step(b)
        np.testing.assert_allclose(f.applied, b, atol=1e-12)
    np.testing.assert_array_equal(f.qpos, plain.qpos)
    np.testing.assert_array_equal(f.qvel, plain.qvel)
    assert not np.allclose(applied[2], acts[2])  # the filter did something
    f.reset_env(0, take=0, start=40)
    f.step(acts[2])
    np.testing.assert_array_equal(f.applied, acts[2])


def test_estimation_inference_applies_the_trained_filter(humanoid):
    """A policy trained with α = 0.5 is simulated with it: the second step's correction is the mean of the
    policy's two actions; a fail-safe reset (the state set again) restarts the filter."""
    from egopose.infer.estimate import EstimationModel
    from egopose.infer.stepper import EstimationStepper
    from egopose.pipelines import default_model_dir
    from egopose.sim.features import StateLayout

    model = EstimationModel.load(default_model_dir())
    lay = StateLayout(humanoid.num_hinges)
    z = np.zeros(lay.size)
    z[lay.root_height], z[lay.root_quat] = 0.9, (1.0, 0.0, 0.0, 0.0)
    phi = np.zeros(model.policy.obs_dim - 2 * lay.size)
    policy = copy.copy(model.policy)
    policy.env = dataclasses.replace(model.policy.env or EnvConfig(), residual_action=True, action_filter=0.5)
    outs = iter([np.full((1, humanoid.num_hinges), 0.2), np.full((1, humanoid.num_hinges), -0.1),
                 np.full((1, humanoid.num_hinges), 0.3)])
    policy.act = lambda obs: next(outs)
    st = EstimationStepper(model, policy=policy)
    st.start(z, phi)
    np.testing.assert_allclose(st.advance(z, phi), 0.2)
    np.testing.assert_allclose(st.advance(z, phi), 0.5 * 0.2 + 0.5 * -0.1)
    st.env.reset_to(0, st.qpos, st.qvel)
    np.testing.assert_allclose(st.advance(z, phi), 0.3)


def test_train_estimator_passes_the_filter(monkeypatch, tmp_path):
    import egopose.pipelines as P
    from egopose.cli import main

    seen = []
    monkeypatch.setattr(P, "train_estimator", lambda *a, **k: seen.append(k["action_filter"]))
    assert main(["train", "estimator", "--out", str(tmp_path), "--action-filter", "0.5"]) in (0, None)
    assert main(["train", "estimator", "--out", str(tmp_path)]) in (0, None)
    assert seen == [0.5, 0.0]
    with pytest.raises(SystemExit):
        main(["train", "estimator", "--out", str(tmp_path), "--action-filter", "1"])
