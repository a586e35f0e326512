"""Streaming estimation (``egopose stream``): the look-ahead context, the same numbers as offline estimation for the
same F output, forecasts that never make estimation wait, every source (a fake camera device included), bad input."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from egopose.cli import main
from egopose.pipelines import default_model_dir

MODEL = default_model_dir()
pytestmark = pytest.mark.skipif(not (MODEL / "policy").is_dir(), reason="no shipped estimation model")


def panning_frames(T: int = 60, size: int = 128, seed: int = 0) -> np.ndarray:
    """A textured scene panning right and down by a varying amount: (T, size, size, 3) uint8."""
    from egopose.features.flow import synthetic_texture

    tex = synthetic_texture(2 * size, seed)
    offs = np.cumsum(2 + 1.5 * np.sin(np.arange(T) / 5.0)).astype(int) % size
    return np.stack([np.repeat(tex[o // 2:o // 2 + size, o:o + size, None], 3, -1) for o in offs])


@pytest.fixture(scope="module")
def model():
    from egopose.infer.estimate import EstimationModel

    return EstimationModel.load(MODEL)


@pytest.fixture(scope="module")
def frames():
    return panning_frames()


@pytest.fixture(scope="module")
def psi(model, frames):
    return model.psi(frames)


def test_context_with_full_lookahead_is_the_offline_bilstm(model, psi):
    from egopose.stream.context import LookaheadContext

    z, phi = model.regressor.predict(psi)
    ctx = LookaheadContext(model.regressor, lookahead=len(psi))
    out = [o for p in psi for o in ctx.push(p)]
    assert out == []  # nothing is complete before the look-ahead is there
    out = ctx.flush()
    assert [k for k, _, _ in out] == list(range(len(psi)))
    np.testing.assert_allclose(np.array([o[2] for o in out]), phi, atol=2e-5)
    np.testing.assert_allclose(np.array([o[1] for o in out]), z, atol=2e-4)


@pytest.mark.parametrize("L", [0, 3, 10])
def test_context_backward_direction_reads_exactly_the_lookahead(model, psi, L):
    """φ_k is out when frame k + L is in, and equals the offline BiLSTM over frames 0 … k + L."""
    from egopose.stream.context import LookaheadContext

    ctx = LookaheadContext(model.regressor, lookahead=L)
    for t, p in enumerate(psi[:30]):
        got = ctx.push(p)
        if t < L:
            assert got == []
            continue
        (k, z, phi), = got
        assert k == t - L
        z_off, phi_off = model.regressor.predict(psi[:t + 1])
        np.testing.assert_allclose(phi, phi_off[k], atol=2e-5)
        np.testing.assert_allclose(z, z_off[k], atol=2e-4)
    # the causal context differs from the offline one: the check above is not vacuous
    if L == 0:
        assert np.abs(phi - model.regressor.predict(psi)[1][k]).max() > 1e-2


@pytest.mark.parametrize("L", [10, 0])
def test_streaming_gives_offline_estimation_numbers_for_the_same_context(model, psi, L):
    from egopose.infer.estimate import simulate_estimate
    from egopose.stream.estimator import StreamEstimator, stream_context

    se = StreamEstimator(model, lookahead=L)
    got = []
    for t, p in enumerate(psi):
        got += se.push_psi(p)
        # frame k ≥ 1 is out once frame k + L + 1 is in (its value reads F's output for k + 1); frame 0 at L
        assert len(got) == (0 if t < L else max(1, t - L))
    got += se.finish()
    assert [r.frame for r in got] == list(range(len(psi)))
    z, phi = stream_context(model.regressor, psi, L)
    off = simulate_estimate(model, z, phi)
    np.testing.assert_array_equal(np.array([r.qpos for r in got]), off.qpos)
    np.testing.assert_array_equal(np.array([r.value for r in got]), off.values)
    assert [r.frame for r in got if r.reset] == off.resets
    np.testing.assert_array_equal(np.array(se.actions), off.actions)


def test_frames_in_give_the_offline_flow_and_psi(model, frames, psi):
    from egopose.stream.estimator import StreamEstimator, TorchCNN

    se = StreamEstimator(model, lookahead=0, cnn=TorchCNN(model.encoder.encoder))
    seen = []
    se.context.push = lambda p, push=se.context.push: (seen.append(np.array(p)), push(p))[1]
    for f in frames:
        se.push(f)
    np.testing.assert_allclose(np.array(seen), psi, atol=1e-4)
    assert se.times.seconds["flow"] > 0 and se.times.seconds["cnn"] > 0


def test_a_forecaster_with_its_own_encoder_gets_that_encoders_psi_from_the_same_flow(model, frames, psi):
    """Forecasting models carry their own ψ encoder: when it is not the estimator's, the stream runs a second CNN
    on each frame's flow, and the forecast requests' context is that ψ (the estimate still reads its own)."""
    import copy

    import torch

    from egopose.features.cache import frames_psi
    from egopose.stream.estimator import StreamEstimator, TorchCNN

    other = copy.deepcopy(model.encoder)
    with torch.no_grad():
        for w in other.encoder.parameters():
            w.mul_(1.5)
    other.weights_sha256 = "f" * 64

    class Recording(SlowForecaster):
        encoder = other

        def forecast(self, req):
            self.calls.append((req.frame, req.psi_context.copy()))
            return np.tile(req.qpos, (req.horizon, 1))

    fc = Recording(0.0)
    se = StreamEstimator(model, lookahead=0, forecaster=fc, forecast_every=3, horizon=4,
                         cnn=TorchCNN(model.encoder.encoder))
    assert se.forecast_cnn is not None
    seen = []
    se.context.push = lambda p, push=se.context.push: (seen.append(np.array(p)), push(p))[1]
    for f in frames:
        se.push(f)
        time.sleep(0.002)
    se.finish()
    se.forecasts(wait=True)
    want = frames_psi(frames, [other])[0]
    assert np.abs(want - psi).max() > 1e-2  # the two encoders' ψ differ
    np.testing.assert_allclose(np.array(seen), psi, atol=1e-4)  # the estimate's context: the estimator's ψ
    assert fc.calls
    for k, ctx in fc.calls:
        np.testing.assert_allclose(ctx, want[max(0, k - 29):k + 1], atol=1e-4)
    with pytest.raises(ValueError, match="psi_forecast"):
        StreamEstimator(model, lookahead=0, forecaster=fc).push_psi(psi[0])


class SlowForecaster:
    name = "slow"

    def __init__(self, seconds=0.2):
        self.seconds, self.calls = seconds, []

    def forecast(self, req):
        self.calls.append(req.frame)
        time.sleep(self.seconds)
        return np.tile(req.qpos, (req.horizon, 1))


def test_forecasts_run_beside_estimation_and_busy_ones_are_skipped(model, psi):
    from egopose.stream.estimator import StreamEstimator

    fc = SlowForecaster(0.3)
    se = StreamEstimator(model, lookahead=2, forecaster=fc, forecast_every=3, horizon=5)
    for p in psi:
        se.push_psi(p)
    se.finish()
    out = se.forecasts(wait=True)
    due = len(range(3, len(psi), 3))  # frames 3, 6, … 57
    assert se.worker.submitted + se.worker.skipped == due
    # estimation never waited for a forecast: had it blocked until each one finished, every request would find
    # the worker idle and none would be skipped (a bound on `took` instead failed on a loaded machine)
    assert se.worker.skipped > 0 and se.worker.submitted >= 1
    assert se.worker.submitted < due
    assert [f.frame for f in out] == fc.calls and all(f.qpos.shape == (5, model.humanoid.nq) for f in out)


@pytest.mark.parametrize("name", ["rollforward", "hold"])
def test_forecast_baselines_continue_from_the_current_state(model, psi, name):
    from egopose.stream.estimator import stream_context
    from egopose.stream.forecast import ForecastRequest, make_forecaster
    from egopose.infer.estimate import simulate_estimate

    z, phi = stream_context(model.regressor, psi, 10)
    est = simulate_estimate(model, z, phi)
    k = 20
    qvel = (est.qpos[k, 7:] - est.qpos[k - 1, 7:]) * 30.0
    req = ForecastRequest(k, est.qpos[k], np.concatenate([np.zeros(6), qvel]), z[k + 1], phi[k + 1], horizon=30)
    q = make_forecaster(name, model).forecast(req)
    assert q.shape == (30, model.humanoid.nq) and np.isfinite(q).all()
    step = np.abs(q[0, 7:] - est.qpos[k, 7:]).max()
    assert step < 0.5  # one 1/30 s step from the estimate, not a jump
    if name == "hold":  # PD on the held angles keeps them near (under gravity and contacts)
        assert np.median(np.abs(q[-1, 7:] - est.qpos[k, 7:])) < 0.2


class FakeCamera:
    """A camera device as OpenCV's VideoCapture presents it: ``read() -> (ok, BGR frame)``. It yields ``frames``
    every ``period`` seconds (0: as fast as they are read), then reports no more frames."""

    def __init__(self, frames, period=0.0):
        self.frames, self.period, self.i, self.released = frames, period, 0, False

    def isOpened(self):
        return True

    def get(self, prop):
        return 0.0

    def read(self):
        if self.i >= len(self.frames):
            return False, None
        if self.period:
            time.sleep(self.period)
        self.i += 1
        return True, np.ascontiguousarray(self.frames[self.i - 1][..., ::-1])

    def release(self):
        self.released = True


def _lines(path):
    return [json.loads(s) for s in path.read_text().splitlines()]


def test_camera_path_with_a_fake_device_counts_and_drops_what_it_cannot_take(tmp_path, frames):
    """A device delivering frames far faster than they are processed: the bounded queue drops them, counted."""
    from egopose.pipelines import stream_video

    cams = []

    def opener(index):
        assert index == 3
        cams.append(FakeCamera(np.concatenate([frames] * 3), period=0.0005))
        return cams[0]

    out = tmp_path / "cam.jsonl"
    s = stream_video(camera=3, out=out, opener=opener, queue_size=1, forecaster="none", lookahead=2)
    assert cams[0].released
    assert s["received"] == 3 * len(frames) and s["dropped"] > 0
    assert s["frames"] + s["dropped"] == s["received"]
    recs = _lines(out)
    assert [r["frame"] for r in recs if r["type"] == "frame"] == list(range(s["frames"]))
    assert recs[-1]["type"] == "summary" and recs[-1]["dropped"] == s["dropped"]
    assert all(len(r["qpos"]) == 7 + 52 for r in recs if r["type"] == "frame")


def test_camera_path_with_room_in_the_queue_drops_nothing(tmp_path, frames):
    """At 30 fps with a queue as long as the clip nothing is dropped, even on a busy machine (with the default
    queue of 2 a slow first frame, e.g. ONNX Runtime warming up, can drop one), and the latency holds the
    look-ahead's wait."""
    from egopose.pipelines import stream_video

    s = stream_video(camera=0, opener=lambda i: FakeCamera(frames[:20], period=1 / 30), queue_size=20,
                     forecaster="none", out=tmp_path / "c.jsonl")
    assert s["received"] == 20 and s["dropped"] == 0 and s["frames"] == 20
    # a frame with its full look-ahead waits for L + 1 = 11 more frames at 30 fps (367 ms); the last 11 are
    # flushed when the camera stops
    lat = [r["latency_ms"] for r in _lines(tmp_path / "c.jsonl") if r["type"] == "frame"]
    assert min(lat[:20 - 11]) > 0.9 * 11 * 1000 / 30 and lat[-1] < 11 * 1000 / 30


