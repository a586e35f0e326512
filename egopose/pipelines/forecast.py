"""Jobs of ``egopose train forecast-baseline``, ``egopose eval --task forecast`` and ``egopose forecast``."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Sequence

from egopose.errors import InputError
from egopose.io import check_output_path
from egopose.pipelines.common import Echo, default_model_dir, ensure_video, open_dataset, read_frames, stderr


def _training_psi(ds, takes: Sequence[str], encoder_dir: Path, progress: bool, note: Echo):
    """ψ of the takes' lab video, rendering the (egocentric) video first where it is missing."""
    from egopose.features.cache import features_for_take
    from egopose.video.render import RenderConfig, render_dataset

    missing = [n for n in takes if not (ds.video_dir("lab", n) / "ego.npy").exists()]
    if missing:
        note(f"rendering lab video of {', '.join(missing)} ...")
        render_dataset(ds.path, "lab", seed=0, takes=missing, progress=progress,
                       config=RenderConfig(side=False, mp4=False))
    return {n: features_for_take(ds.video_dir("lab", n), encoder_dir, progress=progress) for n in takes}


#: the training windows whose start state is estimated: every START_STRIDE-th start offset
START_STRIDE = 3


def start_states(est_model, psi, qpos, fps: float, context: int, horizon: int, stride: int, progress: bool = False,
                 name: str = ""):
    """The estimator's state at frame s − 1 from the context frames s − context … s − 1 (as at test time) for
    the windows s = context, context + stride, …; NaN rows elsewhere. -> (T, nq), (T, nv)"""
    import numpy as np
    from tqdm import tqdm

    from egopose.geometry import heading_angle
    from egopose.infer.forecasters import estimate_past

    T = len(qpos)
    sq = np.full((T, qpos.shape[1]), np.nan)
    sv = np.full((T, est_model.humanoid.model.nv), np.nan)
    for s in tqdm(range(context, T - horizon + 1, stride), desc=f"start states {name}", disable=not progress):
        a = s - context
        _, sq[s - 1], sv[s - 1] = estimate_past(est_model, psi[a:s], qpos[a, :2], float(heading_angle(qpos[a, 3:7])), fps)
    return sq, sv


