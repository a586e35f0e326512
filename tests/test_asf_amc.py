"""ASF/AMC reader: hand-computed kinematics, an independent implementation of the Acclaim formula,
the CMU skeleton through the whole pipeline, and the strict errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egopose.errors import InputError
from egopose.geometry import quat_rotate
from egopose.mocap.asf_amc import find_asf, load_amc_motion, read_asf

CHAIN_ASF = """\
# a hand-written chain: root -> a -> b -> c
:version 1.10
:name chain
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  three bones, computed by hand in the tests
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name a
    direction 1 0 0
    length 2
    axis 0 0 90 XYZ
    dof rx ry rz
    limits (-180.0 180.0)
           (-180.0 180.0)
           (-180.0 180.0)
  end
  begin
    id 2
    name b
    direction 2 0 0
    length 1
    axis 0 0 0 XYZ
    dof rz
    limits (-180 180)
  end
  begin
    id 3
    name c
    direction 0 1 0
    length 0.5
    axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root a
    a b
    b c
  end
"""

CHAIN_AMC = """\
#!OML:ASF chain.asf
:FULLY-SPECIFIED
:DEGREES
1
root 10 20 30 0 0 0
a 0 0 0
b 0
2
root 10 20 30 0 0 0
a 90 0 90
b 90
3
root 0 0 0 90 0 90
a 0 0 0
b 0
"""


def _write(tmp_path, asf=CHAIN_ASF, amc=CHAIN_AMC, asf_name="chain.asf", amc_name="chain_01.amc"):
    (tmp_path / asf_name).write_text(asf)
    (tmp_path / amc_name).write_text(amc)
    return tmp_path / amc_name


def test_chain_positions_by_hand(tmp_path):
    m = load_amc_motion(_write(tmp_path))
    assert m.names == ["root", "a", "b", "c"]
    assert list(m.parents) == [-1, 0, 1, 2]
    assert m.fps == 120.0 and m.subject == "chain"
    assert m.meta == {"unit_m": pytest.approx(0.0254 / 0.45), "up": "y"}
    # rest: a runs +x for 2, b +x for 1 (its direction is normalised), c +y for 0.5
    np.testing.assert_allclose(m.rest_pos, [[0, 0, 0], [0, 0, 0], [2, 0, 0], [3, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(m.end_pos[3], [3, 0.5, 0], atol=1e-12)
    np.testing.assert_allclose(m.end_pos[:3], m.rest_pos[:3])
    # frame 0: zero rotations = the rest pose moved by the root translation
    np.testing.assert_allclose(m.positions[0], m.rest_pos + [10, 20, 30], atol=1e-12)
    # frame 1: a has axis C = Rz(90) (local x = world y, local y = world -x) and M = Rz(90)·Rx(90)
    # (rx applied first, about the local axes). Its bone, (0,-1,0) in local terms, goes to (0,0,-1) under
    # Rx(90) and stays there under Rz(90): world (0,0,-1). So b starts at (10,20,28). b (C = I) turns
    # by Rz(90) after a: its (1,0,0) -> D_a (0,1,0) = C Rz(90) Rx(90) (1,0,0) = C (0,1,0) = (-1,0,0).
    np.testing.assert_allclose(m.positions[1], [[10, 20, 30], [10, 20, 30], [10, 20, 28], [9, 20, 28]], atol=1e-9)
    # c has no dof: D_c = D_b; its bone (0,.5,0) -> D_a Rz(90) (0,.5,0) = D_a (-.5,0,0) = (0,0,.5)
    d = m.delta_rotations()
    np.testing.assert_allclose(quat_rotate(d[1, 3], [0, 0.5, 0]), [0, 0, 0.5], atol=1e-9)
    # frame 2: root RX 90 then RZ 90 about the fixed world axes: R = Rz(90)·Rx(90); x -> y, y -> z
    np.testing.assert_allclose(m.positions[2], [[0, 0, 0], [0, 0, 0], [0, 2, 0], [0, 3, 0]], atol=1e-9)
    np.testing.assert_allclose(quat_rotate(d[2, 3], [0, 0.5, 0]), [0, 0, 0.5], atol=1e-9)
    # the orientations are the bones' local frames: rest_quat = C, so a's local y is world -x at rest
    np.testing.assert_allclose(quat_rotate(m.rest_quat[1], [0, 1, 0]), [-1, 0, 0], atol=1e-12)


def test_radians_and_fps(tmp_path):
    amc = CHAIN_AMC.replace(":DEGREES", ":RADIANS").replace("a 90 0 90", f"a {math.pi / 2} 0 {math.pi / 2}")
    amc = amc.replace("b 90", f"b {math.pi / 2}")
    m = load_amc_motion(_write(tmp_path, amc=amc), fps=60)
    assert m.fps == 60.0
    np.testing.assert_allclose(m.positions[1, 3], [9, 20, 28], atol=1e-9)


# --- a CMU-like skeleton ------------------------------------------------------------------------
# (name, parent, direction, length, axis, dof); y up, the subject faces +z, its left is +x.
_LEFT = [
    ("lhipjoint", "root", (0.6, -0.8, 0.0), 2.4, (0, 0, 0), ""),
    ("lfemur", "lhipjoint", (0.34, -0.94, 0.0), 7.5, (0, 0, 20), "rx ry rz"),
    ("ltibia", "lfemur", (0.34, -0.94, 0.0), 7.5, (0, 0, 20), "rx"),
    ("lfoot", "ltibia", (0.1, -0.2, 0.97), 2.3, (-90, 0, 20), "rx rz"),
    ("ltoes", "lfoot", (0.0, 0.0, 1.0), 1.1, (-90, 0, 20), "rx"),
    ("lclavicle", "thorax", (0.95, 0.3, 0.0), 3.4, (0, 0, -20), "ry rz"),
    ("lhumerus", "lclavicle", (1.0, 0.0, 0.0), 5.2, (0, 0, 90), "rx ry rz"),
    ("lradius", "lhumerus", (1.0, 0.0, 0.0), 3.8, (0, 0, 90), "rx"),
    ("lwrist", "lradius", (1.0, 0.0, 0.0), 1.9, (0, 0, 90), "ry"),
    ("lhand", "lwrist", (1.0, 0.0, 0.0), 0.7, (0, 0, 90), "rx rz"),
    ("lfingers", "lhand", (1.0, 0.0, 0.0), 0.6, (0, 0, 90), "rx"),
    ("lthumb", "lwrist", (0.7, 0.0, 0.7), 0.8, (-45, 0, 90), "rx rz"),
]
_SPINE = [
    ("lowerback", "root", (0.0, 1.0, -0.05), 2.1, (0, 0, 0), "rx ry rz"),
    ("upperback", "lowerback", (0.0, 1.0, 0.0), 2.1, (0, 0, 0), "rx ry rz"),
    ("thorax", "upperback", (0.0, 1.0, 0.0), 2.1, (0, 0, 0), "rx ry rz"),
    ("lowerneck", "thorax", (0.0, 1.0, 0.1), 1.6, (0, 0, 0), "rx ry rz"),
    ("upperneck", "lowerneck", (0.0, 1.0, 0.0), 1.6, (0, 0, 0), "rx ry rz"),
    ("head", "upperneck", (0.0, 1.0, 0.0), 1.6, (0, 0, 0), "rx ry rz"),
]


def _mirror(b):
    name, parent, d, length, ax, dof = b
    r = lambda n: "r" + n[1:] if n[0] == "l" and n != "lowerback" else n  # noqa: E731
    return (r(name), r(parent), (-d[0], d[1], d[2]), length, (ax[0], -ax[1], -ax[2]), dof)


CMU_BONES = [b for b in _LEFT[:5]] + [_mirror(b) for b in _LEFT[:5]] + _SPINE + _LEFT[5:] + [_mirror(b) for b in _LEFT[5:]]


def cmu_asf() -> str:
    out = [":version 1.10", ":name VICON", ":units", "  mass 1.0", "  length 0.45", "  angle deg",
           ":documentation", "   CMU-like test skeleton", ":root", "   order TX TY TZ RX RY RZ", "   axis XYZ",
           "   position 0 0 0", "   orientation 0 0 0", ":bonedata"]
    for i, (name, _, d, length, ax, dof) in enumerate(CMU_BONES, 1):
        out += ["  begin", f"     id {i}", f"     name {name}", f"     direction {d[0]} {d[1]} {d[2]}",
                f"     length {length}", f"     axis {ax[0]} {ax[1]} {ax[2]}  XYZ"]
        if dof:
            out += [f"    dof {dof}"] + [f"    {'limits' if k == 0 else '      '} (-180.0 180.0)"
                                         for k in range(len(dof.split()))]
        out.append("  end")
    out += [":hierarchy", "  begin"]
    kids: dict[str, list[str]] = {}
    for name, parent, *_ in CMU_BONES:
        kids.setdefault(parent, []).append(name)
    out += [f"    {p} {' '.join(c)}" for p, c in kids.items()] + ["  end"]
    return "\n".join(out) + "\n"


def cmu_amc(frames: list[dict[str, list[float]]]) -> str:
    """Every bone with dofs in every frame; ``frames`` overrides values (root: 6)."""
    out = ["# test", ":FULLY-SPECIFIED", ":DEGREES"]
    for f, over in enumerate(frames, 1):
        out.append(str(f))
        out.append("root " + " ".join(str(v) for v in over.get("root", [0, 17, 0, 0, 0, 0])))
        for name, _, _, _, _, dof in CMU_BONES:
            if dof:
                vals = over.get(name, [0.0] * len(dof.split()))
                out.append(name + " " + " ".join(f"{v:.6f}" for v in vals))
    return "\n".join(out) + "\n"


def _rows(axis_deg, order="XYZ"):
    """Row-vector rotation (v' = v · R) of fixed-axis rotations applied in ``order``, built by hand."""
    out = np.eye(3)
    for a, ang in zip(order, axis_deg):
        c, s = math.cos(math.radians(ang)), math.sin(math.radians(ang))
        col = {"X": [[1, 0, 0], [0, c, -s], [0, s, c]], "Y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
               "Z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[a]
        out = out @ np.array(col).T  # row form: later rotations multiply on the right
    return out


def _acclaim_reference(values: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """The spec's formula, independently: per bone L = C⁻¹·M·C·B in row-vector 4x4 matrices, world
    transform W = L · W_parent; a bone starts at the origin of W. Returns bone start positions."""
    def homog(r=np.eye(3), t=(0, 0, 0)):
        h = np.eye(4)
        h[:3, :3], h[3, :3] = r, t
        return h

    bones = {n: (p, np.array(d) / np.linalg.norm(d) * length, ax, dof.split())
             for n, p, d, length, ax, dof in CMU_BONES}
    root = values["root"]
    world = {"root": homog(_rows(root[3:]), root[:3])}
    for name, (parent, _, ax, dof) in bones.items():  # CMU_BONES lists parents first
        c = homog(_rows(ax))
        m = homog(_rows(values.get(name, [0.0] * len(dof)), "".join(t[1].upper() for t in dof)))
        b = homog(t=bones[parent][1] if parent != "root" else (0, 0, 0))
        world[name] = np.linalg.inv(c) @ m @ c @ b @ world[parent]
    return {n: w[3, :3] for n, w in world.items()}


def test_cmu_matches_independent_acclaim_formula(tmp_path):
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(3):
        f = {n: list(rng.uniform(-70, 70, len(dof.split()))) for n, *_, dof in CMU_BONES if dof}
        f["root"] = [*rng.uniform(-20, 20, 3), *rng.uniform(-90, 90, 3)]
        frames.append(f)
    amc = _write(tmp_path, cmu_asf(), cmu_amc(frames), "16.asf", "16_22.amc")
    m = load_amc_motion(amc)
    assert m.subject == "16" and m.num_frames == 3 and m.num_joints == 31
    for t, f in enumerate(frames):
        ref = _acclaim_reference(f)
        for j, n in enumerate(m.names):
            np.testing.assert_allclose(m.positions[t, j], ref[n], atol=1e-6, err_msg=n)
    # delta_rotations() moves every rest bone vector onto the current one
    d = m.delta_rotations()
    for j in range(m.num_joints):
        for c in m.children(j):
            np.testing.assert_allclose(quat_rotate(d[:, j], m.rest_pos[c] - m.rest_pos[j]),
                                       m.positions[:, c] - m.positions[:, j], atol=1e-6)


def test_zero_rotations_give_rest_pose(tmp_path):
    m = load_amc_motion(_write(tmp_path, cmu_asf(), cmu_amc([{"root": [0, 0, 0, 0, 0, 0]}] * 2), "16.asf", "16_01.amc"))
    np.testing.assert_allclose(m.positions, np.broadcast_to(m.rest_pos, m.positions.shape), atol=1e-12)
    np.testing.assert_allclose(m.delta_rotations()[..., 0], 1.0, atol=1e-12)
    i = m.index
    np.testing.assert_allclose(m.rest_pos[i("lfemur")], m.rest_pos[i("lhipjoint")] + [1.44, -1.92, 0], atol=1e-9)
    assert m.end_pos[i("head")][1] > m.rest_pos[i("head")][1]  # leaves end at the bone tip
    np.testing.assert_allclose(m.end_pos[i("ltibia")], m.rest_pos[i("ltibia")])


def test_cmu_knee_flexion_through_pipeline(tmp_path):
    from egopose.humanoid.model import Humanoid
    from egopose.mocap.load import load_motions
    from egopose.humanoid.retarget import retarget

    n = 9  # 120 Hz -> 3 frames at 30 Hz, the last one exactly at input frame 8
    frames = [{"lfemur": [-30 * k / (n - 1), 0, 0], "ltibia": [60 * k / (n - 1)]} for k in range(n)]
    amc = _write(tmp_path, cmu_asf(), cmu_amc(frames), "07.asf", "07_01.amc")
    [(motion, roles)] = load_motions(amc)
    assert motion.meta["unit_m"] == pytest.approx(0.0254 / 0.45)
    assert motion.names[roles["shin_l"]] == "ltibia" and motion.names[roles["thigh_l"]] == "lfemur"
    assert motion.names[roles["forearm_r"]] == "rradius" and motion.names[roles["pelvis"]] == "root"
    # canonical world (z up, facing +x): the flexed shin points backwards, the flexed thigh forwards
    p = motion.positions[-1]
    assert (p[roles["foot_l"]] - p[roles["shin_l"]])[0] < -0.2
    assert (p[roles["shin_l"]] - p[roles["thigh_l"]])[0] > 0.1
    height = np.ptp(np.concatenate([motion.rest_pos, motion.end_pos])[:, 2])
    assert 1.3 < height < 1.9
    h = Humanoid.load()
    ref = retarget(motion, roles, h)
    [knee_l] = h.hinges_of("ltibia")
    [knee_r] = h.hinges_of("rtibia")
    assert ref.qpos[-1, knee_l.qpos_addr] == pytest.approx(math.radians(60), abs=math.radians(3))
    assert ref.qpos[0, knee_l.qpos_addr] == pytest.approx(0.0, abs=math.radians(3))
    assert abs(ref.qpos[-1, knee_r.qpos_addr]) < math.radians(3)


# --- finding the skeleton -----------------------------------------------------------------------
def test_find_asf(tmp_path):
    amc = tmp_path / "16_22.amc"
    amc.write_text(CHAIN_AMC)
    with pytest.raises(InputError, match="no .asf"):
        find_asf(amc)
    (tmp_path / "other.asf").write_text(CHAIN_ASF)
    assert find_asf(amc).name == "other.asf"  # the only one
    (tmp_path / "more.asf").write_text(CHAIN_ASF)
    with pytest.raises(InputError, match="16_22.amc.*cannot tell"):
        find_asf(amc)
    (tmp_path / "16.asf").write_text(CHAIN_ASF)
    assert find_asf(amc).name == "16.asf"
    assert load_amc_motion(amc, asf=tmp_path / "other.asf").num_frames == 3


# --- strict errors -------------------------------------------------------------------------------
def _error(tmp_path, asf=CHAIN_ASF, amc=CHAIN_AMC) -> InputError:
    with pytest.raises(InputError) as e:
        load_amc_motion(_write(tmp_path, asf, amc))
    return e.value


@pytest.mark.parametrize("asf, where, words", [
    (CHAIN_ASF.replace(":hierarchy", ":skeleton"), "line 43", "unknown section"),
    (CHAIN_ASF.replace("    length 1\n", "    length 1\n    colour red\n"), "line 32", "unknown keyword"),
    (CHAIN_ASF.replace("    b c", "    b c d"), "line 47", "'d'"),
    (CHAIN_ASF.replace("length 0.5", "length nan"), "line 40", "non-finite"),
    (CHAIN_ASF.replace("length 0.5", "length half"), "line 40", "expected numbers"),
    (CHAIN_ASF.replace("dof rz", "dof rz l"), "line 33", "unsupported"),
    (CHAIN_ASF.replace("    b c\n", ""), "line 36", "not connected"),
    (CHAIN_ASF.replace("  end\n:hierarchy", ":hierarchy"), "line 42", "missing 'end'"),
])
def test_asf_errors(tmp_path, asf, where, words):
    e = _error(tmp_path, asf=asf)
    assert "chain.asf" in str(e) and where in str(e) and words in str(e), str(e)


@pytest.mark.parametrize("amc, where, words", [
    (CHAIN_AMC.replace("b 90", "b 90 0"), ("line 11", "frame 1"), "dof line"),
    (CHAIN_AMC.replace("a 90 0 90", "a 90 zero 90"), ("line 10", "frame 1"), "expected numbers"),
    (CHAIN_AMC.replace("a 90 0 90", "a 90 nan 90"), ("line 10", "frame 1"), "non-finite"),
    (CHAIN_AMC.replace("a 90 0 90", "a 90 inf 90"), ("line 10", "frame 1"), "non-finite"),
    (CHAIN_AMC.replace("\n3\n", "\n4\n"), ("line 12", "frame 2"), "out of sequence"),
    (CHAIN_AMC.replace("b 90", "tail 90"), ("line 11", "frame 1"), "'tail' is not defined"),
    (CHAIN_AMC.rsplit("b 0", 1)[0], ("line 14", "frame 2"), "ends in the middle of frame number 3"),
    (CHAIN_AMC.replace("b 90\n", ""), ("line 11", "frame 1"), "incomplete"),
    (CHAIN_AMC.replace("a 90 0 90", "a 90 0 90\na 1 2 3"), ("line 11", "frame 1"), "twice"),
    (":FULLY-SPECIFIED\n:DEGREES\n", ("line 2",), "no frames"),
    ("root 0 0 0 0 0 0\n", ("line 1",), "before the first frame"),
])
def test_amc_errors(tmp_path, amc, where, words):
    e = _error(tmp_path, amc=amc)
    assert "chain_01.amc" in str(e) and words in str(e) and all(w in str(e) for w in where), str(e)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(InputError, match="nope.amc: file not found"):
        load_amc_motion(tmp_path / "nope.amc")
    e = _error(tmp_path, amc="\n  \n")
    assert "chain_01.amc: file is empty" in str(e)
    e = _error(tmp_path, asf="")
    assert "chain.asf: file is empty" in str(e)
    with pytest.raises(InputError, match="fps"):
        load_amc_motion(_write(tmp_path), fps=0)


def test_read_asf_shapes(tmp_path):
    (tmp_path / "16.asf").write_text(cmu_asf())
    s = read_asf(tmp_path / "16.asf")
    assert s.names[0] == "root" and len(s.names) == 31
    assert s.bones.shape == (31, 3) and s.axes.shape == (31, 4) and s.parents.shape == (31,)
    assert all(s.parents[j] < j for j in range(1, 31))
    assert s.dofs[s.names.index("ltibia")] == ["rx"] and s.dofs[0] == ["tx", "ty", "tz", "rx", "ry", "rz"]
