"""Estimation pieces: state <-> pose, guides in the environment, regressor training and cross-fitting,
warm start, BVH export of an estimate, E_key alignment."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.geometry import heading_angle
from egopose.sim.features import StateLayout, pose_from_state, state_vector


def test_pose_from_state_inverts_state_vector(embedded_dataset, humanoid):
    t = embedded_dataset.take(embedded_dataset.take_names[0])
    q, v = t.qpos[::25], t.qvel[::25]
    lay = StateLayout(humanoid.num_hinges)
    q2, v2 = pose_from_state(state_vector(q, v), lay, q[:, :2], heading_angle(q[:, 3:7]))
    np.testing.assert_allclose(q2[:, [0, 1, 2] + list(range(7, q.shape[1]))],
                               q[:, [0, 1, 2] + list(range(7, q.shape[1]))], atol=1e-9)
    same = np.abs(np.sum(q2[:, 3:7] * q[:, 3:7], axis=1))  # q and -q are one rotation
    np.testing.assert_allclose(same, 1.0, atol=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-8)


def _refs(embedded_dataset, humanoid, names):
    from egopose.sim.reference import load_references

    return load_references(embedded_dataset, names, humanoid)


def test_guides_extend_the_observation_and_set_the_residual_base(embedded_dataset, humanoid):
    from egopose.rl.estimation import ESTIMATION_ENV
    from egopose.sim.env import Guide, ImitationBatch

    names = embedded_dataset.take_names[:2]
    refs = _refs(embedded_dataset, humanoid, names)
    rng = np.random.default_rng(0)
    guides = [Guide(rng.normal(size=(r.num_frames, 7)), r.qpos[:, 7:] + 0.05) for r in refs]
    env = ImitationBatch(humanoid, refs, 3, ESTIMATION_ENV, seed=1, guides=guides)
    obs = env.reset()
    assert env.obs_dim == 115 + 7 and obs.shape == (3, 122)
    rows = env._rows(env.frame() + 1)
    np.testing.assert_array_equal(obs[:, 115:], np.concatenate([g.obs for g in guides])[rows])
    np.testing.assert_allclose(env.pd_targets(np.zeros((3, 52))), np.concatenate([g.base for g in guides])[rows])
    with pytest.raises(ValueError, match="one row per reference frame"):
        ImitationBatch(humanoid, refs, 1, ESTIMATION_ENV, guides=[Guide(g.obs[:-1], g.base) for g in guides])


def test_guided_pd_steers_to_the_guides_velocity_of_the_chosen_frame(embedded_dataset, humanoid):
    """``velocity_target`` with guides: the lead is (kd/kp)·F's hinge velocities of the target frame, or with
    ``velocity_target_step`` of the current frame (the step's own velocity, as for a reference)."""
    import dataclasses

    from egopose.rl.estimation import ESTIMATION_ENV
    from egopose.sim.env import Guide, ImitationBatch

    refs = _refs(embedded_dataset, humanoid, embedded_dataset.take_names[:2])
    lay = StateLayout(humanoid.num_hinges)
    rng = np.random.default_rng(1)
    guides = [Guide(rng.normal(size=(r.num_frames, 7)), r.qpos[:, 7:] + 0.05,
                    rng.normal(size=(r.num_frames, lay.size))) for r in refs]
    base = np.concatenate([g.base for g in guides])
    vel = np.concatenate([g.state for g in guides])[:, lay.hinge_vel]
    a = rng.normal(0, 0.05, (3, humanoid.num_hinges))
    for step in (False, True):
        cfg = dataclasses.replace(ESTIMATION_ENV, velocity_target=True, velocity_target_step=step)
        env = ImitationBatch(humanoid, refs, 3, cfg, seed=1, guides=guides)
        env.reset()
        nxt, now = env._rows(env.frame() + 1), env._rows(env.frame())
        np.testing.assert_allclose(env.pd_targets(a), base[nxt] + a + 0.1 * vel[now if step else nxt], atol=1e-12)


def test_regressor_training_is_deterministic_and_learns(tmp_path):
    from egopose.models.regressor import (RegressorConfig, RegressorTrainConfig, load_regressor, save_regressor,
                                          train_regressor)

    rng = np.random.default_rng(0)
    seqs = []
    for T in (60, 45):
        psi = rng.normal(size=(T, 8))
        z = np.stack([np.cumsum(psi[:, 0]) / 5, psi[:, 1] * 2 + 1, psi[:, 2] - psi[:, 3]], 1)
        seqs.append((psi, z))
    cfg = RegressorTrainConfig(steps=120, window=30, pad=5, batch=4, lr=3e-3, input_noise=0.0)
    mc = RegressorConfig(feature_dim=8, context_dim=16, hidden=(32,), state_dim=3)
    a = train_regressor(seqs, cfg, mc)
    b = train_regressor(seqs, cfg, mc)
    za, _ = a.predict(seqs[0][0])
    np.testing.assert_array_equal(za, b.predict(seqs[0][0])[0])
    import dataclasses

    untrained = train_regressor(seqs, dataclasses.replace(cfg, steps=0), mc)
    err = lambda f: np.mean([((f.predict(p)[0] - z) ** 2).sum(1).mean() for p, z in seqs])  # noqa: E731
    assert err(a) < 0.5 * err(untrained)
    save_regressor(tmp_path / "f", a)
    c = load_regressor(tmp_path / "f")
    zc, phic = c.predict(seqs[1][0])
    np.testing.assert_allclose(zc, a.predict(seqs[1][0])[0], atol=1e-6)
    assert phic.shape == (45, 16)


def test_fragments_score_inner_frames_except_at_take_borders():
    from egopose.models.regressor import _fragments, fold_pieces

    rng = np.random.default_rng(3)
    for k, lo, hi, a, b in _fragments([100, 30], 50, 10, rng, 200):
        T = (100, 30)[k]
        assert hi - lo == min(50, T) and 0 <= lo and hi <= T
        assert a == (0 if lo == 0 else lo + 10) and b == (T if hi == T else hi - 10)
    assert fold_pieces(10, 3) == [(0, 3), (3, 7), (7, 10)]


def test_crossfit_predicts_each_piece_with_a_model_that_did_not_see_it(monkeypatch):
    from egopose.models import regressor as R

    seen = []

    class Fake:
        def __init__(self, parts, val):
            self.parts = parts
            self.history = [{"step": 10, "val": 2.0 + len(seen)}, {"step": 20, "val": 1.0}]

        def predict(self, psi):
            # mark every frame this model trained on
            trained = np.zeros(len(psi))
            for p, _ in self.parts:
                for row in p:
                    trained[np.all(psi == row, axis=1)] = 1
            return np.repeat(trained[:, None], 2, 1), np.zeros((len(psi), 3), np.float32)

    def fake_train(parts, cfg, model_cfg=None, callback=None, val=()):
        seen.append(cfg.seed)
        trained = {r.tobytes() for p, _ in parts for r in p}
        assert val and not any(r.tobytes() in trained for p, _ in val for r in p)  # validates on unseen frames
        return Fake(parts, val)

    monkeypatch.setattr(R, "train_regressor", fake_train)
    rng = np.random.default_rng(0)
    seqs = [(rng.normal(size=(31, 4)), np.zeros((31, 2))), (rng.normal(size=(17, 4)), np.zeros((17, 2)))]
    out, curve = R.crossfit_predictions(seqs, folds=3)
    assert len(set(seen)) == 3 and curve == {10: 4.0, 20: 1.0}
    for z_hat, phi in out:
        assert (z_hat == 0).all() and phi.shape[1] == 3  # no frame was predicted by a model trained on it


def test_warm_start_keeps_the_source_policy_output(tmp_path, embedded_dataset):
    import dataclasses

    import torch

    from egopose.rl.estimation import ESTIMATION_ENV, guide_from_estimate
    from egopose.rl.guides import save_guides
    from egopose.rl.ppo import PPOConfig
    from egopose.rl.trainer import PPOTrainConfig, Trainer
    from egopose.rl.tracking import TRACKING_ENV

    names = embedded_dataset.take_names[:1]
    src = Trainer(PPOTrainConfig(dataset=str(embedded_dataset.path), takes=tuple(names), out=str(tmp_path / "src"),
                              iterations=1, steps_per_iter=64, num_workers=1, envs_per_worker=2, inline=True,
                              env=TRACKING_ENV, ppo=PPOConfig(epochs=1, minibatch=64)), progress=False)
    src.train()
    T = embedded_dataset.take(names[0]).num_frames
    rng = np.random.default_rng(0)
    z_hat = state_vector(embedded_dataset.take(names[0]).qpos, embedded_dataset.take(names[0]).qvel)
    g = guide_from_estimate(z_hat, rng.normal(size=(T, 6)).astype(np.float32), StateLayout(52))
    save_guides(tmp_path / "g.npz", {names[0]: g})
    dst = Trainer(PPOTrainConfig(dataset=str(embedded_dataset.path), takes=tuple(names), out=str(tmp_path / "dst"),
                              iterations=0, steps_per_iter=64, num_workers=1, envs_per_worker=2, inline=True,
                              env=ESTIMATION_ENV, guides=str(tmp_path / "g.npz"), init_from=str(tmp_path / "src"),
                              ppo=PPOConfig(action_std=0.1)),
                  progress=False)
    # σ is the new run's (not copied from the source), also when a run resumes with another σ
    np.testing.assert_allclose(src.policy.log_std.numpy(), 0.5 * np.log(0.1), rtol=1e-6)
    np.testing.assert_allclose(dst.policy.log_std.numpy(), np.log(0.1), rtol=1e-6)
    dst.save()
    again = Trainer(dataclasses.replace(dst.cfg, ppo=PPOConfig(action_std=0.2)), progress=False)
    np.testing.assert_allclose(again.policy.log_std.numpy(), np.log(0.2), rtol=1e-6)
    np.testing.assert_array_equal(again.policy.net[0].weight.detach().numpy(), dst.policy.net[0].weight.detach().numpy())
    x = torch.randn(5, 230 + 6)
    with torch.no_grad():
        np.testing.assert_allclose(dst.policy.net(x).numpy(), src.policy.net(x[:, :230]).numpy(), atol=1e-6)
        np.testing.assert_allclose(dst.value.net(x).numpy(), src.value.net(x[:, :230]).numpy(), atol=1e-6)
    np.testing.assert_allclose(dst.norm.mean[:230], src.norm.mean)
    np.testing.assert_allclose(dst.norm.mean[230:], g.obs[:, -6:].mean(0), rtol=1e-5, atol=1e-6)
    # the z-filter's count: capped at 2e5 (it re-adapts to the new task), or the source's with keep_normalizer
    src.norm.count = 5e6
    src.save()
    for keep, want in ((False, 2e5), (True, 5e6)):
        cfg = dataclasses.replace(dst.cfg, out=str(tmp_path / f"keep{keep}"), keep_normalizer=keep)
        assert Trainer(cfg, progress=False).norm.count == want


def test_estimate_bvh_reproduces_body_positions(tmp_path, embedded_dataset, humanoid):
    from egopose.infer.estimate import write_estimate_bvh
    from egopose.mocap.bvh import Z_UP_TO_Y_UP, bvh_to_motion, read_bvh

    q = embedded_dataset.take(embedded_dataset.take_names[0]).qpos[:12]
    write_estimate_bvh(tmp_path / "e.bvh", humanoid, q)
    mot = bvh_to_motion(read_bvh(tmp_path / "e.bvh"))
    want = humanoid.body_positions(q, humanoid.body_names) @ Z_UP_TO_Y_UP.T * 100.0
    assert mot.positions.shape == want.shape
    np.testing.assert_allclose(mot.positions, want, atol=1e-3)  # cm; file has 6 decimals


def test_align_root_to_moves_root_and_heading_only(embedded_dataset):
    from egopose.eval.experiments import align_root_to
    from egopose.eval.metrics import pose_angles

    q = embedded_dataset.take(embedded_dataset.take_names[0]).qpos[:40]
    other = embedded_dataset.take(embedded_dataset.take_names[1]).qpos[:40]
    a = align_root_to(q, other)
    np.testing.assert_allclose(a[:, :2], other[:, :2])
    np.testing.assert_allclose(heading_angle(a[:, 3:7]), heading_angle(other[:, 3:7]), atol=1e-9)
    np.testing.assert_allclose(pose_angles(a), pose_angles(q), atol=1e-9)


def test_episodes_can_start_in_the_estimate(embedded_dataset, humanoid):
    import dataclasses

    from egopose.rl.estimation import ESTIMATION_ENV, guide_from_estimate
    from egopose.sim.env import ImitationBatch

    names = embedded_dataset.take_names[:1]
    refs = _refs(embedded_dataset, humanoid, names)
    lay = StateLayout(humanoid.num_hinges)
    z_est = refs[0].state.copy()
    z_est[:, lay.hinge_pos] += 0.1  # an "estimate" that differs from the ground truth
    g = guide_from_estimate(z_est, np.zeros((len(z_est), 4), np.float32), lay)
    env = ImitationBatch(humanoid, refs, 2, dataclasses.replace(ESTIMATION_ENV, init_from_guide=1.0), guides=[g])
    env.reset()
    from egopose.sim.env import floor_penetration

    for i in range(2):
        s0 = env.start[i]
        z = state_vector(env.qpos[i], env.qvel[i])
        keep = np.ones(z.size, bool)
        keep[lay.root_height] = False
        np.testing.assert_allclose(z[keep], z_est[s0][keep], atol=1e-6)  # the estimate's state ...
        assert z[lay.root_height][0] >= z_est[s0][lay.root_height][0] - 1e-9  # ... raised out of the floor
        assert floor_penetration(env.m, env.data[i]) < 1e-6
        np.testing.assert_allclose(env.qpos[i, :2], refs[0].qpos[s0, :2])
    env0 = ImitationBatch(humanoid, refs, 2, ESTIMATION_ENV, guides=[g])
    env0.reset()
    np.testing.assert_allclose(env0.qpos[0], refs[0].qpos[env0.start[0]])


def test_starts_in_the_estimate_need_its_states(embedded_dataset, humanoid):
    """A guide without state estimates (a file from an older egopose) cannot silently fall back to
    ground-truth starts when starts in the estimate are asked for."""
    import dataclasses

    from egopose.rl.estimation import ESTIMATION_ENV, guide_from_estimate
    from egopose.sim.env import Guide, ImitationBatch

    refs = _refs(embedded_dataset, humanoid, embedded_dataset.take_names[:1])
    lay = StateLayout(humanoid.num_hinges)
    g = guide_from_estimate(refs[0].state.copy(), np.zeros((refs[0].num_frames, 4), np.float32), lay)
    cfg = dataclasses.replace(ESTIMATION_ENV, init_from_guide=0.5)
    with pytest.raises(ValueError, match="state estimate"):
        ImitationBatch(humanoid, refs, 1, cfg, guides=[Guide(g.obs, g.base)])
    with pytest.raises(ValueError, match="needs guides"):
        ImitationBatch(humanoid, refs, 1, cfg)
    ImitationBatch(humanoid, refs, 1, ESTIMATION_ENV, guides=[Guide(g.obs, g.base)])  # no such starts: fine


def test_leave_group_out_predicts_each_person_with_a_model_that_never_saw_them(monkeypatch):
    from egopose.models import regressor as R

    runs = []

    class Fake:
        def __init__(self, parts):
            self.parts = parts

        def predict(self, psi):
            # 1 on every frame this model trained on, so any leak shows
            trained = np.zeros(len(psi))
            for p, _ in self.parts:
                for row in p:
                    trained[np.all(psi == row, axis=1)] = 1
            return np.repeat(trained[:, None], 2, 1), np.full((len(psi), 3), len(runs), np.float32)

    def fake_train(parts, cfg, model_cfg=None, callback=None, val=()):
        assert not val  # no step is picked on the frames it will predict
        runs.append((cfg.seed, cfg.steps, len(parts)))
        return Fake(parts)

    monkeypatch.setattr(R, "train_regressor", fake_train)
    rng = np.random.default_rng(0)
    seqs = [(rng.normal(size=(n, 4)), np.zeros((n, 2))) for n in (31, 17, 12)]
    views = [[rng.normal(size=(31, 4))], [], []]           # take 0 in a second scene
    out = R.leave_group_out_predictions(seqs, ["b", "a", "b"], R.RegressorTrainConfig(steps=7, seed=2), views=views)
    # fold 0 holds out "a" (trains on takes 0, its view, and 2), fold 1 holds out "b" (trains on take 1)
    assert runs == [(2 + 101, 7, 3), (2 + 202, 7, 1)]
    for (z_hat, phi), fold in zip(out, (2, 1, 2)):
        assert (z_hat == 0).all()            # no take was predicted by a model that saw a frame of its group
        assert (phi == fold).all()           # ... and each by its own group's fold
    with pytest.raises(ValueError, match="at least two groups"):
        R.leave_group_out_predictions(seqs, ["a", "a", "a"])
    with pytest.raises(ValueError, match="group labels"):
        R.leave_group_out_predictions(seqs, ["a", "b"])


def test_context_map_recovers_an_affine_map_and_aligns_every_fold(monkeypatch):
    """fit_context_map finds W of dst = [src, 1] W exactly; with align_to, a fold whose φ are the full F's in other
    coordinates hands over the full F's φ on the frames it predicts (both cross-fits)."""
    from egopose.models import regressor as R

    rng = np.random.default_rng(1)
    A, b = rng.normal(size=(4, 3)), rng.normal(size=3)
    src = rng.normal(size=(50, 4))
    w = R.fit_context_map(src, src @ A + b, ridge=0.0)
    np.testing.assert_allclose(w, np.r_[A, b[None]], atol=1e-10)
    np.testing.assert_allclose(R.apply_context_map(src, w), src @ A + b, atol=1e-5)
    with pytest.raises(ValueError, match="same N"):
        R.fit_context_map(src, src[:10])

    M = rng.normal(size=(4, 4))

    class Fold:  # a fold's φ: its input; the full F's: the input in other coordinates
        history = []

        def predict(self, x):
            return np.zeros((len(x), 2)), x.astype(np.float32)

    monkeypatch.setattr(R, "train_regressor", lambda parts, cfg, model_cfg=None, callback=None, val=(): Fold())
    full = lambda x: (None, (x @ M + 1.0).astype(np.float32))  # noqa: E731
    seqs = [(rng.normal(size=(n, 4)), np.zeros((n, 2))) for n in (40, 30, 25)]
    for out in (R.leave_group_out_predictions(seqs, ["a", "b", "b"], align_to=full),
                R.crossfit_predictions(seqs, 3, align_to=full)[0]):
        for (x, _), (_, phi) in zip(seqs, out):
            np.testing.assert_allclose(phi, x @ M + 1.0, atol=0.02)  # the default ridge shrinks W by ~0.1 %
    plain = R.leave_group_out_predictions(seqs, ["a", "b", "b"])
    assert np.allclose(plain[0][1], seqs[0][0])  # without align_to the fold's own coordinates stay