def train_forecast_baseline(out: str | Path, method: str, data: str | Path | None = None,
                            held_out: str | None = None, minutes: float = 6.0, seed: int = 0,
                            estimator: str | Path | None = None, encoder: str | Path | None = None,
                            progress: bool = True, echo: Echo = print, note: Echo = stderr):
    """``egopose train forecast-baseline``: ERD or acLSTM on the cross-subject training takes (every subject but
    ``held_out``: their first 80 %, lab video, ψ from ``encoder``, default the estimation model's; the start
    states of the estimator on its own ψ); writes ``out/`` with a copy of the encoder in ``out/encoder``."""
    import torch

    from egopose.data.protocols import held_out_subject, training_takes
    from egopose.infer.estimate import EstimationModel
    from egopose.models.estimator import read_model_meta
    from egopose.models.forecast_baselines import (METHODS, BaselineTrainConfig, Sequence_, save_baseline,
                                                   train_baseline)

    if method not in METHODS:
        raise InputError(None, f"--method must be one of {', '.join(METHODS)}, not {method!r}")
    if not minutes > 0:
        raise InputError(None, f"--minutes must be positive, got {minutes}")
    out = check_output_path(out, "dir", "--out")
    est_dir = Path(estimator) if estimator else default_model_dir()
    enc = Path(encoder) if encoder else est_dir / "encoder"
    from egopose.features.cnn import read_encoder_meta

    enc_sha = read_encoder_meta(enc)["weights_sha256"]  # a missing or damaged encoder stops here
    ds = open_dataset(data, progress=progress)
    meta = read_model_meta(est_dir)
    held = held_out_subject(ds, held_out or meta.get("held_out_subject"))
    takes = training_takes(ds, held)
    torch.set_num_threads(1)  # the budget is one core
    psi = _training_psi(ds, takes, enc, progress, note)
    cfg = BaselineTrainConfig(method=method, minutes=minutes, seed=seed)
    seqs = []
    est_model = EstimationModel.load(est_dir)
    est_psi = psi if est_model.encoder.weights_sha256 == enc_sha else _training_psi(ds, takes, est_dir / "encoder", progress, note)
    t_est = time.time()
    for n in takes:
        t = ds.take(n)
        p = psi[n]
        for q in (p, est_psi[n]):
            if len(q) != len(t.qpos):
                raise InputError(ds.video_dir("lab", n), f"{len(q)} frames of ψ for {len(t.qpos)} frames of motion")
        sq, sv = start_states(est_model, est_psi[n], t.qpos, ds.fps, cfg.context, cfg.horizon, START_STRIDE,
                              progress, n)
        seqs.append(Sequence_(n, p, t.qpos, t.qvel, sq, sv))
    note(f"estimated the start states of every {START_STRIDE}rd window in {time.time() - t_est:.0f} s")
    t0 = time.time()

    def report(rec: dict) -> None:
        note(f"{method} step {rec['step']}: loss {rec['loss']:.3f}, val {rec['val']:.3f} ({rec['minutes']:.1f} min)")

    tb = train_baseline(seqs, cfg, ds.fps, callback=report)
    command = "egopose " + " ".join(sys.argv[1:]) if len(sys.argv) > 1 else "egopose train forecast-baseline"
    save_baseline(out, tb, {"dataset": str(ds.path), "held_out_subject": held, "encoder_source": str(enc),
                            "estimator": str(est_dir), "training_takes": list(takes), "command": command,
                            "train_minutes": round((time.time() - t0) / 60.0, 2)}, encoder_dir=enc)
    best = tb.history[-1] if tb.history and "best_val" in tb.history[-1] else {}
    echo(f"wrote {out} ({method}, {tb.data['train_windows']} training windows, best validation loss "
         f"{best.get('best_val', float('nan')):.3f} at step {best.get('best_step', '-')}, "
         f"{(time.time() - t0) / 60.0:.1f} min)")
    return tb



def _method_of_folder(folder: Path) -> str | None:
    """The forecasting method a model folder holds: a baseline's ``baseline.json`` names it (erd, acLSTM); a
    forecasting policy's folder has ``model.json`` + ``policy/`` (ours). ``None`` when neither is there (the
    method's loader then names what is missing)."""
    from egopose.io import read_json
    from egopose.models.forecast_baselines import CONFIG_FILE

    if (folder / CONFIG_FILE).is_file():
        meta = read_json(folder / CONFIG_FILE)
        method = meta.get("model", {}).get("method") if isinstance(meta.get("model"), dict) else None
        return method if isinstance(method, str) else None
    if (folder / "model.json").is_file() and (folder / "policy").is_dir():
        return "ours"
    return None


def forecaster_dirs(folders: Sequence[str | Path]) -> dict[str, Path]:
    """Method -> folder of trained forecasting models (``egopose eval --forecaster-model``), each folder's method
    read from the folder itself (:func:`_method_of_folder`); one folder per method."""
    out: dict[str, Path] = {}
    for f in map(Path, folders):
        method = _method_of_folder(f)
        if method is None:
            raise InputError(f, "not a forecasting model folder (neither baseline.json nor model.json with policy/)")
        if method in out:
            raise InputError(f, f"a second {method} model (the first: {out[method]}); give one folder per method")
        out[method] = f
    return out


def load_forecasters(methods: Sequence[str] | None, model_dirs: dict | None = None) -> list:
    """The forecasters of ``methods`` (default: every shipped one, ``ours`` only when its model exists). PyTorch
    runs on one thread from here on: batch-1 LSTM steps are far slower on two threads of a busy machine."""
    import torch

    from egopose.infer.forecasters import METHODS, available_methods, load_method

    torch.set_num_threads(1)
    if methods:
        unknown = [m for m in methods if m not in METHODS]
        if unknown:
            raise InputError(None, f"unknown forecasting method {unknown[0]!r}; choose from: {', '.join(METHODS)}")
    names = list(dict.fromkeys(methods or [*available_methods(), *(model_dirs or {})]))
    if not methods and names == ["hold"]:
        raise InputError(None, "no forecasting model is shipped; train one with 'egopose train forecast-baseline'")
    return [load_method(n, (model_dirs or {}).get(n)) for n in names]


