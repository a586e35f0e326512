"""The envpool-assets EPMOCAP1 reader."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from egopose.errors import InputError
from egopose.mocap.epmocap import clip_to_motion, cmu_walker, default_mocap_files, read_epmocap


def test_reads_every_clip():
    clips = read_epmocap(default_mocap_files()[1]) + read_epmocap(default_mocap_files()[0])
    assert len(clips) == 37
    subjects = sorted({c.name.split("_")[1] for c in clips})
    assert subjects == ["016", "047", "056", "069", "077"]
    for c in clips:
        assert c.fields["joints"].shape == (c.num_frames, 56) and c.dt == pytest.approx(0.03)


def test_joint_order_matches_the_walker():
    """Our forward kinematics of ``joints`` gives the body orientations the file stores (sizes are the
    subject's, orientations do not depend on them)."""
    model, names, _ = cmu_walker()
    assert [model.joint(i).name for i in range(1, model.njnt)][:4] == ["lfemurrz", "lfemurry", "lfemurrx", "ltibiarx"]
    c = read_epmocap(default_mocap_files()[1])[15]
    m = clip_to_motion(c, "x")
    stored = c.fields["body_quaternions"].reshape(-1, 31, 4)
    # the file lists bodies in its own order: every body we compute must be one of the stored ones
    dots = np.abs(np.einsum("tkc,tjc->tkj", stored, m.rotations))  # (T, stored k, ours j)
    best = dots.min(axis=0).max(axis=0)  # per body of ours: the stored body that matches on every frame
    assert best.min() > 1 - 1e-5
    # and a wrong joint order would not: shift the joints by one and the match breaks
    from egopose.mocap.epmocap import walker_kinematics

    q = np.concatenate([c.fields["position"], c.fields["quaternion"], np.roll(c.fields["joints"], 1, axis=1)], 1)
    _, wrong = walker_kinematics(q.astype(float))
    dots = np.abs(np.einsum("tkc,tjc->tkj", stored, wrong))
    assert dots.min(axis=0).max(axis=0).min() < 0.99
    assert 1.05 < m.meta["subject_scale"] < 1.4  # the recorded subject is larger than the stock walker


def _tiny(tmp_path, mutate=None):
    def s(x):
        b = x.encode()
        return struct.pack("<I", len(b)) + b

    T = 3
    body = b"EPMOCAP1" + struct.pack("<I", 1) + s("CMU_001_01") + struct.pack("<Id", T, 0.03) + struct.pack("<I", 3)
    q = np.tile([1.0, 0, 0, 0], (T, 1)).astype("<f4")
    for name, arr in (("position", np.zeros((T, 3), "<f4")), ("quaternion", q), ("joints", np.zeros((T, 56), "<f4"))):
        if mutate == "nan" and name == "joints":
            arr = arr.copy()
            arr[1, 5] = np.nan
        body += s(name) + struct.pack("<I", arr.shape[1]) + arr.tobytes()
    if mutate == "truncate":
        body = body[:-100]
    if mutate == "magic":
        body = b"EPMOCAP9" + body[8:]
    p = tmp_path / f"{mutate}.bin"
    p.write_bytes(body)
    return p


def test_tiny_file_round_trip(tmp_path):
    clips = read_epmocap(_tiny(tmp_path))
    assert len(clips) == 1 and clips[0].num_frames == 3


@pytest.mark.parametrize("case,needle", [("truncate", "truncated at byte"), ("magic", "not an EPMOCAP1"),
                                         ("nan", "non-finite")])
def test_bad_files(tmp_path, case, needle):
    p = _tiny(tmp_path, case)
    with pytest.raises(InputError, match=needle) as e:
        read_epmocap(p)
    assert str(p) in str(e.value)
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_epmocap(empty)