def test_folder_source_takes_frames_as_they_are_written(tmp_path, frames):
    import cv2

    from egopose.pipelines import stream_video
    from egopose.stream.sources import END_FILE

    folder, staging = tmp_path / "incoming", tmp_path / "staging"
    folder.mkdir()
    staging.mkdir()

    def writer():  # each frame written elsewhere and renamed into place, as a camera app should
        for t, f in enumerate(frames[:25]):
            cv2.imwrite(str(staging / f"{t:05d}.png"), f[..., ::-1])
            (staging / f"{t:05d}.png").rename(folder / f"{t:05d}.png")
            time.sleep(0.01)
        (folder / END_FILE).write_text("")

    th = threading.Thread(target=writer)
    th.start()
    s = stream_video(str(folder), out=tmp_path / "f.jsonl", npz=tmp_path / "f.npz", queue_size=100,
                     forecaster="hold", forecast_every=5, horizon=10)
    th.join()
    assert s["frames"] == 25 and s["dropped"] == 0
    r = np.load(tmp_path / "f.npz")
    assert r["qpos"].shape == (25, 59) and np.isfinite(r["qpos"]).all() and r["forecast_qpos"].shape[1:] == (10, 59)


def test_video_file_end_to_end_writes_lines_npz_and_mp4(tmp_path, frames, capsys):
    import imageio.v3 as iio

    src = tmp_path / "walk.mp4"
    iio.imwrite(src, frames, fps=30, codec="libx264")
    out, npz, mp4 = tmp_path / "s.jsonl", tmp_path / "s.npz", tmp_path / "s.mp4"
    assert main(["stream", str(src), "--out", str(out), "--npz", str(npz), "--mp4", str(mp4),
                 "--forecast-every", "9", "--horizon", "20", "--backend", "torch"]) == 0
    recs = _lines(out)
    fr = [r for r in recs if r["type"] == "frame"]
    assert len(fr) == len(frames)
    r = np.load(npz)
    np.testing.assert_allclose(r["qpos"], np.array([x["qpos"] for x in fr]), atol=1e-5)
    assert list(r["resets"]) == [x["frame"] for x in fr if x["reset"]]
    assert r["joints"].shape[:2] == (len(frames), len(r["body_names"]))
    fc = [x for x in recs if x["type"] == "forecast"]
    assert len(fc) == len(r["forecast_frames"]) >= 1 and np.array(fc[0]["qpos"]).shape == (20, 59)
    assert mp4.stat().st_size > 1000
    assert "streamed 60 frames" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["missing", "corrupt", "camera", "empty-folder"])