def evaluate_forecast(out: str | Path, protocols: Sequence[str] = ("single-subject", "cross-subject", "wild"),
                      methods: Sequence[str] | None = None, start: str = "estimate", frames: int | None = None,
                      model: str | Path | None = None, data: str | Path | None = None,
                      model_dirs: dict | None = None, command: str | None = None, progress: bool = True,
                      echo: Echo = print) -> list[Path]:
    """``egopose eval --task forecast``: Table 1 (forecasting) and Table 3 on each protocol — ``forecast.md``,
    ``.csv``, ``forecast_per_window.csv``, ``forecast_horizons.md``/``.csv``/``.png``,
    ``forecast_horizons_per_window.csv`` and a per-joint plot per
    protocol in ``out``. ``methods``: ``ours``, ``erd``, ``aclstm`` (default: the shipped ones); ``model``: the
    estimation model (start states, ψ); ``model_dirs``: method -> model folder overrides."""
    from egopose.eval.forecasting import STARTS, ForecastEvalConfig, forecast_markdown, run_protocol, write_forecast_tables
    from egopose.infer.estimate import EstimationModel
    from egopose.models.estimator import check_model_dataset

    if start not in STARTS:
        raise InputError(None, f"--start must be one of {', '.join(STARTS)}, not {start!r}")
    if frames is not None and frames < 120:
        raise InputError(None, f"--frames {frames} holds no forecasting window (30 context + 90 forecast frames)")
    out = check_output_path(out, "dir", "--out")
    forecasters = load_forecasters(methods, model_dirs)
    m = EstimationModel.load(model or default_model_dir())
    ds = open_dataset(data, progress=progress)
    check_model_dataset(m.path, m.meta, ds)
    held = m.meta.get("held_out_subject")
    ensure_video(ds, protocols, held, progress=progress)
    cfg = ForecastEvalConfig(start=start, frames=frames)
    tables, per_window = {}, {}
    for proto in protocols:
        tables[proto], per_window[proto] = run_protocol(forecasters, ds, proto, m, cfg, held, progress=progress)
        if not per_window[proto]:
            raise InputError(ds.path, f"no {proto} test take has the 120 frames of one forecasting window")
        echo(forecast_markdown(tables[proto], f"{proto} ({len(per_window[proto])} windows)"))
    if command is None:
        command = "egopose eval " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "egopose eval --task forecast"
    info = {"estimation model": str(m.path), "dataset": str(ds.path), "held-out subject": held,
            "methods": ", ".join(f"{f.name} ({getattr(getattr(f, 'model', None), 'path', None) or 'policy'})"
                                 for f in forecasters),
            "start state": "the estimator on the 30 context frames" if start == "estimate" else "ground truth",
            "frames per take": frames or "all", "command": command}
    paths = write_forecast_tables(out, tables, per_window, info, m.humanoid)
    echo("wrote " + ", ".join(str(p) for p in paths))
    return paths


