"""Samples per second of whole PPO iterations: egopose against Stable-Baselines3 on the same env,
network (300, 200) and batch; 1 against 2 workers; peak memory.

    .venv/bin/pip install -e '.[bench]'      # stable-baselines3
    .venv/bin/python benchmarks/bench_ppo.py [--steps 8192] [--iterations 2]

One iteration = collect ``--steps`` samples (16 envs per worker) + 10 epochs of minibatch 2048 updates.
SB3 runs the Gymnasium env ``egopose/Imitation-v0`` in a ``DummyVecEnv`` of 16 (one process, like one
egopose worker), n_steps = steps / 16, batch_size 2048, n_epochs 10, gamma 0.95, gae_lambda 0.95,
clip 0.2, fixed-ish std (log_std_init = log √0.1), ReLU (300, 200) for policy and value.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import tempfile
import time

import numpy as np


def ours(ds, takes, steps, iterations, workers) -> float:
    from egopose.rl.tracking import TRACKING_ENV
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    cfg = PPOTrainConfig(dataset=str(ds.path), takes=tuple(takes), out=tempfile.mkdtemp(), iterations=iterations + 1,
                      steps_per_iter=steps, num_workers=workers, envs_per_worker=16, inline=workers == 1,
                      env=TRACKING_ENV, checkpoint_every=10_000)
    tr = Trainer(cfg, progress=False)
    try:
        tr.iterate()  # warm-up (worker start, first allocations)
        t0 = time.perf_counter()
        first = tr.samples
        for _ in range(iterations):
            tr.iterate()
        return (tr.samples - first) / (time.perf_counter() - t0)
    finally:
        tr.pool.close()


def _make_env(path, takes):
    from egopose.rl.tracking import TRACKING_ENV
    from egopose.sim.gym_env import ImitationEnv

    return ImitationEnv(path, list(takes), TRACKING_ENV)


def sb3(ds, takes, steps, iterations, processes: int = 0) -> float:
    """SB3 PPO; ``processes=0``: DummyVecEnv of 16 in this process, else SubprocVecEnv of that many."""
    import functools

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    make = functools.partial(_make_env, str(ds.path), tuple(takes))
    n = processes or 16
    env = SubprocVecEnv([make] * n, start_method="spawn") if processes else DummyVecEnv([make] * n)
    model = PPO("MlpPolicy", env, n_steps=steps // n, batch_size=2048, n_epochs=10, gamma=0.95, gae_lambda=0.95,
                clip_range=0.2, learning_rate=5e-5, device="cpu", verbose=0, seed=0,
                policy_kwargs=dict(net_arch=dict(pi=[300, 200], vf=[300, 200]), activation_fn=torch.nn.ReLU,
                                   log_std_init=float(np.log(np.sqrt(0.1)))))
    model.learn(total_timesteps=steps)  # warm-up iteration
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps * iterations, reset_num_timesteps=False)
    rate = steps * iterations / (time.perf_counter() - t0)
    env.close()
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=8192)
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--skip-sb3", action="store_true")
    ap.add_argument("--torch-threads", type=int, default=os.cpu_count() or 1,
                    help="threads for the learners' updates, egopose's and SB3's alike (default: all cores; the "
                    "rollout workers of both run single-threaded)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.torch_threads)
    from egopose.data.build import build_embedded
    from egopose.rl.tracking import single_subject_takes

    ds = build_embedded(tempfile.mkdtemp() + "/cmu", progress=False)
    takes = single_subject_takes(ds, "train")
    rows = []
    one = ours(ds, takes, args.steps, args.iterations, 1)
    rows.append(("egopose PPO, 1 worker (in process)", one))
    two = ours(ds, takes, args.steps, args.iterations, 2)
    rows.append(("egopose PPO, 2 worker processes", two))
    if not args.skip_sb3:
        base = sb3(ds, takes, args.steps, args.iterations)
        rows.append(("Stable-Baselines3 PPO, DummyVecEnv(16)", base))
        rows.append(("Stable-Baselines3 PPO, SubprocVecEnv(2)", sb3(ds, takes, args.steps, args.iterations, 2)))
    else:
        base = float("nan")
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; {args.steps} samples "
          f"per iteration, {args.iterations} timed iterations after one warm-up; torch threads {args.torch_threads}")
    print(f"{'what':<42}{'samples/s':>11}{'vs SB3':>9}")
    for name, r in rows:
        print(f"{name:<42}{r:>11.0f}{r / base:>9.2f}")
    print(f"2 workers / 1 worker: {two / one:.2f}x (linear: 2.00x)")
    print(f"peak resident memory: learner {me:.0f} MB, largest worker {kids:.0f} MB "
          f"(total for 2 workers about {me + 2 * kids:.0f} MB; goal under 4 GB)")


if __name__ == "__main__":
    main()