def test_bad_sources_are_one_clear_error_and_no_npz(kind, tmp_path, capsys, monkeypatch):
    args = ["stream"]
    if kind == "missing":
        src = tmp_path / "nothing.mp4"
        args.append(str(src))
    elif kind == "corrupt":
        src = tmp_path / "broken.mp4"
        src.write_bytes(b"\0\0\0\x18ftypmp42" + bytes(range(256)) * 4)
        args.append(str(src))
    elif kind == "camera":
        import cv2

        class Closed(FakeCamera):
            def isOpened(self):
                return False

        monkeypatch.setattr(cv2, "VideoCapture", lambda *a: Closed([]))
        src = "camera 7"
        args += ["--camera", "7"]
    else:
        src = tmp_path / "empty"
        src.mkdir()
        args += [str(src), "--idle-timeout", "0.2"]
    npz = tmp_path / "r.npz"
    assert main(args + ["--npz", str(npz)]) == 2
    err = capsys.readouterr().err
    assert str(src).split("/")[-1] in err and "Traceback" not in err and err.count("error") == 1
    assert not npz.exists() and not list(tmp_path.glob(".r.npz*"))


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert main(["stream", str(tmp_path), "--lookahead", "-1"]) == 2
    assert "--lookahead" in capsys.readouterr().err


