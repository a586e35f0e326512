"""Streaming estimation (``egopose stream``) on this machine: per-stage milliseconds, frames/s, latency, against the
same stages run offline in the same process, and PyTorch/NumPy against ONNX Runtime.

    .venv/bin/python benchmarks/bench_stream.py [--model egopose/pretrained/estimator] [--frames 600] [--realtime-frames 300]

Input: the lab video of the held-out subject's first take (rendered if missing) of the embedded dataset, at
128x128, written to a temporary mp4 so that streaming decodes it frame by frame (the "decode" stage). Runs:

* offline: ``egopose estimate``'s stages over the whole clip (flow, CNN in batches of 64, F, policy + physics);
* streaming through ``egopose stream``'s job (:func:`egopose.pipelines.stream_video`), each from a fresh
  estimator: look-ahead 10 with the CNN in PyTorch, in ONNX Runtime, with the policy in ONNX Runtime too, then
  with forecasts every 0.3 s (9 frames) for 3 s (90 frames) by each baseline forecaster, on a worker thread and
  in a worker process;
* live: the mp4 played at 30 and 60 fps as a live camera (``--realtime FPS``), forecasts every 9 frames by each
  baseline: frames dropped, forecasts skipped, and the latency from a frame's arrival to its estimate, which
  includes the look-ahead's wait of L + 1 = 11 frames (367 ms at 30 fps);
* per-call backends: the CNN on one frame, the policy + value on one observation.

One torch thread for estimation (the second core is the forecast worker's). Numbers depend on the machine being
otherwise idle: the script prints the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import egopose  # noqa: F401  (sets the headless GL default before MuJoCo loads)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_estimate import timed  # noqa: E402
from bench_video import machine  # noqa: E402

from egopose.data.build import build_embedded, default_dataset_dir  # noqa: E402
from egopose.data.protocols import eval_set  # noqa: E402
from egopose.features.cache import encode  # noqa: E402
from egopose.features.flow import compute_flow  # noqa: E402
from egopose.infer.estimate import EstimationModel, simulate_estimate  # noqa: E402
from egopose.pipelines import default_model_dir, stream_video  # noqa: E402
from egopose.stream import onnx as ox  # noqa: E402
from egopose.stream.estimator import TorchCNN  # noqa: E402


def per_call(fn, n=300):
    for _ in range(20):
        fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return 1e3 * (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(default_model_dir()))
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--realtime-frames", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(1)
    load0 = os.getloadavg()
    ds = build_embedded(default_dataset_dir(), progress=False)
    model = EstimationModel.load(a.model)
    take = eval_set(ds, "cross-subject", model.meta.get("held_out_subject")).takes[0]
    d = ds.video_dir("lab", take)
    if not (d / "ego.npy").exists():
        from egopose.video.render import render_dataset

        render_dataset(ds.path, "lab", seed=0, takes=[take])
    frames = np.load(d / "ego.npy")[:a.frames]
    T = len(frames)
    tmp = Path(tempfile.mkdtemp())
    mp4 = tmp / f"{take}.mp4"
    import imageio.v3 as iio

    iio.imwrite(mp4, frames, fps=30, codec="libx264", macro_block_size=1)

    # ---- offline, same process ----
    flow, t_flow = timed(lambda: compute_flow(frames, model.encoder.flow))
    psi, t_cnn = timed(lambda: encode(model.encoder.encoder, flow))
    (z, phi), t_f = timed(lambda: model.regressor.predict(psi))
    est, t_pol = timed(lambda: simulate_estimate(model, z, phi))
    offline = {"flow": t_flow, "cnn": t_cnn, "context": t_f, "policy": t_pol}

    # ---- per-call backends ----
    f1 = np.asarray(flow[T // 2])
    calls = {"CNN, one frame: PyTorch": per_call(lambda c=TorchCNN(model.encoder.encoder): c(f1))}
    obs = np.random.default_rng(0).normal(size=(1, model.policy.obs_dim)) + model.policy.params.obs_mean
    calls["policy + value, one observation: NumPy"] = per_call(lambda: (model.policy.act(obs), model.policy.value(obs)))
    if ox.available():
        c = ox.OnnxCNN(model.encoder)
        calls["CNN, one frame: ONNX Runtime"] = per_call(lambda: c(f1))
        p = ox.OnnxPolicy(model.policy)
        calls["policy + value, one observation: ONNX Runtime"] = per_call(lambda: (p.act(obs), p.value(obs)))

    # ---- streaming ----
    quiet = dict(echo=lambda s: None, note=lambda s: None, model=a.model)
    runs = [("look-ahead 10, CNN PyTorch, policy NumPy", dict(backend="torch", forecaster="none"))]
    if ox.available():
        runs += [("look-ahead 10, CNN ONNX Runtime, policy NumPy", dict(backend="auto", forecaster="none")),
                 ("look-ahead 10, CNN + policy ONNX Runtime", dict(backend="onnx", forecaster="none"))]
    best = "auto" if ox.available() else "torch"
    runs += [("look-ahead 0 (causal), best backend", dict(backend=best, forecaster="none", lookahead=0)),
             ("look-ahead 10 + forecast every 0.3 s (roll-forward baseline)", dict(backend=best, forecaster="rollforward")),
             ("look-ahead 10 + forecast every 0.3 s (PD hold baseline)", dict(backend=best, forecaster="hold")),
             ("look-ahead 10 + forecast every 0.3 s (roll-forward, process worker)",
              dict(backend=best, forecaster="rollforward", forecast_worker="process")),
             ("look-ahead 10 + forecast every 0.3 s (PD hold, process worker)",
              dict(backend=best, forecaster="hold", forecast_worker="process"))]
    results = [(name, stream_video(str(mp4), **kw, **quiet)) for name, kw in runs]
    live = [(rate, name, stream_video(str(mp4), backend=best, forecaster=name, realtime=rate,
                                      max_frames=a.realtime_frames, **quiet))
            for rate in (30.0, 60.0) for name in ("rollforward", "hold")]
    load1 = os.getloadavg()

    print(machine())
    print(f"torch threads 1; onnxruntime {'yes' if ox.available() else 'not installed'}; load average before "
          f"{load0[0]:.2f}, after {load1[0]:.2f} (1 min) on {os.cpu_count()} cores")
    print(f"input: {take} lab video, {T} frames at 128x128 (mp4 decoded per frame); model {a.model}\n")
    print("| stage | offline ms/frame | " + " | ".join(n for n, _ in results[:3]) + " |")
    print("|---|---|" + "---|" * len(results[:3]))
    names = {"decode": "decode (mp4)", "flow": "optical flow (DIS medium)", "cnn": "flow CNN",
             "context": "context (F: BiLSTM + MLP)", "policy": "policy + value + physics + fail-safe",
             "forecast": "forecast hand-off"}
    for k, label in names.items():
        off = f"{1e3 * offline[k] / T:.2f}" if k in offline else "–"
        print(f"| {label} | {off} | " + " | ".join(f"{s['stage_ms'][k]:.2f}" for _, s in results[:3]) + " |")
    print(f"| **frames/s** | {T / sum(offline.values()):.0f} | "
          + " | ".join(f"**{s['frames_per_s']:.0f}**" for _, s in results[:3]) + " |")
    print("\n| streaming run | frames/s | forecasts done / skipped | ms per forecast (90 frames) | resets |\n"
          "|---|---|---|---|---|")
    for name, s in results:
        fms = "–" if s["forecast_ms_mean"] is None else f"{s['forecast_ms_mean']:.0f}"
        print(f"| {name} | {s['frames_per_s']:.0f} | {s['forecasts']} / {s['forecasts_skipped']} | {fms} | "
              f"{s['resets']} |")
    print("\n| live source (mp4 played at a fixed rate), forecasts every 9 frames | frames in | dropped | forecasts done / "
          "skipped | median latency ms |\n|---|---|---|---|---|")
    for rate, name, r in live:
        print(f"| {rate:.0f} fps, {name} | {r['received']} | {r['dropped']} | {r['forecasts']} / "
              f"{r['forecasts_skipped']} | {r['latency_ms_median']:.0f} |")
    print(f"(latency: the look-ahead's wait of L + 1 = 11 frames is 367 ms at 30 fps, 183 ms at 60 fps)")
    print("\n| per call | ms |\n|---|---|")
    for k, v in calls.items():
        print(f"| {k} | {v:.3f} |")
    print(f"\noffline (egopose estimate's stages): {1e3 * sum(offline.values()) / T:.2f} ms/frame, "
          f"{T / sum(offline.values()):.0f} frames/s; {est.num_resets} resets")


if __name__ == "__main__":
    main()
