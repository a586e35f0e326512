"""Datasets from folders of mocap (issue 13): upright canonical frames for rigs whose rest pose lies down,
subjects, the per-clip cache and resume, per-file failures, parallel builds, mirroring."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from egopose.cli import main
from egopose.data import clips as clipmod
from egopose.data.build import BuildConfig, build_dataset, clip_parts, mocap_files_in
from egopose.data.dataset import Dataset
from egopose.data.mirror import Mirror
from egopose.geometry import quat_from_matrix, quat_mul
from egopose.mocap.bvh import bvh_to_motion, read_bvh
from egopose.mocap.canonical import canonicalize
from egopose.mocap.naming import find_roles
from egopose.humanoid.retarget import joint_position_error, retarget

SHARED_MOCAP = clipmod.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap"


def _head_above_feet(h, qpos) -> np.ndarray:
    pos = h.body_positions(qpos)
    head = pos[:, h.body_names.index(h.body_by_role["head"])]
    feet = np.stack([pos[:, h.body_names.index(h.body_by_role[k])] for k in ("foot_l", "foot_r")]).mean(0)
    return head[:, 2] - feet[:, 2] > 0.5


def _lying(motion, rot):
    """The same animated motion with its rest pose turned by the matrix ``rot`` (the bones' rest directions
    change, the animation does not): rest positions and orientations turn, frames stay."""
    q = quat_from_matrix(rot)
    return dataclasses.replace(motion, rest_pos=motion.rest_pos @ rot.T, end_pos=motion.end_pos @ rot.T,
                               rest_quat=quat_mul(np.broadcast_to(q, motion.rest_quat.shape), motion.rest_quat))


@pytest.mark.parametrize("pose", ["on its back", "on its side"])
def test_rest_pose_lying_down_still_stands_up(bvh_dir, humanoid, pose):
    raw = bvh_to_motion(read_bvh(bvh_dir / "cmu_131_01.bvh"))  # y up, x lateral in the file
    roles = find_roles(raw.names, raw.parents, raw.rest_pos, raw.source)
    # the rig's rest pose lies down (as the Bandai rig's, bones along +x), its animation unchanged
    rot = {"on its back": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),    # file +y -> +z
           "on its side": np.array([[0, 1.0, 0], [-1.0, 0, 0], [0, 0, 1.0]])}[pose]  # file +y -> +x
    lying = _lying(raw, rot)
    up_rest = lying.rest_pos[roles["head"]] - lying.rest_pos[roles["pelvis"]]
    assert abs(up_rest[1]) < 0.2 * np.linalg.norm(up_rest)  # the rest pose really is not along the file's up
    a, b = canonicalize(raw, roles), canonicalize(lying, roles)
    assert b.meta["unit_m"] == a.meta["unit_m"]
    ra, rb = retarget(a, roles, humanoid), retarget(b, roles, humanoid)
    assert _head_above_feet(humanoid, rb.qpos).mean() >= 0.95
    # the same canonical world up to a turn about the vertical (where the rest hips line up with up,
    # the first frame decides the facing): same heights; the retargeted pose as close to the source
    np.testing.assert_allclose(b.positions[..., 2], a.positions[..., 2], atol=1e-9)
    ea, eb = joint_position_error(humanoid, ra), joint_position_error(humanoid, rb)
    assert eb.mean() < ea.mean() + 0.005 and eb.max() < ea.max() + 0.02
    # the root height within 3 cm: the stand-in rest pose (the most upright frame) has slightly bent knees,
    # so the leg-length ratio that scales the root's path differs a little
    np.testing.assert_allclose(rb.qpos[:, 2], ra.qpos[:, 2], atol=0.03)
    assert np.abs(rb.qpos[:, 7:]).max() < np.abs(ra.qpos[:, 7:]).max() + 0.5  # no flipped joints
    if pose == "on its back":  # the rest hips still give the facing: the very same world
        np.testing.assert_allclose(b.positions, a.positions, atol=1e-9)


def test_stand_in_rest_pose_faces_forward_whichever_way_the_subject_turned(bvh_dir, humanoid):
    """A rig whose rest pose lies down borrows its most upright frame as the rest; a subject who faces
    elsewhere in that frame (turned 90° here) must give the same hinge angles, not limbs twisted about their
    own axes by the turn (the Bandai walk-turn clips had knees bent backwards to -75°)."""
    from egopose.geometry import quat_from_axis_angle

    raw = bvh_to_motion(read_bvh(bvh_dir / "cmu_131_01.bvh"))  # y up in the file
    roles = find_roles(raw.names, raw.parents, raw.rest_pos, raw.source)
    lying = _lying(raw, np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]))  # rest on its back
    ry = np.array([[0.0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])                 # 90° about the file's up
    q = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)
    turned = dataclasses.replace(lying, positions=lying.positions @ ry.T,
                                 rotations=quat_mul(np.broadcast_to(q, lying.rotations.shape), lying.rotations))
    a, b = canonicalize(lying, roles), canonicalize(turned, roles)
    assert a.meta["rest_pose_from_frame"] == b.meta["rest_pose_from_frame"]
    for m in (a, b):  # the stand-in rest faces +x: its hips along +y
        left = m.rest_pos[roles["thigh_l"]] - m.rest_pos[roles["thigh_r"]]
        assert abs(left[0]) < 1e-6 and left[1] > 0
    ra, rb = retarget(a, roles, humanoid), retarget(b, roles, humanoid)
    hinges = humanoid.hinge_qpos_slice
    np.testing.assert_allclose(rb.qpos[:, hinges], ra.qpos[:, hinges], atol=1e-6)
    knees = [x.qpos_addr for b_ in ("shin_l", "shin_r") for x in humanoid.hinges_of(humanoid.body_by_role[b_])]
    assert ra.qpos[:, knees].min() > -0.2  # knees bend forwards


@pytest.mark.skipif(not (SHARED_MOCAP / "bandai").is_dir(), reason="../shared/data/mocap not present")
def test_bandai_clip_stands_upright(humanoid):
    from egopose.mocap.load import load_motions

    m, roles = load_motions(SHARED_MOCAP / "bandai" / "dataset-1" / "dataset-1_walk_normal_001.bvh")[0]
    assert m.meta["unit_m"] == 0.01
    ref = retarget(m, roles, humanoid)
    assert _head_above_feet(humanoid, ref.qpos).mean() >= 0.95
    assert 0.8 < np.median(ref.qpos[:, 2]) < 1.2  # the pelvis at standing height


@pytest.mark.skipif(not (SHARED_MOCAP / "bandai").is_dir(), reason="../shared/data/mocap not present")
def test_bandai_walk_turn_keeps_its_knees_and_spine(humanoid):
    """The clip whose stand-in rest pose faced away (issue 14's joint-range finding): knees bent backwards to
    -37° and a lower back twisted by ~80° before the rest was turned to face +x."""
    from egopose.mocap.load import load_motions

    m, roles = load_motions(SHARED_MOCAP / "bandai" / "dataset-2" / "dataset-2_walk-turn-left_active_008.bvh")[0]
    ref = retarget(m, roles, humanoid)
    knees = [x.qpos_addr for b in ("shin_l", "shin_r") for x in humanoid.hinges_of(humanoid.body_by_role[b])]
    assert ref.qpos[:, knees].min() > np.deg2rad(-10)
    twist = [x.qpos_addr for x in humanoid.hinges_of(humanoid.body_by_role["spine:0/3"])]
    assert np.abs(ref.qpos[:, twist]).max() < np.deg2rad(30)


@pytest.mark.skipif(not (SHARED_MOCAP / "bandai").is_dir(), reason="../shared/data/mocap not present")
def test_hands_without_a_bone_turn_with_their_forearms(humanoid):
    """The Bandai rig's hands end in zero-length end sites, so no bone lines them up with the humanoid's.
    With the source's hands held rigid to its forearms, the humanoid's hands must keep their rest angle to
    the forearm in every frame (before the fix they pointed sideways from a hanging arm: 70-80° off)."""
    import mujoco

    from egopose.geometry import quat_conj, quat_rotate
    from egopose.mocap.load import load_motions

    m, roles = load_motions(SHARED_MOCAP / "bandai" / "dataset-1" / "dataset-1_walk_normal_001.bvh")[0]
    rot = m.rotations.copy()
    for s in "lr":
        f, k = roles[f"forearm_{s}"], roles[f"hand_{s}"]
        assert np.allclose(m.end_pos[k], m.rest_pos[k])            # no hand bone in the source
        turn = quat_mul(rot[:, f], quat_conj(np.broadcast_to(m.rest_quat[f], rot[:, f].shape)))
        rot[:, k] = quat_mul(turn, np.broadcast_to(m.rest_quat[k], rot[:, k].shape))
    ref = retarget(dataclasses.replace(m, rotations=rot), roles, humanoid)
    model, data = humanoid.model, mujoco.MjData(humanoid.model)

    def hand_to_forearm_deg(qpos, rest_quat):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        out = []
        for s in "lr":
            hand, fore = humanoid.body_by_role[f"hand_{s}"], humanoid.body_by_role[f"forearm_{s}"]
            hb, fb = humanoid.body_id(hand), humanoid.body_id(fore)
            d_hand = quat_rotate(quat_mul(data.xquat[hb], quat_conj(rest_quat[hb])), humanoid.rest_end(hand))
            d_fore = data.xpos[hb] - data.xpos[fb]
            out.append(np.degrees(np.arccos(d_hand @ d_fore / np.linalg.norm(d_hand) / np.linalg.norm(d_fore))))
        return np.array(out)

    q0 = np.zeros(model.nq)
    q0[3] = 1.0
    data.qpos[:] = q0
    mujoco.mj_kinematics(model, data)
    rest_quat = data.xquat.copy()
    at_rest = hand_to_forearm_deg(q0, rest_quat)
    for t in range(0, ref.num_frames, 10):
        assert np.abs(hand_to_forearm_deg(ref.qpos[t], rest_quat) - at_rest).max() < 3.0, t


def test_subject_names():
    assert clipmod.normalise_subject("CMU 02") == "2"
    assert clipmod.normalise_subject("Bandai (one of 3 actors, not labelled per clip)") == "bandai"
    assert clipmod.normalise_subject("16") == "16"
    P = clipmod.Path
    assert clipmod.file_subject(P("cmu_131_02.bvh")) == "131"
    assert clipmod.file_subject(P("07_05.amc")) == "7"
    assert clipmod.file_subject(P("take.bvh")) == "take"


def test_clip_parts_spread_the_test_fifth():
    parts = clip_parts(10, BuildConfig())
    assert parts.count("test") == 2 and parts[4] == parts[9] == "test"
    assert clip_parts(1, BuildConfig()) == ["train"]


@pytest.fixture()
def mocap_folder(bvh_dir, tmp_path):
    """Three clips of subject 131, one of subject 1 (named in a manifest.csv as 'person-a'), and a corrupt file."""
    d = tmp_path / "mocap"
    (d / "a").mkdir(parents=True)
    for n in ("cmu_131_01.bvh", "cmu_131_02.bvh", "cmu_131_03.bvh"):
        shutil.copy(bvh_dir / n, d / "a" / n)
    shutil.copy(bvh_dir / "cmu_01_01.bvh", d / "other.bvh")
    (d / "a" / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    (d / "manifest.csv").write_text("file,subject\nother.bvh,Person-A walking\n")
    return d


def test_folder_build_skips_bad_files_and_reports_them(mocap_folder, tmp_path, humanoid):
    report = []
    ds = build_dataset(tmp_path / "ds", mocap_files_in(mocap_folder), roots=[mocap_folder], stitch_clips=False,
                       cache=tmp_path / "cache", report=report, progress=False, humanoid=humanoid)
    assert sorted(ds.subjects) == ["131", "person-a"]
    assert len(ds.take_names) == 6  # each subject (fewer than 5 clips) cut 80/20 by frames: one clip each splits
    rep = report[0]
    assert len(rep.failures) == 1 and "broken.bvh" in rep.failures[0].error
    assert "broken.bvh" in rep.table and "| **all** | 5 | 1 | 4 |" in rep.table
    assert (ds.path / "build_summary.md").read_text().startswith("| source |")
    # subject 131's three clips (fewer than 5): its frames are cut 80/20 across them, in order
    e = [ds.entry(n) for n in ds.take_names if ds.entry(n)["subject"] == "131"]
    test = sum(x["num_frames"] for x in e if x["part"] == "test")
    assert abs(test / sum(x["num_frames"] for x in e) - 0.2) < 0.01


def test_strict_build_fails_and_writes_nothing(mocap_folder, tmp_path, capsys):
    out = tmp_path / "strict"
    rc = main(["data", "build", "--bvh", str(mocap_folder), "--out", str(out), "--strict", "--workers", "1",
               "--no-cache"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "broken.bvh" in err and err.count("error") == 1
    assert not out.exists()


def test_cache_makes_a_killed_build_resume(mocap_folder, tmp_path, humanoid, monkeypatch):
    files = mocap_files_in(mocap_folder)
    cache = tmp_path / "cache"
    calls = []
    import egopose.humanoid.retarget as rt

    orig = rt.retarget

    def counting(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # the build is killed during its third file
        return orig(*a, **k)

    monkeypatch.setattr(rt, "retarget", counting)
    with pytest.raises(KeyboardInterrupt):
        build_dataset(tmp_path / "ds", files, roots=[mocap_folder], stitch_clips=False, cache=cache, progress=False)
    assert not (tmp_path / "ds").exists()
    assert len(list(cache.glob("*.npz"))) == 2  # the two finished clips are kept
    calls.clear()
    monkeypatch.setattr(rt, "retarget", lambda *a, **k: (calls.append(1), orig(*a, **k))[1])
    ds = build_dataset(tmp_path / "ds", files, roots=[mocap_folder], stitch_clips=False, cache=cache, progress=False)
    assert len(calls) == 2  # only the two clips not yet cached (the broken file fails before retargeting)
    fresh = build_dataset(tmp_path / "fresh", files, roots=[mocap_folder], stitch_clips=False, cache=None,
                          progress=False)
    assert ds.manifest["takes"] == fresh.manifest["takes"]
    for n in ds.take_names:
        assert np.array_equal(ds.take(n).qpos, fresh.take(n).qpos)


def test_parallel_build_equals_serial(mocap_folder, tmp_path):
    files = mocap_files_in(mocap_folder)
    a = build_dataset(tmp_path / "a", files, roots=[mocap_folder], stitch_clips=False, cache=None, progress=False,
                      workers=1)
    b = build_dataset(tmp_path / "b", files, roots=[mocap_folder], stitch_clips=False, cache=None, progress=False,
                      workers=2)
    assert a.manifest["takes"] == b.manifest["takes"]
    for n in a.take_names:
        assert np.array_equal(a.take(n).qpos, b.take(n).qpos)


def test_mirroring_twice_is_the_identity_bit_for_bit(bvh_refs, humanoid):
    mir = Mirror(humanoid)
    assert mir.symmetric
    q = bvh_refs["cmu_131_01.bvh"][2].qpos
    assert np.array_equal(mir.qpos(mir.qpos(q)), q)
    src = bvh_refs["cmu_131_01.bvh"][2].source_pos.astype(np.float32)
    assert np.array_equal(mir.source_pos(mir.source_pos(src)), src)


def test_mirrored_take_is_the_reflected_motion(bvh_refs, humanoid):
    mir = Mirror(humanoid)
    q = bvh_refs["cmu_131_01.bvh"][2].qpos
    p, pm = humanoid.body_positions(q), humanoid.body_positions(mir.qpos(q))
    reflected = (p * np.array([1.0, -1.0, 1.0]))[:, mir.body_perm]
    # exact up to the default humanoid's own left/right asymmetry (its CMU skeleton's bone lengths)
    assert mir.asymmetry() < 0.006
    assert np.abs(pm - reflected).max() < 4 * mir.asymmetry() + 1e-3


def test_mirrored_reference_tracked_by_pd_gives_the_mirrored_qpos(bvh_refs, humanoid):
    from egopose.sim.env import EnvConfig, ImitationBatch
    from egopose.sim.reference import reference_features

    mir = Mirror(humanoid)
    q = bvh_refs["cmu_131_01.bvh"][2].qpos[:40]
    from egopose.humanoid.retarget import finite_difference_qvel

    refs = [reference_features(humanoid, n, x, finite_difference_qvel(humanoid, x, 30.0))
            for n, x in (("a", q), ("b", mir.qpos(q)))]
    env = ImitationBatch(humanoid, refs, 2, EnvConfig(obs_reference=False, residual_action=True))
    env.reset_env(0, take=0, start=0)
    env.reset_env(1, take=1, start=0)
    for _ in range(10):
        env.simulate(env.pd_targets(np.zeros((2, humanoid.num_hinges))))
    got = env.qpos[1]
    want = mir.qpos(env.qpos[:1])[0]
    # bodies within 2 cm after 1/3 s of PD tracking (the rig is symmetric to 4.4 mm)
    pa = humanoid.body_positions(got[None])[0]
    pb = humanoid.body_positions(want[None])[0]
    assert np.abs(pa - pb).max() < 0.02


def test_mirror_option_adds_mirrored_takes(mocap_folder, tmp_path, humanoid):
    ds = build_dataset(tmp_path / "m", mocap_files_in(mocap_folder / "a"), roots=[mocap_folder / "a"],
                       stitch_clips=False, cache=None, progress=False, mirror=True)
    orig = [n for n in ds.take_names if "mirror_of" not in ds.entry(n)]
    assert len(ds.take_names) == 2 * len(orig) and ds.originals() == orig
    s0 = ds.entry(orig[0])["subject"]
    assert ds.originals(s0) == [n for n in orig if ds.entry(n)["subject"] == s0]
    assert ds.originals(names=[f"{orig[0]}_mirror", orig[-1]]) == [orig[-1]]
    mir = Mirror(humanoid)
    for n in orig:
        m = ds.entry(f"{n}_mirror")
        assert m["mirror_of"] == n and m["subject"] == ds.entry(n)["subject"] and m["part"] == ds.entry(n)["part"]
        assert np.array_equal(ds.take(f"{n}_mirror").qpos, mir.qpos(ds.take(n).qpos))


def test_joint_names_without_parsing_the_motion(bvh_dir, tmp_path):
    from egopose.mocap.bvh import bvh_joint_names

    for f in sorted(bvh_dir.glob("*.bvh")):
        assert bvh_joint_names(f) == set(read_bvh(f).names)
    bad = tmp_path / "bad.bvh"
    bad.write_bytes(b"\xff\xfe not text")
    assert bvh_joint_names(bad) == set()