def test_onnx_runtime_agrees_with_the_reference(model, frames):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    from egopose.features.flow import compute_flow
    from egopose.stream.estimator import TorchCNN
    from egopose.stream.onnx import OnnxCNN, OnnxPolicy

    flow = compute_flow(frames[:5], model.encoder.flow)
    ref, ort = TorchCNN(model.encoder.encoder), OnnxCNN(model.encoder)
    for f in flow:
        np.testing.assert_allclose(ort(f), ref(f), atol=1e-4, rtol=1e-4)
    pol = OnnxPolicy(model.policy)
    obs = np.random.default_rng(0).normal(size=(4, model.policy.obs_dim)) + model.policy.params.obs_mean
    np.testing.assert_allclose(pol.act(obs), model.policy.act(obs), atol=1e-4)
    np.testing.assert_allclose(pol.value(obs), model.policy.value(obs), atol=1e-3, rtol=1e-4)


def test_stream_feeds_a_live_viewer_every_frame_with_its_image(tmp_path, frames, humanoid):
    """``egopose stream --view``'s wiring, with the real viewer (its page is tested in test_viewer.py)."""
    pytest.importorskip("viser")
    from egopose.pipelines import stream_video
    from egopose.viz.viewer import Viewer

    v = Viewer(humanoid, port=0, live=True)
    try:
        s = stream_video(camera=0, viewer=v, forecaster="hold",
                         forecast_every=5, horizon=8, opener=lambda i: FakeCamera(frames[:30], period=1 / 60),
                         queue_size=8)
        assert len(v.qpos) == s["frames"] and len(v.ego) == s["frames"] and len(v.forecasts) == s["forecasts"] > 0
        np.testing.assert_array_equal(v.ego[5], frames[5])
        time.sleep(0.2)  # the viewer's thread refreshes
        v.show(len(v.qpos) - 1)
        assert v.frame == len(v.qpos) - 1 and v.slider.max == len(v.qpos) - 1
    finally:
        v.close()


