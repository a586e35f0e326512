"""The humanoid: the shipped default equals a fresh build, follows the paper's rules, and loads in MuJoCo."""

from __future__ import annotations

import mujoco
import numpy as np

from egopose.cli import main
from egopose.humanoid.default import build_default_mjcf
from egopose.humanoid.model import Humanoid, default_model_path


def test_shipped_default_equals_a_fresh_build():
    assert default_model_path().read_text() == build_default_mjcf()


def test_default_structure(humanoid):
    m = humanoid.model
    assert m.nbody - 1 == 21 and m.nv == 58 and m.nq == 59 and m.nu == 52
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    one_hinge = sorted(h.body for h in humanoid.hinges if len(humanoid.hinges_of(h.body)) == 1)
    assert one_hinge == ["lradius", "ltibia", "rradius", "rtibia"]  # knees and elbows
    assert all(len(humanoid.hinges_of(b)) == 3 for b in humanoid.body_names
               if b not in one_hinge and b != humanoid.root_body)
    assert m.opt.timestep == np.float64(1 / 450).round(10) or abs(m.opt.timestep - 1 / 450) < 1e-9


def test_paper_physics_parameters(humanoid):
    m = humanoid.model
    np.testing.assert_allclose(m.dof_armature[6:], 0.01)
    np.testing.assert_allclose(m.dof_damping, 0.0)
    np.testing.assert_allclose(m.jnt_stiffness, 0.0)
    kp, kd, tl = humanoid.kp, humanoid.kd, humanoid.torque_limit
    assert kp.min() >= 50 and kp.max() <= 500
    np.testing.assert_allclose(kd, 0.1 * kp)
    np.testing.assert_allclose(tl, kp)  # torque limit: kp × 1 rad
    by_body = {h.body: h.kp for h in humanoid.hinges}
    assert by_body["lfemur"] > by_body["lhumerus"] and by_body["lowerback"] > by_body["head"]


def test_geometry_and_mass(humanoid):
    m = humanoid.model
    feet = [m.geom_type[g] for g in humanoid.foot_geoms]
    assert all(t == mujoco.mjtGeom.mjGEOM_BOX for t in feet)
    assert 45 < humanoid.total_mass < 90
    assert 1.4 < humanoid.height < 2.0
    # rest pose stands on the floor without touching it by more than a millimetre
    rest = humanoid.lowest_points(m.qpos0[None])[0]
    assert abs(rest) < 1e-3


def test_named_accessors(humanoid):
    assert set(humanoid.end_effectors) == {"foot_l", "foot_r", "hand_l", "hand_r", "head"}
    assert humanoid.body_by_role["shin_l"] == "ltibia"
    assert humanoid.head_camera >= 0 and humanoid.head_camera_mount >= 0
    assert humanoid.model.cam_bodyid[humanoid.head_camera] == humanoid.body_id("head")
    h = humanoid.hinges_of("ltibia")[0]
    assert humanoid.model.jnt_qposadr[mujoco.mj_name2id(humanoid.model, mujoco.mjtObj.mjOBJ_JOINT, h.name)] == h.qpos_addr


def test_build_from_bvh(bvh_dir, tmp_path, capsys):
    out = tmp_path / "h01.xml"
    assert main(["humanoid", "build", "--bvh", str(bvh_dir / "cmu_01_01.bvh"), "--out", str(out)]) == 0
    h = Humanoid.load(out)
    # 31 joints: toes (2), finger/thumb joints (6) dropped, hip links (2) fused, Spine1 (zero length) merged
    assert len(h.body_names) == 20 and h.nv == 55
    assert "Spine1" not in h.body_names and "LHipJoint" not in h.body_names and "LThumb" not in h.body_names
    assert h.parent("LeftShoulder") == "Spine" and h.parent("Neck") == "Spine"
    printed = capsys.readouterr().out
    assert "LeftUpLeg" in printed and "kp" in printed and str(out) in printed


def test_info_command(humanoid, capsys):
    assert main(["humanoid", "info"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"humanoid {default_model_path()}"
    head = lines[1].split()
    assert head[:2] == ["bodies", "21"] and head[2:4] == ["DoF", "58"] and "(root 6 + 52 hinges)" in lines[1]
    assert f"mass {humanoid.total_mass:.1f} kg" in lines[1] and f"height {humanoid.height:.2f} m" in lines[1]
    assert lines[3].split() == ["body", "role", "parent", "mass", "kg", "DoF", "kp", "kd", "tau", "max"]
    rows = {r.split()[0]: r.split() for r in lines[4:4 + len(humanoid.body_names)]}
    assert list(rows) == humanoid.body_names  # one row per body, in the model's order
    assert rows["root"] == ["root", "pelvis", "-", f"{humanoid.model.body_mass[1]:.2f}", "6", "-", "-", "-"]
    lfemur = humanoid.hinges_of("lfemur")[0]
    assert rows["lfemur"][:3] == ["lfemur", "thigh_l", "root"] and rows["lfemur"][4] == "3"
    assert rows["lfemur"][5:] == [f"{lfemur.kp:g}", f"{lfemur.kd:g}", f"{lfemur.torque_limit:g}"]
    assert rows["ltibia"][4] == "1"  # knees have one hinge
    assert lines[-1].startswith("end effectors: foot_l=lfoot, foot_r=rfoot, hand_l=lwrist, hand_r=rwrist, head=head")
