"""Visual features: flow against known motion, flow direction under head yaw, the encoder's shape and
determinism, the per-take caches (reuse and invalidation), pretext targets, and bad input."""

from __future__ import annotations

import json
import os

import egopose  # noqa: F401  (headless GL default before MuJoCo is imported)
import cv2
import numpy as np
import pytest
import torch

from egopose.errors import InputError
from egopose.features import cache as feature_cache
from egopose.features.cache import features_for_take, psi_key
from egopose.features.cnn import (TARGET_NAMES, EncoderConfig, EncoderTrainConfig, FlowEncoder, load_encoder,
                                  motion_targets, save_encoder, train_encoder)
from egopose.features.flow import (FlowConfig, affine_pair, compute_flow, flow_for_take, flow_path, normalise,
                                   shift_matrix, synthetic_texture)
from egopose.geometry import quat_from_axis_angle, quat_mul

B = 16  # border left out of flow statistics


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
    cv2.setNumThreads(1)


# ---- (a) known sub-pixel shift -------------------------------------------------------------------------
@pytest.mark.parametrize("cfg", [FlowConfig(), FlowConfig("dis", "ultrafast"), FlowConfig("farneback")],
                         ids=lambda c: c.label())
def test_subpixel_shift_is_recovered(cfg):
    f0, f1, gt = affine_pair(synthetic_texture(128, seed=3), shift_matrix(1.3, -0.7))
    flow = compute_flow(np.stack([f0, f1]), cfg, normalised=False)
    assert flow.shape == (2, 128, 128, 2) and flow.dtype == np.float32
    assert not flow[0].any()  # first frame: zeros by convention
    mean = flow[1, B:-B, B:-B].reshape(-1, 2).mean(0)
    np.testing.assert_allclose(mean, [1.3, -0.7], atol=0.2)


def test_normalisation_is_pixels_over_five_percent_of_width_clipped():
    f0, f1, _ = affine_pair(synthetic_texture(128, seed=1), shift_matrix(1.3, -0.7))
    frames = np.stack([f0, f1])
    px = compute_flow(frames, normalised=False)
    norm = compute_flow(frames)
    np.testing.assert_allclose(norm, np.clip(px / (0.05 * 128), -2.0, 2.0), rtol=1e-6)
    big = normalise(np.full((1, 8, 128, 2), 100.0, np.float32), FlowConfig())
    assert big.max() == 2.0


# ---- (b) head yaw to the left moves the image content right ---------------------------------------------
def _homography_yaw_pair(theta: float, fovy: float = 100.0, size: int = 128):
    f = size / (2 * np.tan(np.radians(fovy) / 2))
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]])
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # OpenCV camera axes (x right, y down, z ahead)
    H = K @ R @ np.linalg.inv(K)  # where a pixel's scene point appears after the camera yaws left by theta
    tex = synthetic_texture(size, seed=5)
    warped = cv2.warpPerspective(tex, H, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    rgb = lambda g: np.repeat(g[..., None], 3, -1)
    return np.stack([rgb(tex), rgb(warped)]), f * np.tan(theta)


def test_yaw_left_gives_positive_horizontal_flow_synthetic():
    frames, expected_u = _homography_yaw_pair(0.04)
    flow = compute_flow(frames, normalised=False)[1, B:-B, B:-B]
    u, v = flow[..., 0].mean(), flow[..., 1].mean()
    assert u > 0 and abs(v) < 0.2 * u
    assert 0.8 * expected_u < u < 1.5 * expected_u  # off-centre pixels move a bit more than f·tanθ


def test_yaw_left_gives_positive_horizontal_flow_rendered(humanoid):
    render = pytest.importorskip("egopose.video.render")
    q = np.tile(humanoid.model.qpos0, (2, 1))  # the whole body (head and camera with it) turns left
    q[1, 3:7] = quat_mul(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.04), q[1, 3:7])
    try:
        res = render.render_take(humanoid, q, "lab", 0, config=render.RenderConfig(side=False, mp4=False))
    except Exception as e:  # no offscreen GL context on this machine
        if "OpenGL" in str(e) or "EGL" in str(e) or "GL" in type(e).__name__:
            pytest.skip(f"no offscreen rendering: {e}")
        raise
    flow = compute_flow(res["ego"], normalised=False)[1, B:-B, B:-B]
    assert flow[..., 0].mean() > 0.5
    assert flow[..., 0].mean() > 5 * abs(flow[..., 1].mean())


# ---- (c) encoder shape and determinism ------------------------------------------------------------------
def test_encoder_output_shape_and_full_resnet18_size():
    enc = FlowEncoder(EncoderConfig(width=8)).eval()
    with torch.no_grad():
        assert enc(torch.zeros(3, 2, 128, 128)).shape == (3, 128)
    full = FlowEncoder(EncoderConfig(width=64))
    n = sum(p.numel() for p in full.parameters())
    assert 11.0e6 < n < 11.5e6  # ResNet-18 without its 1000-way fc, 2 input channels, fc to 128