def test_unwritable_outputs_stop_before_any_work(tmp_path, frames, capsys):
    np.save(tmp_path / "clip.npy", frames[:5])
    for opt in ("--out", "--npz", "--mp4"):
        assert main(["stream", str(tmp_path / "clip.npy"), opt, str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert "is a folder" in err and opt in err
        assert main(["stream", str(tmp_path / "clip.npy"), opt, str(tmp_path / "no" / "x")]) == 2
        assert "does not exist" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.npy"]


def test_process_worker_gives_the_thread_workers_forecast(model, psi):
    """``--forecast-worker process``: the same forecaster in a child process, same numbers, same one-slot rule."""
    from egopose.stream.estimator import StreamEstimator
    from egopose.stream.forecast import HoldPose
    from egopose.stream.worker import ProcessForecastWorker

    runs = {}
    for kind in ("thread", "process"):
        w = ProcessForecastWorker(MODEL, "hold") if kind == "process" else None
        se = StreamEstimator(model, lookahead=2, forecaster=None if w else HoldPose(model), forecast_every=3,
                             horizon=6, worker=w)
        for p in psi[:20]:
            se.push_psi(p)
            time.sleep(0.05)  # slow enough for each forecast to finish before the next is due
        se.finish()
        runs[kind] = (se.forecasts(wait=True), se.worker)
    (ft, wt), (fp, wp) = runs["thread"], runs["process"]
    assert wp.submitted + wp.skipped == wt.submitted + wt.skipped == len(range(3, 20, 3))
    common = sorted(set(f.frame for f in ft) & set(f.frame for f in fp))
    assert common
    for k in common:
        np.testing.assert_array_equal(next(f.qpos for f in fp if f.frame == k), next(f.qpos for f in ft if f.frame == k))
    assert not wp.proc.is_alive()


def test_realtime_plays_a_file_as_a_live_source(tmp_path, frames):
    from egopose.pipelines import stream_video

    np.save(tmp_path / "clip.npy", frames[:24])
    t0 = time.perf_counter()
    s = stream_video(str(tmp_path / "clip.npy"), realtime=60, forecaster="none", queue_size=24)
    assert time.perf_counter() - t0 > 23 / 60  # paced, not read as fast as possible
    assert s["received"] == 24 and s["frames"] + s["dropped"] == 24


def test_stopping_early_counts_only_what_the_stream_was_offered(tmp_path, frames):
    from egopose.pipelines import stream_video

    s = stream_video(camera=0, opener=lambda i: FakeCamera(np.concatenate([frames] * 3), period=0.0005),
                     queue_size=3, forecaster="none", max_frames=15)
    assert s["frames"] == 15 and s["received"] == s["frames"] + s["dropped"]
