"""Dataset building: determinism, splits, stitching, user BVH folders, atomic output."""

from __future__ import annotations

import json

import numpy as np
import pytest

from egopose.cli import main
from egopose.data.build import build_embedded
from egopose.data.dataset import Dataset
from egopose.data.stitch import align_to, stitch
from egopose.geometry import heading_angle, quat_from_axis_angle


@pytest.fixture(scope="module")
def embedded(tmp_path_factory):
    return build_embedded(tmp_path_factory.mktemp("ds") / "a", progress=False)


def test_build_twice_gives_identical_arrays(embedded, tmp_path):
    again = build_embedded(tmp_path / "b", progress=False)
    assert again.manifest == embedded.manifest
    for name in embedded.take_names:
        a, b = embedded.take(name), again.take(name)
        assert np.array_equal(a.qpos, b.qpos) and np.array_equal(a.qvel, b.qvel)
        assert np.array_equal(a.source_pos, b.source_pos)


def test_embedded_subjects_and_splits(embedded):
    assert embedded.subjects == ["16", "47", "56", "69", "77"]
    total = 0
    for s in embedded.subjects:
        sp = embedded.split("single-subject", s)
        tr = sum(embedded.entry(n)["num_frames"] for n in sp["train"])
        te = sum(embedded.entry(n)["num_frames"] for n in sp["test"])
        assert abs(tr / (tr + te) - 0.8) < 0.01
        assert not set(sp["train"]) & set(sp["test"])
        cs = embedded.split("cross-subject", s)
        assert all(embedded.entry(n)["subject"] == s for n in cs["test"])
        assert all(embedded.entry(n)["subject"] != s for n in cs["train"])
        assert set(cs["train"]) | set(cs["test"]) == set(embedded.take_names)
        total += tr + te
    assert total == sum(embedded.entry(n)["num_frames"] for n in embedded.take_names)
    # subject 16's 15 short clips are one unsegmented sequence
    assert len(embedded.entry("cmu016_train0")["segments"]) > 10
    for n in embedded.take_names:
        assert embedded.entry(n)["num_frames"] <= 60 * 30


def test_stitched_takes_are_smooth(embedded, humanoid):
    for n in embedded.take_names:
        t = embedded.take(n)
        pos = humanoid.body_positions(t.qpos[::1])
        step = np.linalg.norm(np.diff(pos, axis=0), axis=-1).max()
        assert step < 0.25, n  # no body jumps more than 25 cm in 1/30 s (sprints reach ~0.2)
        lowest = humanoid.lowest_points(t.qpos)
        assert lowest.min() > -0.02


def test_align_and_blend_by_hand():
    yaw = quat_from_axis_angle(np.array([0, 0, 1.0]), np.array(1.0))
    a = np.zeros((5, 9))
    a[:, 3] = 1
    a[:, 0] = np.arange(5) * 0.1
    b = np.zeros((4, 9))
    b[:, 3:7] = yaw
    b[:, 1] = 3 + np.arange(4) * 0.1
    b[:, 7] = 2 * np.pi + 0.1  # a whole turn away: shifted back
    out = align_to(a[-1], b)
    np.testing.assert_allclose(out[0, :2], a[-1, :2])
    assert heading_angle(out[0, 3:7]) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(out[:, 7], 0.1)
    # b moved +y while facing 1 rad; turned to face 0, it moves along (sin 1, -cos 1)... i.e. rotated by -1 rad
    np.testing.assert_allclose(out[1, :2] - out[0, :2], 0.1 * np.array([np.sin(1.0), np.cos(1.0)]), atol=1e-12)
    q, spans, _ = stitch([a, b], blend=2)
    assert len(q) == 5 + 4 - 2 and spans == [(0, 5), (3, 7)]


def test_user_bvh_folder(bvh_dir, tmp_path, capsys):
    out = tmp_path / "mine"
    assert main(["data", "build", "--bvh", str(bvh_dir), "--out", str(out)]) == 0
    ds = Dataset(out)
    assert ds.subjects == ["1", "131"]
    assert len(ds.split("single-subject", "131")["test"]) >= 1
    assert str(out) in capsys.readouterr().out


def test_failed_build_leaves_nothing(tmp_path, bvh_dir):
    bad = tmp_path / "in"
    bad.mkdir()
    (bad / "a.bvh").write_text((bvh_dir / "cmu_131_01.bvh").read_text())
    (bad / "b.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    out = tmp_path / "out"
    assert main(["data", "build", "--bvh", str(bad), "--out", str(out), "--strict", "--no-cache"]) == 2
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_manifest_is_documented_json(embedded):
    m = json.loads((embedded.path / "manifest.json").read_text())
    assert m["format"] == "egopose-dataset" and m["version"] == 1 and m["fps"] == 30.0
    assert m["humanoid"]["name"] == "default" and m["humanoid"]["nq"] == 59


def test_rebuilding_keeps_derived_video_and_features(tmp_path):
    """The demo rebuilds the embedded dataset every run: rendered video and features must survive."""
    from egopose.data.build import build_embedded

    out = tmp_path / "cmu"
    build_embedded(out, progress=False)
    (out / "video" / "lab" / "x").mkdir(parents=True)
    (out / "video" / "lab" / "x" / "ego.npy").write_bytes(b"frames")
    (out / "features").mkdir()
    build_embedded(out, progress=False)
    assert (out / "video" / "lab" / "x" / "ego.npy").read_bytes() == b"frames" and (out / "features").is_dir()
    assert not list(tmp_path.glob(".cmu*"))  # no temporary or old folders left behind


def test_rebuilding_with_changed_takes_drops_stale_video_loudly(tmp_path, bvh_dir, capsys):
    import shutil

    from egopose.data.build import build_dataset, mocap_files_in

    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(bvh_dir / "cmu_131_01.bvh", src)
    out = tmp_path / "mine"
    build_dataset(out, mocap_files_in(src), progress=False)
    (out / "video").mkdir()
    shutil.copy(bvh_dir / "cmu_131_02.bvh", src)
    build_dataset(out, mocap_files_in(src), progress=False)
    assert not (out / "video").exists() and "dropping" in capsys.readouterr().err
