"""The forecasting policy's recurrent PPO update: ν's LSTM cell stepped frame by frame against one fused LSTM.

    .venv/bin/python benchmarks/bench_forecast_update.py [--steps 4096] [--envs 16] [--torch-threads 1] [--repeats 3]

One collected batch (the embedded dataset's cross-subject training takes, synthetic ψ: the update's cost does not
depend on the features' values), warm-started from the shipped velocity-target tracker with the velocity lead, as
``egopose train forecaster --velocity-target``. Each repeat runs the same update (FORECAST_PPO: 5 epochs of
minibatch 1024, sequences of 30) from the same weights and optimiser state with each unroll; the step-by-step
unroll is the pre-fused code path, kept here as the baseline. Also printed: the largest difference between the
two unrolls' action means and values on the whole batch (the same function, so float rounding only). Median of
the repeats.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

import egopose  # noqa: F401

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_video import machine  # noqa: E402

import egopose.rl.recurrent as rec  # noqa: E402
from egopose.data.build import build_embedded, default_dataset_dir  # noqa: E402
from egopose.data.dataset import Dataset  # noqa: E402
from egopose.data.protocols import held_out_subject, training_takes  # noqa: E402
from egopose.rl.forecast_nets import ForecastNetConfig  # noqa: E402
from egopose.rl.forecast_trainer import ForecastTrainConfig, ForecastTrainer  # noqa: E402

TRACKER = "checkpoints/tracker-paper-scale/velocity"


def loop_unroll(net, x, per_step, psi, hc):
    """The pre-fused unroll: ``net.step`` frame by frame (policy: per_step = raw inputs; value: t/T)."""
    phi = net.context(psi)
    out = []
    for s in range(x.shape[1]):
        y, hc = net.step(x[:, s], per_step[:, s], phi, hc)
        out.append(y)
    return torch.stack(out, dim=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4096)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.torch_threads)
    path = default_dataset_dir()
    if not (path / "dataset.json").exists():
        build_embedded(path)
    ds = Dataset(path)
    takes = training_takes(ds, held_out_subject(ds, None))
    psi = [np.random.default_rng(k).standard_normal((ds.take(n).num_frames, 128)).astype(np.float32)
           for k, n in enumerate(takes)]
    out = Path("/tmp/egopose-bench-forecast-update")
    import shutil

    shutil.rmtree(out, ignore_errors=True)
    cfg = ForecastTrainConfig(dataset=str(path), takes=tuple(takes), out=str(out), steps_per_iter=args.steps,
                              num_envs=args.envs, init_from=TRACKER, net=ForecastNetConfig(velocity_lead=True))
    tr = ForecastTrainer(cfg, psi=psi, progress=False)
    batch = tr.collect()
    t = rec._tensors(batch)
    with torch.no_grad():
        psi_t = t["psi"][t["ep"]]
        m_loop = loop_unroll(tr.policy, t["x"], t["q"], psi_t, (t["hp"], t["cp"]))
        m_fused = rec.unroll_policy(tr.policy, t["x"], t["q"], psi_t, (t["hp"], t["cp"]))
        v_loop = loop_unroll(tr.value, t["x"], t["tau"], psi_t, (t["hv"], t["cv"]))
        v_fused = rec.unroll_value(tr.value, t["x"], t["tau"], psi_t, (t["hv"], t["cv"]))
    mask = t["mask"].bool()
    d_mean = float((m_loop - m_fused).abs()[mask].max())
    d_val = float((v_loop - v_fused).abs()[mask].max())
    start = (copy.deepcopy(tr.policy.state_dict()), copy.deepcopy(tr.value.state_dict()),
             copy.deepcopy(tr.opt_pi.state_dict()), copy.deepcopy(tr.opt_v.state_dict()))
    fused = (rec.unroll_policy, rec.unroll_value)

    def run(which):
        tr.policy.load_state_dict(start[0])
        tr.value.load_state_dict(start[1])
        tr.opt_pi.load_state_dict(start[2])
        tr.opt_v.load_state_dict(start[3])
        rec.unroll_policy, rec.unroll_value = (loop_unroll, loop_unroll) if which == "loop" else fused
        t0 = time.perf_counter()
        rec.recurrent_ppo_update(tr.policy, tr.value, tr.opt_pi, tr.opt_v, batch, cfg.ppo, np.random.default_rng(0))
        return time.perf_counter() - t0

    times = {"loop": [], "fused": []}
    for _ in range(args.repeats):
        for which in ("loop", "fused"):
            times[which].append(run(which))
    rec.unroll_policy, rec.unroll_value = fused
    loop_s, fused_s = statistics.median(times["loop"]), statistics.median(times["fused"])
    n = batch["samples"]
    print(machine())
    print(f"{args.torch_threads} torch thread(s); batch {n} samples, "
          f"{args.envs} envs; {cfg.ppo.epochs} epochs x minibatch {cfg.ppo.minibatch}, sequences of {cfg.chunk}")
    print(f"largest |difference| loop vs fused on the batch: action mean {d_mean:.2e} rad, value {d_val:.2e}\n")
    print("| unroll of the nu / value LSTM cells | update s (median of %d) | samples/s of the update | vs loop |"
          % args.repeats)
    print("| --- | --- | --- | --- |")
    for name, s in (("step by step (LSTMCell per frame; before)", loop_s), ("fused nn.LSTM (now)", fused_s)):
        print(f"| {name} | {s:.2f} | {n / s:,.0f} | {loop_s / s:.2f}x |")


if __name__ == "__main__":
    main()
