"""Retargeting: forward kinematics reproduces the source joints, feet meet the floor, 30 Hz, invariances."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from egopose.geometry import quat_conj, quat_from_matrix, quat_mul
from egopose.humanoid.builder import build_mjcf
from egopose.humanoid.model import Humanoid
from egopose.mocap.bvh import bvh_to_motion, read_bvh, write_bvh
from egopose.mocap.load import load_motions
from egopose.humanoid.retarget import floor_contact, joint_position_error, retarget

# Tolerances (metres), documented in docs/mocap.md with the measured values.
SAME_RIG_MEAN, SAME_RIG_MAX = 0.005, 0.02      # source retargeted onto a humanoid built from its own skeleton
EMBEDDED_MEAN, EMBEDDED_MAX = 0.001, 0.01      # envpool clips onto the default (their own rig)
CROSS_RIG_MEAN, CROSS_RIG_MAX = 0.09, 0.18     # BVH conversions onto the default: other proportions
CONTACT_MAX, PENETRATION_MAX = 0.03, 0.02


def test_embedded_clips_fk_matches_source(embedded_refs, humanoid):
    for m, ref in embedded_refs:
        e = joint_position_error(humanoid, ref)
        assert e.mean() < EMBEDDED_MEAN and e.max() < EMBEDDED_MAX, m.source


@pytest.mark.parametrize("name", ["cmu_01_01.bvh", "cmu_131_01.bvh", "cmu_131_02.bvh", "cmu_131_03.bvh"])
def test_bvh_fk_matches_source_on_its_own_rig(bvh_dir, tmp_path, name):
    m, r = load_motions(bvh_dir / name)[0]
    own = Humanoid(mujoco.MjModel.from_xml_string(build_mjcf(m, r)))
    e = joint_position_error(own, retarget(m, r, own))
    assert e.mean() < SAME_RIG_MEAN and e.max() < SAME_RIG_MAX


def test_bvh_fk_on_default_humanoid(bvh_refs, humanoid):
    for name, (m, r, ref) in bvh_refs.items():
        e = joint_position_error(humanoid, ref)
        assert e.mean() < CROSS_RIG_MEAN and e.max() < CROSS_RIG_MAX, name
        legs = [humanoid.body_names.index(b) for b in ("lfemur", "ltibia", "lfoot", "rfemur", "rtibia", "rfoot")]
        assert e[:, legs].mean() < 0.05, name  # the legs have nearly the same proportions


def test_feet_on_the_floor(embedded_refs, bvh_refs, humanoid):
    refs = [r for _, r in embedded_refs] + [x[2] for x in bvh_refs.values()]
    for ref in refs:
        contact, lowest = floor_contact(humanoid, ref.qpos)
        assert contact.size > 0.2 * ref.num_frames, ref.source
        assert contact.max() < CONTACT_MAX, ref.source
        assert lowest.min() > -PENETRATION_MAX, ref.source


def test_output_rate_and_velocities(bvh_refs, humanoid):
    m, _, ref = bvh_refs["cmu_131_01.bvh"]
    assert ref.fps == 30.0 and ref.num_frames == int(np.floor(m.duration * 30 + 1e-6)) + 1
    # integrating qvel for one frame reproduces the next qpos
    for t in (0, 50, 123):
        q = ref.qpos[t].copy()
        mujoco.mj_integratePos(humanoid.model, q, ref.qvel[t], 1 / 30)
        np.testing.assert_allclose(q, ref.qpos[t + 1], atol=1e-9)


def _rewrite(bvh_dir, tmp_path, rot=np.eye(3), scale=1.0, step=1):
    """The same take written in other axes, units or frame rate."""
    b = read_bvh(bvh_dir / "cmu_131_01.bvh")
    m = bvh_to_motion(b)
    qr = quat_from_matrix(rot)
    loc = m.rotations.copy()
    for j, p in enumerate(m.parents):
        if p >= 0:
            loc[:, j] = quat_mul(quat_conj(m.rotations[:, p]), m.rotations[:, j])
    loc = quat_mul(quat_mul(np.broadcast_to(qr, loc.shape), loc), np.broadcast_to(quat_conj(qr), loc.shape))
    ends = {j: scale * rot @ e for j, e in b.end_sites.items()}
    out = tmp_path / f"rw_{scale}_{step}.bvh"
    write_bvh(out, m.names, m.parents, scale * b.offsets @ rot.T, ends, scale * m.positions[::step, 0] @ rot.T,
              loc[::step], fps=m.fps / step)
    return out


def test_axes_units_and_rate_do_not_change_the_result(bvh_dir, tmp_path, humanoid):
    base = retarget(*load_motions(_rewrite(bvh_dir, tmp_path))[0], humanoid).qpos
    y_to_z = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # a Z-up file of the same take
    zup = retarget(*load_motions(_rewrite(bvh_dir, tmp_path, rot=y_to_z))[0], humanoid).qpos
    cm = retarget(*load_motions(_rewrite(bvh_dir, tmp_path, scale=0.0254 / 0.45 * 100))[0], humanoid).qpos
    hz60 = retarget(*load_motions(_rewrite(bvh_dir, tmp_path, step=2))[0], humanoid).qpos
    assert zup.shape == cm.shape == base.shape
    assert len(hz60) == len(base) - 1  # 994 frames at 120 Hz keep 497 at 60 Hz: the last 1/120 s is gone
    for other in (zup, cm):
        np.testing.assert_allclose(other[:, 7:], base[:, 7:], atol=1e-5)
        np.testing.assert_allclose(other[:, :7], base[:, :7], atol=1e-6)
    # at another rate the source poses are the same, but sampled times differ by the frame time's rounding;
    # near gimbal lock Euler angles amplify that, so compare where the bodies are
    n = len(hz60)
    np.testing.assert_allclose(humanoid.body_positions(hz60), humanoid.body_positions(base[:n]), atol=2e-3)


def test_hinge_angles_have_no_turn_offsets_or_branch_jumps(bvh_refs, embedded_refs):
    """Each hinge's mean lies within half a turn of 0 (whole turns removed per take), and cmu_131_01's right wrist,
    whose Euler angles used to switch branch (a 2.9 rad jump in one frame, mean 4.9 rad), now moves continuously."""
    refs = [r for _, r in embedded_refs] + [x[2] for x in bvh_refs.values()]
    for ref in refs:
        mean = ref.qpos[:, 7:].mean(axis=0)
        assert np.all(mean >= -np.pi) and np.all(mean < np.pi), ref.source
    q = bvh_refs["cmu_131_01.bvh"][2].qpos[:, 7:]
    assert np.abs(np.diff(q, axis=0)).max() < 2.0
