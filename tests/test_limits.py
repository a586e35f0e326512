"""Joint ranges from the mocap and self-collision (issue 14's levers, off by default): the range arithmetic by
hand, the stored ranges against the model and the data, the contact masks, and the env with both options on."""

from __future__ import annotations

import dataclasses
import shutil

import mujoco
import numpy as np
import pytest

from egopose.errors import InputError
from egopose.humanoid.ranges import hinge_ranges, outside, ranges_file, read_ranges
from egopose.rl.tracking import TRACKING_ENV, single_subject_takes
from egopose.sim.env import EnvConfig, ImitationBatch, pd_model
from egopose.sim.reference import load_references
from egopose.sim.variants import (collision_masks, rest_overlap_groups, self_penetration, with_joint_ranges,
                                  with_self_collision)

#: The cross-subject test people (CMU subjects 16 and 131): their takes never set a range.
TEST_PEOPLE = {"16", "131"}


def test_hinge_ranges_by_hand():
    a = np.array([[0.0, 1.0], [1.0, 3.0], [2.0, 5.0]])
    np.testing.assert_allclose(hinge_ranges(a, (0, 100), 0.5), [[-0.5, 2.5], [0.5, 5.5]])
    # numpy's linear interpolation between order statistics: the 25th percentile of (0, 1, 2) is 0.5
    np.testing.assert_allclose(hinge_ranges(a, (25, 75), 0.0), [[0.5, 1.5], [2.0, 4.0]])
    np.testing.assert_array_equal(outside(a, np.array([[0.5, 1.5], [0.0, 9.0]])), [True, False, True])
    np.testing.assert_array_equal(outside(a, np.array([[0.5, 1.5], [0.0, 4.0]]), hinges=[1]), [False, False, True])
    for bad in (np.zeros((0, 2)), np.array([[np.nan, 0.0]]), np.zeros(3)):
        with pytest.raises(ValueError):
            hinge_ranges(bad)
    with pytest.raises(ValueError):
        hinge_ranges(a, (60, 40))


def test_options_off_leave_the_model_as_it_is(humanoid):
    assert pd_model(humanoid) is humanoid.model
    assert pd_model(humanoid, "builder", "none", False) is humanoid.model
    cfg = EnvConfig()
    assert (cfg.joint_ranges, cfg.self_collision) == ("none", False)
    assert EnvConfig.from_dict({"gains": "builder"}) == cfg  # a checkpoint's config from before the options
    before = (humanoid.model.jnt_limited.copy(), humanoid.model.jnt_range.copy(),
              humanoid.model.geom_conaffinity.copy(), humanoid.model.body_conaffinity.copy())
    pd_model(humanoid, "authors", "data", True)
    after = (humanoid.model.jnt_limited, humanoid.model.jnt_range, humanoid.model.geom_conaffinity,
             humanoid.model.body_conaffinity)
    for x, y in zip(before, after):  # the humanoid's own model is untouched
        np.testing.assert_array_equal(x, y)
    for bad in ({"joint_ranges": "authors"}, {"self_collision": 1}):
        with pytest.raises(ValueError):
            EnvConfig(**bad)
    with pytest.raises(ValueError):
        pd_model(humanoid, joint_ranges="hand")


def test_stored_ranges_fit_the_model_and_the_data(humanoid, embedded_dataset):
    r = humanoid.data_ranges
    assert r.shape == (humanoid.num_hinges, 2) and (r[:, 0] < 0).all() and (r[:, 1] > 0).all()  # the rest pose is in
    m = pd_model(humanoid, joint_ranges="data")
    free = humanoid.model.jnt_limited[1:] == 0
    assert m.jnt_limited[1:].all()
    np.testing.assert_array_equal(m.jnt_range[1:][free], r[free])
    np.testing.assert_array_equal(m.jnt_range[1:][~free], humanoid.model.jnt_range[1:][~free])  # knees, elbows
    # the embedded people who are not test people (CMU 47, 56, 69, 77; none of them set the ranges) fit in them
    names = [n for n in embedded_dataset.take_names if embedded_dataset.entry(n)["subject"] not in TEST_PEOPLE]
    angles = np.concatenate([embedded_dataset.take(n).qpos[:, 7:] for n in names])
    assert not outside(angles, r, np.flatnonzero(free)).any()


def test_ranges_contain_the_training_takes(embedded_dataset):
    takes = [n for n in single_subject_takes(embedded_dataset, "train")
             if embedded_dataset.entry(n)["subject"] not in TEST_PEOPLE]
    angles = np.concatenate([embedded_dataset.take(n).qpos[:, 7:] for n in takes])
    assert not outside(angles, hinge_ranges(angles, (0, 100), 0.0)).any()
    r = hinge_ranges(angles)  # the defaults: 0.01-99.99 % and 10° more
    per_hinge = ((angles < r[:, 0]) | (angles > r[:, 1])).mean(axis=0)
    assert per_hinge.max() <= 2e-4 + 1 / len(angles)


