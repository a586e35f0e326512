"""BVH reading: values, channel orders, axes, units, frame rates, and every kind of bad file."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.cli import main
from egopose.errors import InputError
from egopose.geometry import quat_rotate
from egopose.mocap.bvh import bvh_to_motion, read_bvh, write_bvh

TWO_BONE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Knee
  {
    OFFSET 0 -10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 -10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0083333
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 0 90
"""


def write(tmp_path, text, name="x.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_forward_kinematics_by_hand(tmp_path):
    m = bvh_to_motion(read_bvh(write(tmp_path, TWO_BONE)))
    assert m.fps == pytest.approx(120.0, rel=1e-4)
    np.testing.assert_allclose(m.positions[0], [[1, 2, 3], [1, -8, 3]])
    # frame 1: root turned 90° about z, so the knee offset (0,-10,0) points along +x
    np.testing.assert_allclose(m.positions[1, 1], [11, 2, 3], atol=1e-9)
    # the knee's own 90° about x then turns the end site (0,-10,0) -> (0,0,-10) locally, then root z-turn
    end = m.positions[1, 1] + quat_rotate(m.rotations[1, 1], np.array([0.0, -10.0, 0.0]))
    np.testing.assert_allclose(end, [11, 2, -7], atol=1e-9)
    np.testing.assert_allclose(m.end_pos[1], [0, -20, 0])


def test_channel_order_is_respected(tmp_path):
    """Same rotation written as ZYX and as XYZ channels gives the same positions."""
    from scipy.spatial.transform import Rotation

    angles_zyx = np.array([30.0, -20.0, 45.0])
    xyz = Rotation.from_euler("ZYX", angles_zyx, degrees=True).as_euler("XYZ", degrees=True)
    a = TWO_BONE.replace("1 2 3 90 0 0 0 0 90", "1 2 3 0 0 0 " + " ".join(map(str, angles_zyx)))
    b = a.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Xrotation Yrotation Zrotation")
    b = b.replace("1 2 3 0 0 0 " + " ".join(map(str, angles_zyx)), "1 2 3 0 0 0 " + " ".join(f"{v:.10f}" for v in xyz))
    ma = bvh_to_motion(read_bvh(write(tmp_path, a, "a.bvh")))
    mb = bvh_to_motion(read_bvh(write(tmp_path, b, "b.bvh")))
    np.testing.assert_allclose(np.abs(np.sum(ma.rotations * mb.rotations, -1)), 1.0, atol=1e-9)


def test_real_cmu_file(bvh_dir):
    b = read_bvh(bvh_dir / "cmu_131_01.bvh")
    assert len(b.names) == 31 and b.values.shape == (994, 96)
    m = bvh_to_motion(b)
    assert m.positions.shape == (994, 31, 3)
    # the root's position channels are the Hips position
    np.testing.assert_allclose(m.positions[:, 0], b.values[:, :3])


def test_write_read_round_trip(tmp_path, bvh_dir):
    b = read_bvh(bvh_dir / "cmu_131_01.bvh")
    m = bvh_to_motion(b)
    from egopose.geometry import quat_conj, quat_mul

    loc = m.rotations.copy()
    for j, p in enumerate(m.parents):
        if p >= 0:
            loc[:, j] = quat_mul(quat_conj(m.rotations[:, p]), m.rotations[:, j])
    out = tmp_path / "rt.bvh"
    write_bvh(out, m.names, m.parents, b.offsets, b.end_sites, m.positions[:50, 0], loc[:50], fps=m.fps)
    m2 = bvh_to_motion(read_bvh(out))
    np.testing.assert_allclose(m2.positions, m.positions[:50], atol=1e-4)


# ---- bad input: one clear error naming the file and the line or frame; exit 2; nothing written -----

def _bad_files(tmp_path, bvh_dir):
    good = (bvh_dir / "cmu_131_01.bvh").read_text().splitlines()
    first = next(i for i, l in enumerate(good) if l.startswith("Frame Time")) + 1
    truncated = "\n".join(good[: first + 5] + [" ".join(good[first + 5].split()[:40])])
    wrong = good[: first + 10] + [" ".join(good[first + 10].split()[:-3])] + good[first + 11:]
    nan = good[: first + 7] + [good[first + 7].replace(good[first + 7].split()[10], "nan", 1)] + good[first + 8:]
    unknown = good[:3] + ["\tMYKEYWORD 1 2 3"] + good[3:]
    return {
        "truncated": ("\n".join(truncated.splitlines()), ("truncated", f"line {first + 6}", "frame 5")),
        "wrong_count": ("\n".join(wrong), ("wrong number of values", f"line {first + 11}", "frame 10")),
        "nan": ("\n".join(nan), ("non-finite", f"line {first + 8}", "frame 7")),
        "unknown_keyword": ("\n".join(unknown), ("unknown keyword 'MYKEYWORD'", "line 4")),
        "empty": ("", ("empty",)),
    }


@pytest.mark.parametrize("case", ["truncated", "wrong_count", "nan", "unknown_keyword", "empty"])
def test_bad_bvh_raises_with_position(tmp_path, bvh_dir, case):
    text, needles = _bad_files(tmp_path, bvh_dir)[case]
    p = write(tmp_path, text, f"{case}.bvh")
    with pytest.raises(InputError) as e:
        read_bvh(p)
    msg = str(e.value)
    assert str(p) in msg
    for n in needles:
        assert n in msg, msg


@pytest.mark.parametrize("case", ["truncated", "wrong_count", "nan", "unknown_keyword", "empty", "missing"])
def test_bad_bvh_cli_exit_2_and_no_output(tmp_path, bvh_dir, capsys, case):
    if case == "missing":
        p = tmp_path / "nope.bvh"
    else:
        p = write(tmp_path, _bad_files(tmp_path, bvh_dir)[case][0], f"{case}.bvh")
    out_dir = tmp_path / "out"
    assert main(["mocap", "import", str(p), "--out", str(out_dir)]) == 2
    err = capsys.readouterr().err
    assert err.count("error") == 1 and str(p) in err
    assert not out_dir.exists()
    xml = tmp_path / "h.xml"
    assert main(["humanoid", "build", "--bvh", str(p), "--out", str(xml)]) == 2
    assert not xml.exists() and not list(tmp_path.glob(".h.xml*"))
