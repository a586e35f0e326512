"""Offline estimation throughput (``egopose estimate``) on this machine, stage by stage.

    .venv/bin/python benchmarks/bench_estimate.py [--model egopose/pretrained/estimator] [--frames 600]

Input: the lab video of the held-out subject's first take (rendered if missing) of the embedded dataset.
Stages: optical flow, the flow CNN (batch 64), the regressor F over the whole sequence, and the policy
under physics with the value fail-safe (one policy step = policy + value MLPs in NumPy + 15 MuJoCo
substeps + observation). The baseline, measured in the same run, is the physics alone (15 ``mj_step``
per frame on the same states), so the policy-loop overhead reads as a ratio. Median of 3 repeats.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

import egopose  # noqa: F401  (sets the headless GL default before MuJoCo loads)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_video import machine  # noqa: E402

from egopose.data.build import build_embedded, default_dataset_dir  # noqa: E402
from egopose.data.protocols import eval_set  # noqa: E402
from egopose.features.cache import encode  # noqa: E402
from egopose.features.flow import compute_flow  # noqa: E402
from egopose.infer.estimate import EstimationModel, simulate_estimate  # noqa: E402
from egopose.pipelines import default_model_dir  # noqa: E402


def timed(fn, repeats=3):
    out, ts = None, []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return out, statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(default_model_dir()))
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--torch-threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.torch_threads)
    ds = build_embedded(default_dataset_dir(), progress=False)
    model = EstimationModel.load(a.model)
    es = eval_set(ds, "cross-subject", model.meta.get("held_out_subject"))
    take = es.takes[0]
    d = ds.video_dir("lab", take)
    if not (d / "ego.npy").exists():
        from egopose.video.render import render_dataset

        render_dataset(ds.path, "lab", seed=0, takes=[take])
    frames = np.load(d / "ego.npy")[:a.frames]
    T = len(frames)
    flow, t_flow = timed(lambda: compute_flow(frames, model.encoder.flow))
    psi, t_cnn = timed(lambda: encode(model.encoder.encoder, flow))
    (z_hat, phi), t_f = timed(lambda: model.regressor.predict(psi))
    est, t_pol = timed(lambda: simulate_estimate(model, z_hat, phi, "value"))
    # baseline: the physics alone, 15 substeps per frame from the same states
    m = model.humanoid.model
    dd = mujoco.MjData(m)

    def physics():
        for t in range(T - 1):
            dd.qpos[:] = est.qpos[t]
            dd.qvel[:] = 0.0
            mujoco.mj_forward(m, dd)
            mujoco.mj_step(m, dd, nstep=15)

    _, t_phys = timed(physics)
    rows = [("optical flow (DIS medium)", t_flow), ("flow CNN, batch 64", t_cnn), ("regressor F (whole sequence)", t_f),
            ("policy + value + physics + fail-safe", t_pol)]
    total = sum(t for _, t in rows)
    print(machine())
    print(f"torch threads {a.torch_threads}, mujoco {mujoco.__version__}")
    print(f"input: {take} lab video, {T} frames at 128x128; model {a.model}; {est.num_resets} resets\n")
    print("| stage | ms/frame | frames/s |\n|---|---|---|")
    for name, t in rows:
        print(f"| {name} | {1e3 * t / T:.2f} | {T / t:.0f} |")
    print(f"| **all stages** | {1e3 * total / T:.2f} | {T / total:.0f} |")
    print(f"\nbaseline, same run: physics alone (mj_forward + 15 mj_step per frame) {1e3 * t_phys / T:.2f} ms/frame; "
          f"policy loop / physics = {t_pol / t_phys:.2f}x")


if __name__ == "__main__":
    main()