def forecast_video(video: str | Path, at: float, out: str | Path, bvh: str | Path | None = None,
                   method: str | None = None, model: str | Path | None = None, estimator: str | Path | None = None,
                   mp4: str | Path | None = None, truth: str | None = None, data: str | Path | None = None,
                   fps: float | None = None, progress: bool = True, echo: Echo = print, note: Echo = stderr):
    """``egopose forecast``: estimate the frames before ``at`` seconds of ``video`` (all of them, the estimator
    with the value fail-safe), forecast the next 3 s with ``method`` from the last 30 frames' ψ and the
    estimate's last state; write ``out`` (.npz) atomically, and optionally a BVH (past then forecast) and a
    Fig. 1-style mp4 (``truth``: a dataset take name whose ground truth is shown beside). ``method``: default
    ``ours`` when shipped, else ``erd``. Returns a dict of the arrays written."""
    import numpy as np

    from egopose.infer.estimate import EstimationModel, write_estimate_bvh
    from egopose.infer.forecast import CONTEXT_FRAMES, HORIZON_FRAMES, ForecastInput
    from egopose.infer.forecasters import estimate_past, load_method
    from egopose.io import atomic_path, write_npz

    check_output_path(out, "file", "--out")
    if bvh:
        check_output_path(bvh, "file", "--bvh")
    if mp4:
        check_output_path(mp4, "file", "--mp4")
    if not np.isfinite(at):
        raise InputError(None, f"--at must be a number of seconds, got {at}")
    t0 = time.time()
    if method is None and model is not None:
        method = _method_of_folder(Path(model))
    if method is None:
        from egopose.infer.forecasters import available_methods

        method = next((m for m in available_methods() if m != "hold"), "erd")
    forecaster = load_method(method, model)
    m = EstimationModel.load(estimator or default_model_dir())
    src = Path(video)
    frames = read_frames(src, fps)
    T = len(frames)
    a = int(round(at * 30.0))
    if at < 0 or a > T:
        raise InputError(src, f"--at {at:g} s is outside the video (0 to {T / 30.0:.2f} s, {T} frames)")
    if a < CONTEXT_FRAMES:
        raise InputError(src, f"--at {at:g} s leaves {a} frames before it; a forecast needs {CONTEXT_FRAMES} "
                         f"({CONTEXT_FRAMES / 30.0:g} s) of past video", frame=a)
    gt = None
    if truth:
        ds = open_dataset(data, progress=progress)
        gt = ds.take(truth).qpos
        if len(gt) < a:
            raise InputError(ds.path, f"take {truth} has {len(gt)} frames, fewer than the {a} before --at")
    from egopose.features.cache import frames_psi
    from egopose.features.flow import check_frames
    from egopose.infer.forecasters import psi_encoder

    check_frames(frames[:a], src)
    psi, f_psi = frames_psi(frames[:a], [m.encoder, psi_encoder(forecaster, m)], src, progress)  # flow once
    for p in (psi, f_psi):
        bad = np.flatnonzero(~np.isfinite(p).all(1))
        if len(bad):
            raise InputError(src, "the features of this frame are not finite (a broken frame?)", frame=int(bad[0]))
    start_xy = gt[0, :2] if gt is not None else (0.0, 0.0)
    from egopose.geometry import heading_angle

    start_heading = float(heading_angle(gt[0, 3:7])) if gt is not None else 0.0
    est, q0, v0 = estimate_past(m, psi, start_xy, start_heading)
    res = forecaster.forecast(ForecastInput(f_psi[a - CONTEXT_FRAMES:a], q0, v0, HORIZON_FRAMES))
    fq = np.asarray(res.qpos, float)
    if fq.shape != (HORIZON_FRAMES, m.humanoid.nq) or not np.isfinite(fq).all():
        raise InputError(getattr(getattr(forecaster, "model", None), "path", None),
                         f"the {method} forecast is {fq.shape} or not finite")
    arrays = {"past": est.qpos, "forecast": fq, "fps": np.array(30.0), "method": np.array(forecaster.name),
              "fell_at": np.array(-1 if res.fell_at is None else int(res.fell_at)), "at_frame": np.array(a),
              "resets": np.array(est.resets, dtype=np.int64), "source": np.array(str(src))}
    if gt is not None:
        arrays["truth"] = gt[:a + HORIZON_FRAMES]
    with atomic_path(out, suffix=".npz") as tmp:  # the npz, the BVH and the mp4 land together, or none does
        write_npz(tmp, **arrays)
        if bvh:
            with atomic_path(bvh) as tmp_bvh:
                write_estimate_bvh(tmp_bvh, m.humanoid, np.concatenate([est.qpos, fq]))
        if mp4:
            from egopose.viz.forecast_video import render_forecast_video

            render_forecast_video(m.humanoid, est.qpos, fq, mp4, truth=gt, ego=frames[:a],
                                  title=f"({forecaster.name})", fell_at=res.fell_at, progress=progress)
    fell = "stayed up" if res.fell_at is None else f"fell at forecast frame {res.fell_at}"
    extra = "".join(f" and {p}" for p in (bvh, mp4) if p)
    echo(f"wrote {out}{extra} ({a} past frames estimated, {HORIZON_FRAMES} forecast by {forecaster.name}, {fell}, "
         f"{time.time() - t0:.1f} s)")
    return arrays


