"""Rigs that used to fail: Blender/Rigify names without hand joints (and without a joint named head), a foot
bone of no length or one drawn upward; MuJoCo's refusals name the skeleton, never a temporary file."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from egopose.cli import main
from egopose.geometry import quat_from_axis_angle
from egopose.humanoid.model import Humanoid
from egopose.mocap.bvh import write_bvh
from egopose.mocap.load import load_motions


def _rigify(head: str = "spine.006", foot_end=(0.0, -6.0, 14.0), hands: bool = False):
    """(name, parent, offset cm, end site) of a Y-up rig facing +z, Rigify metarig names."""
    j = [("pelvis", None, (0, 95, 0), None), ("spine", "pelvis", (0, 8, 0), None),
         ("spine.001", "spine", (0, 12, 0), None), ("spine.002", "spine.001", (0, 12, 0), None),
         ("spine.003", "spine.002", (0, 12, 0), None), ("spine.004", "spine.003", (0, 8, 0), None),
         ("spine.005", "spine.004", (0, 5, 0), None), (head, "spine.005", (0, 6, 0), (0, 20, 0))]
    for s, x in (("L", 1), ("R", -1)):
        j += [(f"thigh.{s}", "pelvis", (9 * x, -5, 0), None), (f"shin.{s}", f"thigh.{s}", (0, -42, 0), None),
              (f"foot.{s}", f"shin.{s}", (0, -42, 0), foot_end),
              (f"upper_arm.{s}", "spine.003", (18 * x, 6, 0), None)]
        if hands:
            j += [(f"forearm.{s}", f"upper_arm.{s}", (28 * x, 0, 0), None),
                  (f"hand.{s}", f"forearm.{s}", (25 * x, 0, 0), (8 * x, 0, 0))]
        else:
            j += [(f"forearm.{s}", f"upper_arm.{s}", (28 * x, 0, 0), (25 * x, 0, 0))]
    return j


def _write(path, joints, frames: int = 40):
    """A BVH of the rig swaying gently (every joint turns a few degrees about its own axis)."""
    names = [n for n, *_ in joints]
    parents = [-1 if p is None else names.index(p) for _, p, _, _ in joints]
    offsets = np.array([o for _, _, o, _ in joints], float)
    ends = {k: np.array(e, float) for k, (_, _, _, e) in enumerate(joints) if e is not None}
    t = np.arange(frames) / 30.0
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(len(names), 3))
    ang = np.deg2rad(6.0) * np.sin(2 * np.pi * t[:, None] + rng.uniform(0, 6, len(names)))
    quat = quat_from_axis_angle(np.broadcast_to(axes, (frames, *axes.shape)), ang)
    root = np.stack([np.zeros(frames), np.full(frames, 95.0), 30.0 * t], axis=1)  # walks forward, +z
    write_bvh(path, names, parents, offsets, ends, root, quat, 30.0)
    return path


def _build(tmp_path, capsys, joints, name="rig"):
    bvh = _write(tmp_path / f"{name}.bvh", joints)
    out = tmp_path / f"{name}.xml"
    code = main(["humanoid", "build", "--bvh", str(bvh), "--out", str(out)])
    return code, bvh, out, capsys.readouterr()


@pytest.mark.parametrize("head", ["spine.006", "head"])
def test_rigify_names_without_hand_joints(tmp_path, capsys, head):
    code, bvh, out, cap = _build(tmp_path, capsys, _rigify(head=head))
    assert code == 0, cap.err
    h = Humanoid.load(out)
    roles = h.body_by_role
    assert roles["pelvis"] == "pelvis" and roles["head"] == head
    assert roles["thigh_l"] == "thigh.L" and roles["shin_r"] == "shin.R" and roles["foot_l"] == "foot.L"
    assert roles["upperarm_l"] == "upper_arm.L" and roles["forearm_r"] == "forearm.R"
    assert roles["hand_l"] == "forearm.L_end" and roles["hand_r"] == "forearm.R_end"
    # the hand sits at the forearm's end: 25 cm along the forearm, in metres
    d = mujoco.MjData(h.model)
    mujoco.mj_kinematics(h.model, d)
    gap = d.xpos[h.body_id("forearm.L_end")] - d.xpos[h.body_id("forearm.L")]
    np.testing.assert_allclose(np.linalg.norm(gap), 0.25, atol=1e-6)
    # the motion maps too: hands follow the forearms, the head stays above the feet
    (m, r), = load_motions(bvh)
    fa, hand = r["forearm_l"], r["hand_l"]
    assert m.parents[hand] == fa
    np.testing.assert_allclose(np.linalg.norm(m.positions[:, hand] - m.positions[:, fa], axis=1), 0.25, atol=1e-6)
    assert (m.positions[:, r["head"], 2] > m.positions[:, r["foot_l"], 2] + 1.0).all()
    data = tmp_path / "data"
    assert main(["mocap", "import", str(bvh), "--out", str(data)]) == 0, capsys.readouterr().err


@pytest.mark.parametrize("foot_end", [(0.0, 0.0, 0.0), (0.0, 9.0, 4.0)], ids=["no-length", "drawn-upward"])
def test_feet_of_any_shape_build(tmp_path, capsys, foot_end):
    code, _, out, cap = _build(tmp_path, capsys, _rigify(head="head", foot_end=foot_end, hands=True))
    assert code == 0, cap.err
    m = Humanoid.load(out).model
    n = np.array([{mujoco.mjtGeom.mjGEOM_BOX: 3, mujoco.mjtGeom.mjGEOM_SPHERE: 1}.get(t, 1) for t in m.geom_type])
    sizes = np.concatenate([m.geom_size[g, :n[g]] for g in range(1, m.ngeom)])  # geom 0 is the floor
    assert (sizes >= 0.005 - 1e-9).all()


def test_a_model_mujoco_refuses_names_the_skeleton(tmp_path, capsys, monkeypatch):
    from egopose.humanoid import builder

    monkeypatch.setattr(builder, "MIN_GEOM_SIZE", 0.0)
    monkeypatch.setattr(builder, "FOOT_HALF_WIDTH", 0.0)  # a box of zero width: MuJoCo refuses it
    code, bvh, out, cap = _build(tmp_path, capsys, _rigify(head="head", hands=True))
    assert code == 2
    assert str(bvh) in cap.err and "not a valid MuJoCo model" in cap.err and "size 1 must be positive" in cap.err
    assert ".tmp" not in cap.err and str(out) not in cap.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.bvh"]  # nothing half-written