def test_ranges_of_another_model_are_refused(humanoid, tmp_path):
    model = tmp_path / "humanoid_cmu.xml"
    model.write_text(open(humanoid.path).read().replace("egopose_humanoid_cmu", "renamed"))
    names = [h.name for h in humanoid.hinges]
    with pytest.raises(InputError, match="missing"):
        read_ranges(model, names)
    shutil.copy(ranges_file(humanoid.path), ranges_file(model))
    with pytest.raises(InputError, match="another model"):
        read_ranges(model, names)


def test_a_hinge_beyond_its_range_meets_the_limit(humanoid):
    ranges = np.tile([-0.5, 0.5], (humanoid.num_hinges, 1))
    m = with_joint_ranges(humanoid.model, ranges)
    j = next(h for h in humanoid.hinges if h.name == "thorax_x")
    for model, limited in ((humanoid.model, False), (m, True)):
        d = mujoco.MjData(model)
        d.qpos[:] = model.qpos0
        d.qpos[2] += 1.0
        d.qpos[j.qpos_addr] = 0.8
        mujoco.mj_forward(model, d)
        rows = d.efc_type[:d.nefc] == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT
        assert rows.any() == limited


def test_collision_masks_by_hand():
    other, groups, floor = collision_masks(2)
    assert other == (1, 0b111) and groups == [(0b010, 0b101), (0b100, 0b011)] and floor == 0b110

    def collide(a, b):
        return bool((a[0] & b[1]) | (b[0] & a[1]))

    floor_masks = (0, 1 | floor)
    assert collide(other, other) and collide(other, groups[0]) and collide(groups[0], groups[1])
    assert not collide(groups[0], groups[0]) and not collide(groups[1], groups[1])
    assert all(collide(floor_masks, g) for g in [other] + groups)


def test_rest_pose_overlaps_are_the_shoulder_girdle(humanoid):
    groups = rest_overlap_groups(humanoid.model)
    assert [sorted(humanoid.model.body(b).name for b in g) for g in groups] == [["lclavicle", "lowerneck", "rclavicle"]]
    m = with_self_collision(humanoid.model)
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    mujoco.mj_forward(m, d)
    assert self_penetration(m, d) == 0.0


def _crossed_legs(humanoid):
    q = humanoid.model.qpos0.copy()
    q[2] += 1.0  # in the air: no floor contacts
    for name, angle in (("lfemur_x", -0.6), ("rfemur_x", 0.6)):  # each thigh swung across the other
        q[next(h.qpos_addr for h in humanoid.hinges if h.name == name)] = angle
    return q


def test_crossed_legs_touch_only_with_self_collision(humanoid):
    for self_collision in (False, True):
        m = pd_model(humanoid, self_collision=self_collision)
        d = mujoco.MjData(m)
        d.qpos[:] = _crossed_legs(humanoid)
        mujoco.mj_forward(m, d)
        pairs = {tuple(sorted((m.body(m.geom_bodyid[c.geom1]).name, m.body(m.geom_bodyid[c.geom2]).name)))
                 for c in d.contact[:d.ncon]}
        assert all("world" not in p for p in pairs)
        if self_collision:
            assert pairs and all(a[0] in "lr" and b[0] in "lr" and a[0] != b[0] for a, b in pairs)  # left meets right
            assert self_penetration(m, d) > 0
        else:
            assert not pairs


def test_a_reference_step_with_both_options_stays_finite(humanoid, embedded_dataset):
    refs = load_references(embedded_dataset, embedded_dataset.take_names[:1], humanoid)
    cfg = dataclasses.replace(TRACKING_ENV, joint_ranges="data", self_collision=True, horizon=30)
    env = ImitationBatch(humanoid, refs, 1, cfg)
    assert env.m is not humanoid.model and env.m.jnt_limited[1:].all()
    env.reset_env(0, take=0, start=0)
    obs = env.observe()
    for _ in range(30):
        obs, r, term, trunc, _ = env.step(np.zeros((1, humanoid.num_hinges)))
        assert np.isfinite(obs).all() and np.isfinite(r).all()
    assert np.isfinite(env.qpos).all() and np.isfinite(env.qvel).all()


def test_train_tracker_passes_the_options_on(monkeypatch, tmp_path):
    from egopose import cli, pipelines

    seen = {}
    monkeypatch.setattr(pipelines, "train_tracker", lambda *a, **k: seen.update(k))
    out = str(tmp_path / "run")
    for argv, want in (([], ("none", False, False)),
                       (["--joint-ranges", "data", "--self-collision", "--pd-interpolate"], ("data", True, True))):
        assert cli.main(["train", "tracker", "--out", out] + argv) == 0
        assert (seen["joint_ranges"], seen["self_collision"], seen["pd_interpolate"]) == want
    monkeypatch.setattr(pipelines, "train_estimator", lambda *a, **k: seen.update(k))
    for argv, want in (([], False), (["--pd-interpolate"], True)):
        assert cli.main(["train", "estimator", "--out", out] + argv) == 0
        assert seen["pd_interpolate"] == want
