"""Jobs of ``egopose stream`` (live estimation and forecasts) and ``egopose view`` (the 3D viewer)."""

from __future__ import annotations

import time
from pathlib import Path

from egopose.pipelines.common import Echo, default_model_dir, stderr


def stream_video(source: str | Path | None = None, out: str | Path | None = None, npz: str | Path | None = None,
                 mp4: str | Path | None = None, camera: int | None = None, lookahead: int = 10,
                 forecaster: str = "rollforward", forecast_every: int = 9, horizon: int = 90,
                 forecast_worker: str = "thread",
                 failsafe: str = "value", kappa: float = 0.6, fps: float | None = None, realtime: float = 0.0,
                 queue_size: int = 4, backend: str = "auto", view: bool = False, port: int = 8080,
                 idle_timeout: float = 5.0, model: str | Path | None = None, max_frames: int | None = None,
                 opener=None, viewer=None, view_seconds: float | None = None, echo: Echo = print,
                 note: Echo = stderr) -> dict:
    """``egopose stream``: estimate (and forecast) frame by frame from a video file, a camera, a folder frames are
    written into, an ``.npy`` or a take folder (``realtime``: played at that many frames/s as a live source).
    Writes JSON lines to ``out`` (``"-"``: stdout) as it goes, and at
    the end ``npz`` (atomically) and ``mp4``. ``view``: a live viewer on ``port`` (or pass a ``viewer`` with
    ``push(frame_result)`` / ``push_forecast(forecast)``); after the stream the viewer keeps serving for
    ``view_seconds`` (``None``: until Ctrl-C) so the result can be scrubbed. ``opener``: what opens a camera or
    video file (default ``cv2.VideoCapture``; the tests pass a fake device). Returns the summary record."""
    import numpy as np
    import torch

    from egopose.errors import InputError
    from egopose.infer.estimate import EstimationModel
    from egopose.io import check_output_path
    from egopose.stream.estimator import StreamEstimator, backends, forecaster_cnn
    from egopose.stream.forecast import make_forecaster
    from egopose.stream.output import JsonLines, save_stream
    from egopose.stream.sources import LiveFeed, open_source

    if lookahead < 0:
        raise InputError(None, f"--lookahead must be ≥ 0 frames, got {lookahead}")
    if forecast_every < 1 or horizon < 1:
        raise InputError(None, "--forecast-every and --horizon must be ≥ 1 frame")
    if forecast_worker not in ("thread", "process"):
        raise InputError(None, f"--forecast-worker must be thread or process, not {forecast_worker!r}")
    for path, what in ((out, "--out"), (npz, "--npz"), (mp4, "--mp4")):
        if path and str(path) != "-":
            check_output_path(path, "file", what)
    torch.set_num_threads(1)  # one core for estimation, the other for the forecast worker (PyTorch's CNN)
    src = open_source(source, camera, fps=fps, realtime=realtime, idle_timeout=idle_timeout, opener=opener)
    worker = None
    try:
        m = EstimationModel.load(model or default_model_dir())
        cnn, policy = backends(m, backend)
        fc, fcnn = None, None
        if forecaster != "none" and forecast_worker == "process":
            from egopose.stream.worker import ProcessForecastWorker

            if forecaster == "policy":  # the child runs it; the parent computes the ψ its context reads
                fcnn = forecaster_cnn(make_forecaster(forecaster, m), m)
            worker = ProcessForecastWorker(m.path, forecaster)
        elif forecaster != "none":
            fc = make_forecaster(forecaster, m)
        se = StreamEstimator(m, lookahead, failsafe, kappa, fc, forecast_every, horizon, cnn=cnn, policy=policy,
                             worker=worker, forecast_cnn=fcnn)
        worker = se.worker
        if view and viewer is None:
            from egopose.viz.viewer import Viewer

            viewer = Viewer(m.humanoid, port=port, live=True)
            note(f"viewer at {viewer.url}")
    except BaseException:
        src.close()
        if worker is not None:
            worker.close(wait=False)
        raise
    lines = JsonLines(out) if out else None
    feed = LiveFeed(src, queue_size) if src.live else None
    results, forecasts, ego = [], [], []
    recent: dict = {}  # frame -> image, until its estimate is out (the viewer shows it beside the estimate)
    first_shape = None
    t_start = time.perf_counter()

    def emit(rs, fs):
        for r in rs:
            results.append(r)
            if lines:
                lines.frame(r)
            if viewer is not None:
                viewer.push(r, recent.pop(r.frame, None))
        for f in fs:
            forecasts.append(f)
            if lines:
                lines.forecast(f)
            if viewer is not None:
                viewer.push_forecast(f)

    from threadpoolctl import threadpool_limits

    blas = threadpool_limits(limits=1, user_api="blas")  # estimation and a thread worker: one BLAS thread each
    try:
        it = iter(feed) if feed else ((f, None) for f in src.frames())
        n = 0
        while max_frames is None or n < max_frames:
            t0 = time.perf_counter()
            try:
                frame, arrived = next(it)
            except StopIteration:
                break
            if feed is None:
                se.times.seconds["decode"] += time.perf_counter() - t0
                arrived = t0
            if first_shape is None:
                first_shape = frame.shape
            elif frame.shape != first_shape:
                raise InputError(src.name, f"frame size changed from {first_shape} to {frame.shape}", frame=n)
            if mp4:
                ego.append(frame)
            if viewer is not None:
                recent[n] = frame
            emit(se.push(frame, arrived), se.forecasts())
            n += 1
        if feed is not None:
            feed.stop()  # --frames reached or the source ended: what arrives later is not this stream's
        emit(se.finish(), [])
        t_end = time.perf_counter()  # the estimate is complete; the last forecast may still be running
        emit([], se.forecasts(wait=True))
    except BaseException:
        if lines:
            lines.close()  # what was streamed before the error stays
        raise
    finally:
        blas.restore_original_limits()
        if feed is not None:
            feed.close()
        src.close()
        if se.worker is not None:
            se.worker.close(wait=False)
    wall = t_end - t_start
    if not results:
        if lines:
            lines.close()
            if out != "-":
                Path(out).unlink(missing_ok=True)  # nothing was streamed: leave no empty file behind
        raise InputError(src.name, "no frames came from this source", frame=0)
    lat = np.array([r.latency for r in results])
    lat = lat[np.isfinite(lat)]
    summary = {"type": "summary", "source": src.name, "frames": len(results),
               "received": feed.received if feed else len(results), "dropped": feed.dropped if feed else 0,
               "resets": sum(r.reset for r in results), "lookahead": lookahead,
               "forecaster": forecaster, "forecast_worker": forecast_worker if forecaster != "none" else None,
               "forecasts": len(forecasts),
               "forecasts_skipped": se.worker.skipped if se.worker else 0,
               "forecast_ms_mean": (round(1e3 * se.worker.busy_seconds / se.worker.done, 2)
                                    if se.worker and se.worker.done else None),
               "frames_per_s": round(len(results) / wall, 2), "seconds": round(wall, 3),
               "latency_ms_median": round(1e3 * float(np.median(lat)), 2) if lat.size else None,
               "stage_ms": {k: round(v, 3) for k, v in se.times.ms_per_frame().items()},
               "backend": {"cnn": se.cnn.name, "policy": "numpy" if policy is None else "onnx"}}
    if lines:
        lines.write(summary)
        lines.close()
    written = [str(out)] if out and out != "-" else []
    if npz:
        save_stream(npz, m, results, forecasts, se.actions, failsafe, lookahead, summary["dropped"], src.name)
        written.append(str(npz))
    if mp4:
        from egopose.viz.estimate_video import render_estimate_video

        render_estimate_video(m.humanoid, np.array([r.qpos for r in results]), None, np.array(ego), mp4,
                              resets=[r.frame for r in results if r.reset], title="(stream)")
        written.append(str(mp4))
    echo(f"streamed {summary['frames']} frames from {src.name} at {summary['frames_per_s']} frames/s "
         f"(look-ahead {lookahead}, median latency {summary['latency_ms_median']} ms, {summary['dropped']} dropped, "
         f"{summary['resets']} fail-safe resets, {summary['forecasts']} forecasts, {summary['forecasts_skipped']} "
         "skipped)" + (f"; wrote {', '.join(written)}" if written else ""))
    if viewer is not None and hasattr(viewer, "finish"):
        viewer.finish()
    if view and view_seconds != 0:
        note(f"stream over; the viewer stays at {viewer.url}" + (" — Ctrl-C stops it" if view_seconds is None else ""))
        _serve_for(view_seconds)
    return summary


