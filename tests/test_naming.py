"""Joint roles across rig conventions, user mapping files, and the error for rigs that cannot be mapped."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from egopose.errors import InputError
from egopose.mocap.load import load_motions
from egopose.mocap.naming import normalize, side_of

CMU01 = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint", "RightUpLeg",
         "RightLeg", "RightFoot", "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
         "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LFingers", "LThumb",
         "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RFingers", "RThumb"]


def _blender(n):
    table = {"Hips": "pelvis", "LowerBack": "spine", "Spine": "spine.001", "Spine1": "spine.002",
             "Neck": "neck", "Neck1": "neck.001", "Head": "head"}
    if n in table:
        return table[n]
    side = "L" if (n.startswith("Left") or n.startswith("L")) else "R"
    base = re.sub(r"^(Left|Right|L|R)", "", n)
    parts = {"HipJoint": "hip", "UpLeg": "thigh", "Leg": "shin", "Foot": "foot", "ToeBase": "toe",
             "Shoulder": "shoulder", "Arm": "upper_arm", "ForeArm": "forearm", "Hand": "hand",
             "FingerBase": "palm", "Fingers": "f_index", "Thumb": "thumb"}
    return f"{parts[base]}.{side}"


def _smpl(n):
    table = {"Hips": "Pelvis", "LowerBack": "Spine1", "Spine": "Spine2", "Spine1": "Spine3", "Neck": "Neck",
             "Neck1": "Neck2", "Head": "Head"}
    if n in table:
        return table[n]
    side = "L" if (n.startswith("Left") or n.startswith("L")) else "R"
    base = re.sub(r"^(Left|Right|L|R)", "", n)
    parts = {"HipJoint": "Pelvlink", "UpLeg": "Hip", "Leg": "Knee", "Foot": "Ankle", "ToeBase": "Foot",
             "Shoulder": "Collar", "Arm": "Shoulder", "ForeArm": "Elbow", "Hand": "Wrist", "FingerBase": "Hand",
             "Fingers": "Fingers", "Thumb": "Thumb"}
    return f"{side}_{parts[base]}"


def _renamed(bvh_dir, tmp_path, fn, name):
    text = (bvh_dir / "cmu_01_01.bvh").read_text()
    lines = text.splitlines()
    cut = lines.index("MOTION") + 3 + 60  # keep 60 frames: fast
    head = "\n".join(lines[:cut])
    for n in sorted(CMU01, key=len, reverse=True):
        head = re.sub(rf"(ROOT|JOINT) {n}\b", lambda m: f"{m.group(1)} @@{fn(n)}@@", head)
    head = head.replace("@@", "").replace("Frames: 2752", "Frames: 60")
    p = tmp_path / name
    p.write_text(head + "\n")
    return p


@pytest.mark.parametrize("style", ["mixamo", "blender", "smpl"])
def test_other_conventions_map_like_cmu(bvh_dir, tmp_path, humanoid, style):
    from egopose.humanoid.retarget import retarget

    fn = {"mixamo": lambda n: f"mixamorig:{n}", "blender": _blender, "smpl": _smpl}[style]
    ref_file = _renamed(bvh_dir, tmp_path, lambda n: n, "orig.bvh")
    other = _renamed(bvh_dir, tmp_path, fn, f"{style}.bvh")
    m0, r0 = load_motions(ref_file)[0]
    m1, r1 = load_motions(other)[0]
    assert {k: m0.names[v] for k, v in r0.index.items()} == {k: m0.names[v] for k, v in r1.index.items()}
    assert r0.spine == r1.spine and r0.neck == r1.neck
    np.testing.assert_allclose(retarget(m1, r1, humanoid).qpos, retarget(m0, r0, humanoid).qpos, atol=1e-9)


def test_cmu_131_convention(bvh_dir):
    m, r = load_motions(bvh_dir / "cmu_131_01.bvh")[0]
    named = {k: m.names[v] for k, v in r.index.items()}
    assert named["thigh_l"] == "LeftHip" and named["shin_l"] == "LeftKnee" and named["foot_l"] == "LeftAnkle"
    assert named["clavicle_r"] == "RightCollar" and named["upperarm_r"] == "RightShoulder"
    assert named["forearm_r"] == "RightElbow" and named["hand_r"] == "RightWrist"
    assert [m.names[j] for j in r.spine] == ["lowerback", "Chest", "Chest2"]


def test_asf_names():
    assert normalize("lfemur") == "femur" and side_of("lfemur") == "l"
    assert normalize("lowerback") == "lowerback" and side_of("lowerback") is None
    assert normalize("mixamorig:LeftForeArm") == "forearm" and side_of("mixamorig:LeftForeArm") == "l"
    assert normalize("shin.R") == "shin" and side_of("shin.R") == "r"


def test_unmappable_rig_lists_what_is_missing(bvh_dir, tmp_path):
    p = _renamed(bvh_dir, tmp_path, lambda n: {"LeftLeg": "J7", "RightLeg": "J12"}.get(n, n), "odd.bvh")
    with pytest.raises(InputError) as e:
        load_motions(p)
    msg = str(e.value)
    assert "could not place" in msg and "shin_l" in msg and "shin_r" in msg and "J7" in msg and str(p) in msg


def test_mapping_file_fixes_it(bvh_dir, tmp_path, humanoid):
    from egopose.humanoid.retarget import retarget

    p = _renamed(bvh_dir, tmp_path, lambda n: {"LeftLeg": "J7", "RightLeg": "J12"}.get(n, n), "odd.bvh")
    mp = tmp_path / "map.json"
    mp.write_text(json.dumps({"joints": {"J7": "shin_l", "J12": "shin_r"}}))
    m1, r1 = load_motions(p, mp)[0]
    m0, r0 = load_motions(_renamed(bvh_dir, tmp_path, lambda n: n, "orig.bvh"))[0]
    np.testing.assert_allclose(retarget(m1, r1, humanoid).qpos, retarget(m0, r0, humanoid).qpos, atol=1e-9)


def test_mapping_file_errors(tmp_path, bvh_dir):
    bad = tmp_path / "bad.yaml"
    bad.write_text("joints: {LeftLeg: kneecap}\n")
    with pytest.raises(InputError, match="unknown role 'kneecap'"):
        load_motions(bvh_dir / "cmu_131_01.bvh", bad)
    with pytest.raises(InputError, match="not found"):
        load_motions(bvh_dir / "cmu_131_01.bvh", tmp_path / "nope.yaml")