def _tiny_clips(seed: int = 0, n: int = 2, T: int = 6, size: int = 32):
    rng = np.random.default_rng(seed)
    return [(rng.standard_normal((T, size, size, 2)).astype(np.float16),
             rng.standard_normal((T, len(TARGET_NAMES))).astype(np.float32)) for _ in range(n)]


TINY = EncoderConfig(width=4)


def _train(seed: int):
    cfg = EncoderTrainConfig(epochs=2, batch_size=4, samples_per_epoch=8, seed=seed)
    return train_encoder(_tiny_clips(), FlowConfig(), TINY, cfg)


def _features(trained, x):
    with torch.no_grad():
        return trained.encoder(x).numpy()


def test_training_is_deterministic_for_a_seed(tmp_path):
    a, b, c = _train(0), _train(0), _train(1)
    x = torch.from_numpy(np.random.default_rng(9).standard_normal((4, 2, 32, 32)).astype(np.float32))
    for (ka, va), (kb, vb) in zip(a.encoder.state_dict().items(), b.encoder.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka
    np.testing.assert_array_equal(_features(a, x), _features(b, x))
    assert not np.allclose(_features(a, x), _features(c, x))
    save_encoder(tmp_path / "a", a)
    save_encoder(tmp_path / "b", b)
    assert a.weights_sha256 == b.weights_sha256  # identical files too
    loaded = load_encoder(tmp_path / "a")
    np.testing.assert_array_equal(_features(loaded, x), _features(a, x))
    assert loaded.config == TINY and loaded.flow == FlowConfig() and len(loaded.history) == 2


# ---- (d) caches ---------------------------------------------------------------------------------------
def _write_take(take_dir, seed: int = 0, T: int = 5, size: int = 48):
    tex = synthetic_texture(size + 16, seed)
    frames = [np.repeat(tex[t:t + size, 2 * t:2 * t + size, None], 3, -1) for t in range(T)]
    take_dir.mkdir(parents=True, exist_ok=True)
    np.save(take_dir / "ego.npy", np.stack(frames))


def test_feature_cache_reused_and_invalidated(tmp_path, monkeypatch):
    take = tmp_path / "video" / "lab" / "take0"
    _write_take(take)
    enc_dir = tmp_path / "enc"
    save_encoder(enc_dir, _train(0))
    calls = []
    real_encode = feature_cache.encode
    monkeypatch.setattr(feature_cache, "encode", lambda *a, **k: calls.append(1) or real_encode(*a, **k))

    psi = features_for_take(take, enc_dir)
    assert psi.shape == (5, 128) and psi.dtype == np.float32 and len(calls) == 1
    files = sorted(p.name for p in take.glob("psi_*.npy"))
    assert len(files) == 1
    mtime = (take / files[0]).stat().st_mtime_ns
    np.testing.assert_array_equal(features_for_take(take, enc_dir), psi)  # reused: no compute, file untouched
    assert len(calls) == 1 and (take / files[0]).stat().st_mtime_ns == mtime

    fast = FlowConfig("dis", "fast")  # a changed flow config: new flow and new ψ files
    features_for_take(take, enc_dir, fast)
    assert len(calls) == 2 and flow_path(take, fast).exists() and len(list(take.glob("psi_*.npy"))) == 2

    old_key = psi_key(FlowConfig(), load_encoder(enc_dir))
    save_encoder(enc_dir, _train(1))  # new weights in the same folder: new key, recomputed
    psi2 = features_for_take(take, enc_dir)
    assert len(calls) == 3 and psi_key(FlowConfig(), load_encoder(enc_dir)) != old_key
    assert not np.allclose(psi2, psi)

    _write_take(take, seed=7)  # re-rendered frames: same file name, recomputed in place
    psi3 = features_for_take(take, enc_dir)
    assert len(calls) == 4
    side = json.loads((take / f"psi_{psi_key(FlowConfig(), load_encoder(enc_dir))}.json").read_text())
    assert side["frames_sha256"] == feature_cache.file_sha256(take / "ego.npy")

    other = tmp_path / "other"  # without the flow cache: the same ψ, no flow file
    other.mkdir()
    os.link(take / "ego.npy", other / "ego.npy")
    np.testing.assert_allclose(features_for_take(other, enc_dir, keep_flow=False), psi3, atol=1e-2)
    assert not list(other.glob("flow_*"))


def test_dataset_features_in_two_processes_equal_one(tmp_path):
    """``features compute --workers 2``: the same flow and ψ files as in one process, and a rerun reuses them."""
    enc_dir = tmp_path / "enc"
    save_encoder(enc_dir, _train(0))
    for root in ("one", "two"):
        for k in range(3):
            _write_take(tmp_path / root / "video" / "lab" / f"take{k}", seed=k)
    one = feature_cache.features_for_dataset(tmp_path / "one", enc_dir, "lab")
    two = feature_cache.features_for_dataset(tmp_path / "two", enc_dir, "lab", workers=2)
    assert sorted(one) == sorted(two) == ["lab/take0", "lab/take1", "lab/take2"]
    for key in one:
        np.testing.assert_allclose(np.load(two[key]), np.load(one[key]), rtol=0, atol=1e-5)
        np.testing.assert_array_equal(np.load(flow_path(two[key].parent, FlowConfig())),
                                      np.load(flow_path(one[key].parent, FlowConfig())))
    assert not np.allclose(np.load(one["lab/take0"]), np.load(one["lab/take1"]))
    mtimes = {k: f.stat().st_mtime_ns for k, f in two.items()}
    feature_cache.features_for_dataset(tmp_path / "two", enc_dir, "lab", workers=2)
    assert {k: f.stat().st_mtime_ns for k, f in two.items()} == mtimes  # cached: nothing recomputed
    flows = feature_cache.features_for_dataset(tmp_path / "two", None, "lab", flow_only=True, workers=2)
    assert all(f == flow_path(two[k].parent, FlowConfig()) for k, f in flows.items())


def test_flow_cache_matches_direct_computation_and_is_reused(tmp_path):
    _write_take(tmp_path)
    flow = flow_for_take(tmp_path)
    direct = compute_flow(np.load(tmp_path / "ego.npy"))
    np.testing.assert_allclose(flow, direct, atol=2e-3)  # stored as float16
    mtime = flow_path(tmp_path, FlowConfig()).stat().st_mtime_ns
    flow_for_take(tmp_path)
    assert flow_path(tmp_path, FlowConfig()).stat().st_mtime_ns == mtime
    assert flow_for_take(tmp_path, mmap=True).dtype == np.float16


def test_encoder_with_swapped_weights_is_refused(tmp_path):
    save_encoder(tmp_path / "a", _train(0))
    save_encoder(tmp_path / "b", _train(1))
    os.replace(tmp_path / "b" / "encoder.safetensors", tmp_path / "a" / "encoder.safetensors")
    with pytest.raises(InputError, match="sha256"):
        load_encoder(tmp_path / "a")


# ---- pretext targets -----------------------------------------------------------------------------------
def test_motion_targets_of_a_turning_walk(humanoid):
    T, rate, speed = 6, 0.9, 1.2  # rad/s about the vertical, m/s along the world x axis
    q = np.tile(humanoid.model.qpos0, (T, 1))
    t = np.arange(T) / 30.0
    q[:, 3:7] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), rate * t)
    q[:, 0] = speed * t
    y = motion_targets(humanoid, q)
    assert y.shape == (T, len(TARGET_NAMES))
    col = {n: y[:, i] for i, n in enumerate(TARGET_NAMES)}
    np.testing.assert_allclose(col["root_yaw_rate"], rate, rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(y[:, :3], axis=1), rate, rtol=1e-4)  # the head turns with the body
    heading = rate * (t[:-1])  # backward differences use the heading at t-1
    np.testing.assert_allclose(col["root_linvel_fwd"][1:], speed * np.cos(heading), rtol=1e-3)
    np.testing.assert_allclose(col["root_linvel_left"][1:], -speed * np.sin(heading), atol=1e-3)
    np.testing.assert_allclose(y[0], y[1])


# ---- (e) bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize("frames, match", [
    (np.zeros((1, 64, 64, 3), np.uint8), "at least 2 frames"),
    (np.zeros((3, 64, 64, 3), np.float32), "uint8"),
    (np.zeros((3, 64, 64), np.uint8), r"\(T, H, W, 3\)"),
    (np.zeros((3, 8, 8, 3), np.uint8), "too small"),
    ([[0]], "NumPy array"),
])
def test_bad_frames_raise_input_error(frames, match):
    with pytest.raises(InputError, match=match):
        compute_flow(frames)


def test_bad_take_folder_names_the_file(tmp_path):
    with pytest.raises(InputError, match="ego.npy"):
        flow_for_take(tmp_path)
    np.save(tmp_path / "ego.npy", np.zeros((1, 32, 32, 3), np.uint8))
    with pytest.raises(InputError, match="at least 2 frames") as e:
        flow_for_take(tmp_path)
    assert "ego.npy" in str(e.value)
    with pytest.raises(InputError, match="encoder"):
        load_encoder(tmp_path / "nothing")
