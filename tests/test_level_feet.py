"""Levelled stance feet (``egopose data build --level-feet``): retargeted feet stand on an edge or their toes
until each is turned by the constant rotation that makes its sole flat on average where it stands."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.geometry import continuous_euler, euler_to_quat, quat_angle, quat_conj, quat_from_axis_angle, quat_mul
from egopose.humanoid.retarget import (MAX_PENETRATION, euler_order, level_stance_feet, retarget,
                                       sole_up_in_foot_frames, stance_frames)


def _stance_tilt_deg(h, qpos) -> np.ndarray:
    """Each foot's mean angle (deg) between its sole normal and the world's up over its standing frames. (2,)"""
    st = stance_frames(h, qpos)
    up = sole_up_in_foot_frames(h, qpos)
    return np.array([np.degrees(np.arccos(np.clip(up[st[:, k], k, 2], -1, 1))).mean() for k in range(2)])


def _foot_world_quats(h, qpos, body):
    import mujoco

    d = h.make_data()
    out = []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(h.model, d)
        out.append(d.xquat[h.body_id(body)].copy())
    return np.array(out)


@pytest.fixture(scope="module")
def walk(embedded_refs):
    """The first embedded clip of CMU subject 16 (walking) with 100 frames or more, as retargeted."""
    return next(r.qpos for m, r in embedded_refs if m.subject == "16" and r.num_frames >= 100)


def test_levelling_flattens_standing_soles_and_touches_nothing_else(humanoid, walk):
    h = humanoid
    before = _stance_tilt_deg(h, walk)
    q, turned = level_stance_feet(h, walk)
    after = _stance_tilt_deg(h, q)
    assert (before > 15).all(), before           # the retargeted walk stands on the feet's edges
    assert (after < 8).all() and (after < before - 10).all(), (before, after)
    assert set(turned) == {h.body_by_role["foot_l"], h.body_by_role["foot_r"]}
    assert all(10 < v < 40 for v in turned.values()), turned
    feet = {x.qpos_addr for b in turned for x in h.hinges_of(b)}
    others = [a for a in range(7, h.nq) if a not in feet]
    np.testing.assert_array_equal(q[:, others], walk[:, others])   # every other hinge as it was
    np.testing.assert_array_equal(q[:, :2], walk[:, :2])           # and the root, but for its height
    np.testing.assert_array_equal(q[:, 3:7], walk[:, 3:7])
    assert h.lowest_points(q).min() >= -MAX_PENETRATION - 1e-9     # grounded again
    # each foot turned by one constant rotation in its own frame: its rotation from frame to frame is the same
    for b in turned:
        g0, g1 = _foot_world_quats(h, walk, b), _foot_world_quats(h, q, b)
        step0 = quat_angle(quat_mul(quat_conj(g0[:-1]), g0[1:]))
        step1 = quat_angle(quat_mul(quat_conj(g1[:-1]), g1[1:]))
        np.testing.assert_allclose(step1, step0, atol=1e-7)
        off = quat_mul(quat_conj(g0), g1)                           # the turn, per frame: constant
        assert quat_angle(quat_mul(quat_conj(off[:1]), off)).max() < 1e-7
        assert np.degrees(quat_angle(off[0])) == pytest.approx(turned[b], abs=1e-6)


def test_levelling_does_not_depend_on_how_the_foot_bone_was_calibrated(humanoid, walk):
    """A foot turned by any constant rotation (another rig's foot bone) levels to the same sole."""
    h = humanoid
    q_ref, _ = level_stance_feet(h, walk)
    body = h.body_by_role["foot_l"]
    hs = h.hinges_of(body)
    order = euler_order(hs)
    addr = [x.qpos_addr for x in hs]
    off = quat_from_axis_angle(np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]), np.array(0.45))
    tilted = walk.copy()
    tilted[:, addr] = continuous_euler(quat_mul(euler_to_quat(walk[:, addr], order),
                                                np.broadcast_to(off, (len(walk), 4))), order)
    assert _stance_tilt_deg(h, tilted)[0] > _stance_tilt_deg(h, walk)[0] + 5
    q, _ = level_stance_feet(h, tilted)
    up_ref = sole_up_in_foot_frames(h, q_ref)[:, 0]
    up = sole_up_in_foot_frames(h, q)[:, 0]
    # the levelled soles agree up to a turn about the vertical (levelling fixes the sole's tilt, not the toe's heading)
    np.testing.assert_allclose(up[:, 2], up_ref[:, 2], atol=0.03)
    assert abs(_stance_tilt_deg(h, q)[0] - _stance_tilt_deg(h, q_ref)[0]) < 1.0


def test_a_foot_that_never_stands_is_left_alone(humanoid, walk):
    h = humanoid
    lifted = walk[:60].copy()
    body = h.body_by_role["foot_r"]
    knee = h.hinges_of(h.body_by_role["shin_r"])[0].qpos_addr
    lifted[:, knee] = 1.6                                            # the right leg folded up the whole time
    q, turned = level_stance_feet(h, lifted)
    assert body not in turned
    addr = [x.qpos_addr for x in h.hinges_of(body)]
    np.testing.assert_array_equal(q[:, addr], lifted[:, addr])


def test_retarget_records_the_turn(humanoid, embedded_motions):
    motion, roles = embedded_motions[0]
    plain = retarget(motion, roles, humanoid)
    level = retarget(motion, roles, humanoid, level_feet=True)
    assert "foot_levelling_deg" not in plain.meta
    assert set(level.meta["foot_levelling_deg"]) == {humanoid.body_by_role["foot_l"], humanoid.body_by_role["foot_r"]}
    assert level.qpos.shape == plain.qpos.shape
    assert (_stance_tilt_deg(humanoid, level.qpos) < _stance_tilt_deg(humanoid, plain.qpos)).all()


def test_build_option_levels_every_clip_and_keeps_its_own_cache_entries(bvh_dir, tmp_path, humanoid):
    import shutil

    from egopose.data.build import BuildConfig, build_dataset, mocap_files_in

    src = tmp_path / "mocap"
    src.mkdir()
    shutil.copy(bvh_dir / "cmu_131_02.bvh", src / "a.bvh")
    cache = tmp_path / "cache"
    kw = dict(roots=[src], stitch_clips=False, cache=cache, progress=False, mirror=True)
    plain = build_dataset(tmp_path / "plain", mocap_files_in(src), **kw)
    level = build_dataset(tmp_path / "level", mocap_files_in(src), cfg=BuildConfig(level_feet=True), **kw)
    assert len(list(cache.glob("*.npz"))) == 2          # the option is part of the clip's cache key
    assert level.manifest["build"]["level_feet"] is True and "level_feet" not in plain.manifest["build"]
    assert level.take_names == plain.take_names
    for n in level.take_names:
        a, b = plain.take(n).qpos, level.take(n).qpos
        assert (_stance_tilt_deg(humanoid, b) < _stance_tilt_deg(humanoid, a)).all(), n   # mirrors too
    again = build_dataset(tmp_path / "again", mocap_files_in(src), cfg=BuildConfig(level_feet=True), **kw)
    for n in level.take_names:                          # read back from the cache, bit for bit
        np.testing.assert_array_equal(again.take(n).qpos, level.take(n).qpos)


def test_level_feet_needs_its_own_folder_for_the_embedded_clips():
    from egopose.errors import InputError
    from egopose.pipelines.data import build_data

    with pytest.raises(InputError, match="--out"):
        build_data(level_feet=True)