def demo_forecast(out: Path, m, ds, es, frames: int | None = None, progress: bool = True, echo: Echo = print) -> list[Path]:
    """``egopose demo``'s forecasting part: the shipped forecasters (ERD, acLSTM, and ours when its model exists)
    on every 1 s window of the held-out subject's takes (with ``frames``: of their first max(frames, 120)
    frames), the start state from the estimator; prints and writes ``forecast.md``/``.csv`` (and Table 3's
    files), and a Fig. 1-style mp4 of the first window."""
    import numpy as np

    from egopose.eval.forecasting import ForecastEvalConfig, combine, evaluate_take, forecast_markdown, write_forecast_tables
    from egopose.infer.forecast import CONTEXT_FRAMES, HORIZON_FRAMES, ForecastInput
    from egopose.infer.forecasters import LABELS, available_methods, estimate_past, psi_encoder
    from egopose.geometry import heading_angle

    methods = available_methods()
    if not [n for n in methods if n != "hold"]:
        echo("\nno forecasting model is shipped: the forecasting table is left out")
        return []
    forecasters = load_forecasters(methods)
    cap = None if frames is None else max(frames, CONTEXT_FRAMES + HORIZON_FRAMES)
    cfg = ForecastEvalConfig(start="estimate", frames=cap)
    echo(f"\nforecasting 3 s from every 1 s window of {', '.join(es.takes)} "
         f"({'all frames' if cap is None else f'first {cap} frames'}) with {', '.join(LABELS[n] for n in methods)}; "
         "start state: the estimator on the 30 context frames ...")
    t0 = time.time()
    results = [r for n in es.takes for r in evaluate_take(forecasters, ds, n, es.family, m, cfg)]
    if not results:
        echo("no take is long enough for a forecasting window (120 frames)")
        return []
    table = combine(results)
    echo(forecast_markdown(table, f"cross-subject forecasting ({len(results)} windows; {time.time() - t0:.1f} s)"))
    paths = write_forecast_tables(out, {"cross-subject": table}, {"cross-subject": results},
                                  {"estimation model": str(m.path), "dataset": str(ds.path),
                                   "methods": ", ".join(methods), "start state": "the estimator on the 30 context frames",
                                   "frames per take": cap or "all", "command": "egopose demo"}, m.humanoid)
    # the Fig. 1-style video of the first window: ours when shipped, else the first baseline
    from egopose.models.estimator import take_psi
    from egopose.viz.forecast_video import render_forecast_video

    take = results[0].take.split("@")[0]
    s = int(results[0].take.split("@")[1])
    psi = take_psi(ds, es.family, take, m.encoder)
    gt = ds.take(take).qpos
    a = s - CONTEXT_FRAMES
    est, q0, v0 = estimate_past(m, psi[a:s], gt[a, :2], float(heading_angle(gt[a, 3:7])), ds.fps)
    f = forecasters[0]  # ours, else ERD (hold comes last)
    f_psi = take_psi(ds, es.family, take, psi_encoder(f, m))
    res = f.forecast(ForecastInput(f_psi[a:s], q0, v0, HORIZON_FRAMES))
    from egopose.features.flow import load_frames

    ego = np.asarray(load_frames(ds.video_dir(es.family, take))[a:s])
    mp4 = render_forecast_video(m.humanoid, est.qpos, res.qpos, out / f"{take}_forecast.mp4", truth=gt[a:s + HORIZON_FRAMES],
                                ego=ego, title=f"({LABELS.get(f.name, f.name)})", fell_at=res.fell_at, progress=progress)
    echo("wrote " + ", ".join(str(p) for p in paths[:2]) + f", Table 3's forecast_horizons.* and {mp4} (the estimate of "
         f"frames {a}-{s - 1} solid, the {LABELS.get(f.name, f.name)} forecast translucent, the ground truth beside)")
    return paths + [mp4]
