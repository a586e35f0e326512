"""The BVH export stands up: its rest pose is Y up, a standing figure's rotations are near zero, and the
project's own reader gets the exported joint positions back with the head above the feet."""

from __future__ import annotations

import numpy as np

from egopose.geometry import quat_angle, quat_rotate
from egopose.infer.estimate import write_estimate_bvh
from egopose.mocap.bvh import Z_UP_TO_Y_UP, bvh_local_transforms, bvh_to_motion, read_bvh, write_bvh_world
from egopose.mocap.load import load_motions


def _idx(names, humanoid, role):
    return names.index(humanoid.body_by_role[role])


def test_export_round_trip_is_upright(tmp_path, embedded_dataset, humanoid):
    q = embedded_dataset.take(embedded_dataset.take_names[0]).qpos[:90]
    out = write_estimate_bvh(tmp_path / "e.bvh", humanoid, q)
    bvh = read_bvh(out)
    mot = bvh_to_motion(bvh)
    # joint positions: the simulated bodies', in cm and Y up, within 1 mm
    want = humanoid.body_positions(q, humanoid.body_names) @ Z_UP_TO_Y_UP.T * 100.0
    np.testing.assert_allclose(mot.positions, want, atol=0.1)
    head = _idx(bvh.names, humanoid, "head")
    feet = [_idx(bvh.names, humanoid, f"foot_{s}") for s in "lr"]
    pelvis = _idx(bvh.names, humanoid, "pelvis")
    # every frame: the head above both feet along +y
    assert (mot.positions[:, head, 1] > mot.positions[:, feet, 1].max(axis=1) + 100).all()
    # the rest pose itself stands along +y: head above the feet, the trunk vertical
    rest = mot.rest_pos
    assert rest[head, 1] > rest[feet, 1].max() + 100
    up = (rest[head] - rest[pelvis]) / np.linalg.norm(rest[head] - rest[pelvis])
    assert up[1] > 0.95
    # so the root's rotation is a walker's (heading, some lean), not the old -90 degrees of tilt
    _, local = bvh_local_transforms(bvh)
    tilt = np.degrees(np.arccos(np.clip(quat_rotate(local[:, pelvis], np.array([0.0, 1.0, 0.0]))[:, 1], -1, 1)))
    assert tilt.max() < 30
    # the import pipeline (what 'egopose mocap show' reads) finds Y up and the figure standing in z
    (m, roles), = load_motions(out)
    np.testing.assert_allclose(np.asarray(m.meta["axes"])[2], [0.0, 1.0, 0.0], atol=1e-9)
    assert (m.positions[:, roles["head"], 2] > m.positions[:, [roles["foot_l"], roles["foot_r"]], 2].max(1) + 1).all()


def test_rest_pose_exports_zero_rotations(tmp_path, humanoid):
    out = write_estimate_bvh(tmp_path / "rest.bvh", humanoid, humanoid.model.qpos0[None].repeat(3, 0))
    bvh = read_bvh(out)
    rot = bvh.values[:, 3:]  # every channel after the root position
    np.testing.assert_allclose(rot, 0.0, atol=1e-4)
    # leaves end at their bones' far ends: the head's end site is above the head joint
    head = _idx(bvh.names, humanoid, "head")
    assert bvh.end_sites[head][1] > 5


def test_write_bvh_world_in_other_axes(tmp_path):
    """A two-joint chain given in z-up world axes comes back rotated into the file's axes."""
    rest = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]])
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 2, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    root = rng.normal(size=(4, 3))
    write_bvh_world(tmp_path / "c.bvh", ["a", "b"], [-1, 0], rest, root, q, 30.0, axes=Z_UP_TO_Y_UP)
    mot = bvh_to_motion(read_bvh(tmp_path / "c.bvh"))
    want_b = root + quat_rotate(q[:, 0], rest[1] - rest[0])
    np.testing.assert_allclose(mot.positions[:, 1], want_b @ Z_UP_TO_Y_UP.T, atol=1e-5)
    np.testing.assert_allclose(mot.rest_pos[1], [0.0, 0.5, 0.0], atol=1e-9)  # the rest bone points up in Y
    assert quat_angle(mot.rotations[:, 0]).max() > 0  # (rotations are carried, not dropped)
