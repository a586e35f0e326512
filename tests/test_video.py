"""Egocentric video: seeded scenes, the head camera, side-view keypoints, real video import, contact sheet.

Small and fast: 20-60 frames at 128x128 / 160x120 on Mesa's CPU rasteriser, videos of 64x48 pixels.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from egopose.errors import InputError  # noqa: E402
from egopose.geometry import quat_angle, quat_conj, quat_mul  # noqa: E402
from egopose.video.camera import KEYPOINT_NAMES, camera_of, project  # noqa: E402
from egopose.video.render import (RenderConfig, _CameraRenderer, render_dataset, render_take,  # noqa: E402
                                  scene_for_take)
from egopose.video.scene import make_scene  # noqa: E402

N = 20


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    from egopose.data.build import build_embedded

    return build_embedded(tmp_path_factory.mktemp("video") / "ds", progress=False)


@pytest.fixture(scope="module")
def qpos(ds):
    return ds.take(ds.take_names[0]).qpos


@pytest.fixture(scope="module")
def lab(humanoid, qpos):
    return render_take(humanoid, qpos[:N], "lab", 7)


@pytest.fixture(scope="module")
def wild(humanoid, qpos):
    return render_take(humanoid, qpos[:N], "wild", 7)


def _head_motion(humanoid, qpos):
    """Per-frame head rotation angle (rad) + translation (m) / 2 m (a typical scene depth). Shape: (T-1,)"""
    d, i = humanoid.make_data(), humanoid.body_id("head")
    pos, quat = [], []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(humanoid.model, d)
        pos.append(d.xpos[i].copy())
        quat.append(d.xquat[i].copy())
    pos, quat = np.array(pos), np.array(quat)
    return quat_angle(quat_mul(quat_conj(quat[:-1]), quat[1:])) + np.linalg.norm(np.diff(pos, axis=0), axis=1) / 2


def _frame_diff(frames):
    return np.abs(np.diff(frames.astype(np.float32), axis=0)).mean(axis=(1, 2, 3))


# ---- rendering ------------------------------------------------------------------------------------------
def test_frames_are_not_blank(lab, wild):
    for res in (lab, wild):
        for frames, shape in ((res["ego"], (N, 128, 128, 3)), (res["side"], (N, 120, 160, 3))):
            assert frames.shape == shape and frames.dtype == np.uint8
            assert frames.std() > 8  # a blank frame has ~0
            assert len(np.unique(frames[0].reshape(-1, 3), axis=0)) > 200


def _turning(q0, steps_deg):
    """q0 turned in place about the vertical by cumulative yaw steps (degrees). Shape: (len(steps) + 1, nq)"""
    out, yaw = [q0.copy()], 0.0
    for s in steps_deg:
        yaw += np.deg2rad(s)
        q = q0.copy()
        q[3:7] = quat_mul(np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]), q0[3:7])
        out.append(q)
    return np.array(out)


def test_head_camera_moves_with_the_head(humanoid, ds, qpos):
    cfg = RenderConfig(side=False)
    # turning in place at speeds 0..3 degrees per frame: the picture changes in proportion
    q = _turning(qpos[0], np.repeat([0, 2, 0.5, 3, 0, 1, 2.5, 0.5], 3))
    res = render_take(humanoid, q, "lab", 3, config=cfg)
    assert np.corrcoef(_head_motion(humanoid, q), _frame_diff(res["ego"]))[0, 1] > 0.9
    # mocap: the first take whose head motion varies (a steady walk has nothing to correlate with)
    for name in ds.take_names:
        q = ds.take(name).qpos[:60]
        motion = _head_motion(humanoid, q)
        if motion.std() > 0.45 * motion.mean():
            break
    res = render_take(humanoid, q, "lab", 3, config=cfg)
    assert np.corrcoef(motion, _frame_diff(res["ego"]))[0, 1] > 0.3
    still = render_take(humanoid, np.repeat(q[10:11], 6, axis=0), "lab", 3, config=cfg)
    assert _frame_diff(still["ego"]).max() < 0.5
    assert _frame_diff(res["ego"]).mean() > 5 * (_frame_diff(still["ego"]).max() + 0.1)


def test_egocentric_camera_looks_forward_and_down(humanoid, qpos):
    from egopose.humanoid.builder import CAMERA_TILT_DEG

    cfg, model, _ = scene_for_take(humanoid, qpos[:N], "lab", 0)
    d = mujoco.MjData(model)
    pitches = []
    for q in (model.qpos0, *qpos[:N]):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        mujoco.mj_camlight(model, d)
        cam = camera_of(model, d, "egocentric", (128, 128))
        view = -cam.xmat[:, 2]
        head = d.xmat[humanoid.body_id("head")].reshape(3, 3)
        assert cam.fovy == pytest.approx(100.0)
        assert view @ head[:, 0] > 0.9  # along the head's forward (x) axis
        pitches.append(np.degrees(np.arcsin(view[2])))
    assert pitches[0] == pytest.approx(-CAMERA_TILT_DEG, abs=0.5)  # the rest pose: the mount's own tilt
    # in motion the wearer carries the head lower than the rest pose: forward and down, horizon in view
    assert -50 < np.median(pitches[1:]) < -5


@pytest.mark.parametrize("camera, size", [("side", (160, 120)), ("egocentric", (128, 128))])
def test_projection_lands_on_a_rendered_marker(humanoid, qpos, camera, size):
    cfg, model, _ = scene_for_take(humanoid, qpos[:N], "lab", 1)
    d = mujoco.MjData(model)
    d.qpos[:] = qpos[5]
    mujoco.mj_kinematics(model, d)
    mujoco.mj_camlight(model, d)
    cam = camera_of(model, d, camera, size)
    r = _CameraRenderer(model, size, camera)
    try:
        for dx, dy, dist in ((0.3, 0.2, 1.5), (-0.4, -0.1, 1.2), (0.0, 0.0, 1.0)):  # in front of the floor
            p = cam.pos + dist * -cam.xmat[:, 2] + dx * cam.xmat[:, 0] + dy * cam.xmat[:, 1]
            r.update_scene(d)
            base = r.render()
            r.update_scene(d)
            r.add_sphere(p, 2.5 * dist / cam.focal, (0.0, 1.0, 0.0, 1.0))  # 2.5 px radius
            img = r.render()
            ys, xs = np.nonzero(np.abs(img.astype(int) - base).sum(-1) > 0)
            u, v = project(p[None, None], cam)[0][0, 0]
            assert len(xs) >= 4, (dx, dy, dist)
            assert abs(xs.mean() - u) < 0.6 and abs(ys.mean() - v) < 0.6, (xs.mean(), ys.mean(), u, v)
    finally:
        r.close()


def test_side_keypoints_land_on_the_humanoid(humanoid, qpos, lab):
    cfg, model, _ = scene_for_take(humanoid, qpos[:N], "lab", 7)
    d = mujoco.MjData(model)
    r = _CameraRenderer(model, (160, 120), "side")
    body = np.flatnonzero(model.geom_bodyid > 0)
    hits = total = 0
    try:
        for t in (0, 10, 19):
            d.qpos[:] = qpos[t]
            mujoco.mj_kinematics(model, d)
            mujoco.mj_camlight(model, d)
            model.geom_rgba[body, 3] = 1.0
            r.update_scene(d)
            with_h = r.render()
            assert np.array_equal(with_h, lab["side"][t])  # the same scene render_take used
            model.geom_rgba[body, 3] = 0.0  # alpha 0: not drawn
            r.update_scene(d)
            without = r.render()
            changed = np.abs(with_h.astype(int) - without).sum(-1) > 0
            for (u, v), ok in zip(lab["keypoints"][t], lab["visible"][t]):
                if ok:
                    x, y = int(round(u)), int(round(v))
                    hits += changed[max(0, y - 1):y + 2, max(0, x - 1):x + 2].any()
                    total += 1
    finally:
        r.close()
        model.geom_rgba[body, 3] = 1.0
    assert lab["keypoints"].shape == (N, len(KEYPOINT_NAMES), 2) and lab["keypoints"].dtype == np.float32
    assert total >= 0.9 * 3 * len(KEYPOINT_NAMES) and hits / total > 0.95


def test_same_seed_same_scene_and_frames(humanoid, qpos, lab, wild):
    for fam, ref in (("lab", lab), ("wild", wild)):
        again = render_take(humanoid, qpos[:N], fam, 7, config=RenderConfig(side=False))
        assert np.array_equal(again["ego"], ref["ego"])
        other = render_take(humanoid, qpos[:N], fam, 8, config=RenderConfig(side=False))
        assert np.abs(other["ego"].astype(int) - ref["ego"]).mean() > 5
    path = qpos[:, :3]
    m1, i1 = make_scene(humanoid.path, "wild", 5, path)
    m2, i2 = make_scene(humanoid.path, "wild", 5, path)
    for field in ("geom_pos", "geom_size", "geom_rgba", "tex_data", "light_dir", "cam_pos"):
        assert np.array_equal(getattr(m1, field), getattr(m2, field)), field
    assert json.dumps({k: v for k, v in i1.items() if k != "side_track"}, sort_keys=True) == \
        json.dumps({k: v for k, v in i2.items() if k != "side_track"}, sort_keys=True)


def test_lab_and_wild_look_different(lab, wild):
    mean_lab, mean_wild = lab["ego"].reshape(-1, 3).mean(0), wild["ego"].reshape(-1, 3).mean(0)
    assert np.abs(mean_lab - mean_wild).max() > 10
    assert lab["meta"]["augment"] is False and wild["meta"]["augment"] is True


@pytest.mark.parametrize("family", ["lab", "wild"])
def test_objects_keep_clear_of_the_motion_area(humanoid, ds, family):
    for name in ds.take_names:
        path = ds.take(name).qpos[:, :3]
        model, info = make_scene(humanoid.path, family, 11, path)
        assert info["objects"] and info["min_clearance"] >= 1.5 - 1e-9
        if family == "lab":
            lo, hi = np.array(info["room"][:2]), np.array(info["room"][2:])
            assert (path[:, :2] > lo + 1.5).all() and (path[:, :2] < hi - 1.5).all()
            assert (info["side_track"][:, :2] > lo).all() and (info["side_track"][:, :2] < hi).all()
        assert model.vis.quality.shadowsize == 0 and model.vis.quality.offsamples == 0
        assert not model.light_castshadow.any() and not model.mat_reflectance.any()


def test_render_take_writes_a_complete_folder(humanoid, qpos, tmp_path):
    out = tmp_path / "take"
    res = render_take(humanoid, qpos[:12], "wild", 2, ego_size=(64, 64), side_size=(80, 60), out_dir=out, name="t")
    files = {p.name for p in out.iterdir()}
    assert {"ego.npy", "ego.mp4", "side.mp4", "keypoints.npy", "keypoints_visible.npy", "side_camera.npz",
            "meta.json"} <= files
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folders left
    assert np.array_equal(np.load(out / "ego.npy"), res["ego"]) and res["ego"].shape == (12, 64, 64, 3)
    assert np.load(out / "keypoints.npy").shape == (12, 15, 2)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["family"] == "wild" and meta["fps"] == 30.0 and meta["ego"]["size"] == [64, 64]
    assert meta["keypoints"]["names"] == list(KEYPOINT_NAMES) and meta["ego"]["fovy"] == pytest.approx(100)
    with pytest.raises(InputError, match="even"):
        render_take(humanoid, qpos[:3], "lab", 0, ego_size=(63, 64), out_dir=tmp_path / "bad")
    with pytest.raises(InputError, match="family"):
        render_take(humanoid, qpos[:3], "moon", 0, out_dir=tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_render_dataset(ds, tmp_path):
    name = min(ds.take_names, key=lambda n: ds.entry(n)["num_frames"])
    outs = render_dataset(ds.path, "lab", seed=1, takes=[name], out_root=tmp_path / "v",
                          config=RenderConfig(ego_size=(32, 32), side_size=(32, 24), mp4=False), progress=False)
    assert outs == [tmp_path / "v" / "lab" / name]
    meta = json.loads((outs[0] / "meta.json").read_text())
    assert meta["num_frames"] == ds.entry(name)["num_frames"] and meta["base_seed"] == 1
    with pytest.raises(InputError, match="no take"):
        render_dataset(ds.path, "lab", takes=["nope"], out_root=tmp_path / "v", progress=False)


def test_render_in_several_scenes(ds, tmp_path):
    import filecmp

    from egopose.pipelines import render_video

    name = min(ds.take_names, key=lambda n: ds.entry(n)["num_frames"])
    kw = dict(family="lab", size=(32, 32), takes=[name], ego_only=True, progress=False, echo=lambda m: None)
    one = render_video(ds.path, out=tmp_path / "one", **kw)
    two = render_video(ds.path, out=tmp_path / "two", scenes=2, **kw)
    assert one == [tmp_path / "one" / "lab" / name]
    assert two == [tmp_path / "two" / "lab" / name, tmp_path / "two" / "lab-1" / name]
    assert filecmp.cmp(one[0] / "ego.npy", two[0] / "ego.npy", shallow=False)  # scene 0 is today's, bit for bit
    a, b = np.load(two[0] / "ego.npy"), np.load(two[1] / "ego.npy")
    assert a.shape == b.shape and np.abs(a.astype(np.int16) - b).mean() > 10  # another room
    m0, m1 = (json.loads((d / "meta.json").read_text()) for d in two)
    assert m0["seed"] != m1["seed"] and m1["scene_index"] == 1 and "scene_index" not in m0
    assert m0["family"] == m1["family"] == "lab"


# ---- real video import ------------------------------------------------------------------------------------
def _write_video(path: Path, fps: float, n: int, size=(64, 48), noise: bool = False):
    import imageio.v2 as imageio

    w, h = size
    rng = np.random.default_rng(0)
    with imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=1,
                            ffmpeg_log_level="error") as wr:
        for i in range(n):  # top half: grey level 4 * index; bottom half: a moving bar (or noise)
            f = np.zeros((h, w, 3), np.uint8)
            f[: h // 2] = (4 * i) % 256
            f[h // 2:, (2 * i) % w] = 255
            if noise:
                f[h // 2:] = rng.integers(0, 256, f[h // 2:].shape)
            wr.append_data(f)
    return path


@pytest.mark.parametrize("fps, n, expected", [(60, 60, 30), (24, 24, 30), (30, 15, 15), (60, 45, 22)])
def test_import_resamples_to_30fps(tmp_path, fps, n, expected):
    from egopose.video.io import import_video

    src = _write_video(tmp_path / f"v{fps}.mp4", fps, n)
    out = tmp_path / "out"
    frames = import_video(src, out_dir=out, size=(32, 32))
    assert frames.shape == (expected, 32, 32, 3) and frames.dtype == np.uint8
    assert np.array_equal(np.load(out / "ego.npy"), frames)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["source_fps"] == fps and meta["source_frames"] == n and meta["num_frames"] == expected
    assert meta["crop"] == [8, 0, 48, 48]  # centre square of 64x48
    index = np.round(frames[:, :12].mean(axis=(1, 2, 3)) / 4).astype(int)  # which input frame each one is
    assert np.array_equal(index, np.round(np.arange(expected) * fps / 30).astype(int))  # the nearest in time
    frames_wide = import_video(src, size=(64, 48))
    assert frames_wide.shape == (expected, 48, 64, 3)


def test_import_with_fps_override(tmp_path):
    from egopose.video.io import import_video

    src = _write_video(tmp_path / "v.mp4", 30, 30)
    assert len(import_video(src, size=(32, 32), input_fps=15.0)) == 60  # taken as 2 s long


def _bad_inputs(tmp_path: Path) -> dict[str, Path]:
    import cv2

    good = _write_video(tmp_path / "good.mp4", 30, 30)
    out = {"missing": tmp_path / "missing.mp4"}
    (out.setdefault("zero", tmp_path / "zero.mp4")).write_bytes(b"")
    out["random"] = tmp_path / "random.mp4"
    out["random"].write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    out["text"] = tmp_path / "notes.mp4"
    out["text"].write_text("this is not a video\n" * 50)
    out["png"] = tmp_path / "frame.png"
    cv2.imwrite(str(out["png"]), np.zeros((48, 64, 3), np.uint8))
    data = good.read_bytes()
    out["truncated"] = tmp_path / "truncated.mp4"
    out["truncated"].write_bytes(data[: len(data) // 2])
    out["empty"] = tmp_path / "empty.avi"
    w = cv2.VideoWriter(str(out["empty"]), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    w.release()
    return out


@pytest.mark.parametrize("kind, message", [
    ("missing", "not found"), ("zero", "0 bytes"), ("random", "cannot be opened"), ("text", "text file"),
    ("png", "image"), ("truncated", "truncated"), ("empty", "no video frames")])
def test_import_rejects_bad_inputs(tmp_path, kind, message):
    from egopose.video.io import import_video

    path = _bad_inputs(tmp_path)[kind]
    out = tmp_path / "out"
    with pytest.raises(InputError, match=message) as e:
        import_video(path, out_dir=out)
    assert path.name in str(e.value)
    assert not out.exists()


@pytest.mark.parametrize("kind", ["missing", "zero", "random", "text", "png", "truncated", "empty"])
def test_import_command_exits_2_and_writes_nothing(tmp_path, capsys, kind):
    from egopose.cli import main

    path = _bad_inputs(tmp_path)[kind]
    out = tmp_path / "out"
    assert main(["video", "import", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("egopose: error:") == 1 and path.name in err
    assert not out.exists()


def test_import_rejects_a_truncated_faststart_mp4_naming_the_frame(tmp_path):
    import subprocess

    import imageio_ffmpeg

    from egopose.video.io import import_video

    src = _write_video(tmp_path / "src.mp4", 30, 60, noise=True)  # frames of similar size
    fs = tmp_path / "fs.mp4"  # index first: the cut file still opens, and decodes fewer frames
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-i", str(src), "-c", "copy",
                    "-movflags", "+faststart", str(fs)], check=True)
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(fs.read_bytes()[: fs.stat().st_size // 2])
    with pytest.raises(InputError, match="truncated") as e:
        import_video(cut)
    assert e.value.frame is not None and 0 < e.value.frame < 60 and "cut.mp4" in str(e.value)


def test_import_rejects_unknown_frame_rate_unless_given(tmp_path):
    import struct

    import cv2

    from egopose.video.io import import_video

    path = tmp_path / "rate0.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for i in range(10):
        w.write(np.full((48, 64, 3), 20 * i, np.uint8))
    w.release()
    b = bytearray(path.read_bytes())
    i = b.index(b"strh")
    b[i + 28:i + 36] = struct.pack("<II", 1, 0)  # dwScale 1, dwRate 0: FFmpeg would silently say 25 fps
    path.write_bytes(bytes(b))
    with pytest.raises(InputError, match="--fps"):
        import_video(path)
    assert len(import_video(path, size=(32, 32), input_fps=10.0)) == 30


# ---- contact sheet ----------------------------------------------------------------------------------------
def test_contact_sheet(humanoid, qpos, tmp_path):
    from egopose.viz.contact_sheet import contact_sheet

    cfg = RenderConfig(mp4=True)
    a = render_take(humanoid, qpos[:8], "lab", 1, out_dir=tmp_path / "lab", config=cfg)
    b = render_take(humanoid, qpos[:8], "wild", 1, out_dir=tmp_path / "wild", config=cfg)
    png = contact_sheet(a["out_dir"], b["out_dir"], tmp_path / "sheet.png", frames=3)
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] == 3 * 128 and png.stat().st_size < 600_000
    with pytest.raises(InputError, match="rendered take"):
        contact_sheet(tmp_path, None, tmp_path / "x.png")