def _serve_for(seconds: float | None) -> None:
    """Let a viewer's server threads run for ``seconds`` (``None``: until Ctrl-C)."""
    try:
        t0 = time.time()
        while seconds is None or time.time() - t0 < seconds:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass


def open_result(result: str | Path) -> dict:
    """A result npz of ``egopose estimate`` or ``egopose stream``, checked: qpos (T, nq) finite, and the
    forecasts when there are any. ``InputError`` naming the file otherwise."""
    import numpy as np

    from egopose.errors import InputError

    path = Path(result)
    if not path.exists():
        raise InputError(path, "missing: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as e:
        raise InputError(path, f"not a readable .npz ({e})") from None
    q = data.get("qpos")
    if q is None or q.ndim != 2 or len(q) == 0:
        raise InputError(path, "has no qpos (T, nq) array: not a result of 'egopose estimate' or 'egopose stream'")
    if not np.isfinite(q).all():
        raise InputError(path, "qpos is not finite", frame=int(np.argwhere(~np.isfinite(q))[0, 0]))
    return data


def view_result(result: str | Path, truth: str | None = None, video: str | Path | None = None,
                data: str | Path | None = None, port: int = 8080, seconds: float | None = None,
                model: str | Path | None = None, echo: Echo = print, host: str = "127.0.0.1"):
    """``egopose view``: serve the interactive 3D viewer of a result npz (with the ground truth of a dataset take
    or an npz, and the egocentric frames) until interrupted or for ``seconds``. Returns the
    :class:`~egopose.viz.viewer.Viewer` (already closed when ``seconds`` is given)."""
    import numpy as np

    from egopose.errors import InputError
    from egopose.humanoid.model import Humanoid
    from egopose.pipelines.common import open_dataset, read_frames

    r = open_result(result)
    h = Humanoid.load()
    if r["qpos"].shape[1] != h.nq:
        raise InputError(result, f"qpos has {r['qpos'].shape[1]} columns, the humanoid {h.nq}")
    qpos_truth, ego = None, None
    if truth:
        if Path(truth).suffix == ".npz":
            qpos_truth = open_result(truth)["qpos"]
        else:
            ds = open_dataset(data)
            if truth not in ds.take_names:
                raise InputError(ds.path, f"no take {truth!r} in this dataset")
            qpos_truth = ds.take(truth).qpos
            lab = ds.video_dir("lab", truth) / "ego.npy"
            if video is None and lab.exists():
                video = lab
    if video is None and str(r.get("source", "")):
        src = Path(str(r["source"]))
        video = src if src.exists() else None
    if video is not None:
        ego = np.asarray(read_frames(video))
    forecasts = []
    if "forecast_frames" in r and len(r["forecast_frames"]):
        forecasts = list(zip(r["forecast_frames"], r["forecast_qpos"]))
    from egopose.viz.viewer import Viewer

    v = Viewer(h, port=port, host=host)
    v.load(r["qpos"], qpos_truth, ego, forecasts)
    echo(f"viewer of {result} ({len(r['qpos'])} frames, {len(forecasts)} forecasts"
         f"{', ground truth ' + str(truth) if truth else ''}) at {v.url} — Ctrl-C stops it")
    try:
        _serve_for(seconds)
    finally:
        if seconds is not None:
            v.close()
    return v
