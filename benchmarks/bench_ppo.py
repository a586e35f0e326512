"""Samples per second of whole PPO iterations: egopose against Stable-Baselines3 on the same env,
network (300, 200) and batch; 1 against N workers; each against the bare physics of the same humanoid on as
many threads (``mujoco.rollout``, measured in the same run); peak memory.

    .venv/bin/pip install -e '.[bench]'      # stable-baselines3
    .venv/bin/python benchmarks/bench_ppo.py [--steps 8192] [--iterations 2] [--workers 2] [--envs 16]
        [--epochs 10] [--minibatch 2048] [--desired-kl 0] [--action-std S] [--pose-half-angle] [--overlap]
        [--data DIR] [--skip-sb3]

One iteration = collect ``--steps`` samples (``--envs`` per worker) + ``--epochs`` epochs of minibatch
``--minibatch`` updates. The long tracker runs' configuration is ``--steps 10000 --envs 16 --epochs 5
--minibatch 4096 --desired-kl 0.01 --action-std 0.1 --pose-half-angle``. SB3 runs the Gymnasium env
``egopose/Imitation-v0`` in a ``DummyVecEnv`` of 16 (one process, like one egopose worker), n_steps =
steps / 16, the same batch size and epochs, gamma 0.95, gae_lambda 0.95, clip 0.2, fixed-ish std
(log_std_init = log √0.1), ReLU (300, 200) for policy and value (no KL-adapted rate).

"physics": ``mujoco.rollout`` of one policy step (15 substeps, PD targets held at the reference pose) from
reference states of the same takes, ``envs x threads`` environments per call on 1 and on ``--workers``
threads: what the machine's cores give for the physics alone. The column "vs physics" divides a row's
samples/s by the physics on as many threads as the row keeps busy collecting (its worker count).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import tempfile
import time

import numpy as np


def _env(args):
    import dataclasses

    from egopose.rl.tracking import TRACKING_ENV

    return dataclasses.replace(TRACKING_ENV, pose_half_angle=args.pose_half_angle)


def ours(ds, takes, args, workers, overlap=False) -> tuple[float, float, float]:
    """egopose's samples/s over ``args.iterations`` iterations after a warm-up, and the mean collect and update
    seconds of an iteration (overlap: collect = the wait for the batch)."""
    import dataclasses

    from egopose.rl.ppo import PPOConfig
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    ppo = dataclasses.replace(PPOConfig(), epochs=args.epochs, minibatch=args.minibatch, desired_kl=args.desired_kl)
    if args.action_std is not None:
        ppo = dataclasses.replace(ppo, action_std=args.action_std)
    cfg = PPOTrainConfig(dataset=str(ds.path), takes=tuple(takes), out=tempfile.mkdtemp(),
                         iterations=args.iterations + 1, steps_per_iter=args.steps, num_workers=workers,
                         envs_per_worker=args.envs, inline=workers == 1, env=_env(args), ppo=ppo,
                         checkpoint_every=10_000, overlap=overlap)
    tr = Trainer(cfg, progress=False)
    try:
        tr.iterate()  # warm-up (worker start, first allocations; overlap: the second batch starts here)
        t0 = time.perf_counter()
        first = tr.samples
        rows = [tr.iterate() for _ in range(args.iterations)]
        rate = (tr.samples - first) / (time.perf_counter() - t0)
        return rate, float(np.mean([r["collect_s"] for r in rows])), float(np.mean([r["update_s"] for r in rows]))
    finally:
        tr.pool.close()


def physics(ds, takes, args, threads: int, seconds: float) -> float:
    """Policy steps per second of ``mujoco.rollout`` on ``threads`` threads: ``args.envs x threads`` humanoids
    per call, each one policy step (``substeps`` physics steps, PD targets held at its reference pose) from a
    reference state of ``takes`` (the same states every call)."""
    import mujoco
    from mujoco import rollout

    from egopose.humanoid.model import Humanoid
    from egopose.sim.env import pd_model
    from egopose.sim.reference import load_references

    cfg = _env(args)
    h = Humanoid.load()
    m = pd_model(h, cfg.gains, cfg.joint_ranges, cfg.self_collision)  # the model the env steps
    refs = load_references(ds, list(takes), h)
    rng = np.random.default_rng(0)
    n = args.envs * threads
    kind = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros((n, mujoco.mj_stateSize(m, kind)))
    ctrl = np.zeros((n, cfg.substeps, m.nu))
    d = mujoco.MjData(m)
    for i in range(n):
        r = refs[int(rng.integers(len(refs)))]
        f = int(rng.integers(r.num_frames))
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = r.qpos[f], r.qvel[f]
        mujoco.mj_getState(m, d, state0[i], kind)
        ctrl[i] = r.qpos[f, 7:]
    datas = [mujoco.MjData(m) for _ in range(threads)]
    ro = rollout.Rollout(nthread=threads)
    try:
        ro.rollout([m] * n, datas, state0, ctrl)  # warm-up
        k, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            ro.rollout([m] * n, datas, state0, ctrl)
            k += 1
        return k * n / (time.perf_counter() - t0)
    finally:
        ro.close()


def _make_env(path, takes):
    from egopose.rl.tracking import TRACKING_ENV
    from egopose.sim.gym_env import ImitationEnv

    return ImitationEnv(path, list(takes), TRACKING_ENV)


def sb3(ds, takes, steps, iterations, processes: int = 0, minibatch: int = 2048, epochs: int = 10) -> float:
    """SB3 PPO; ``processes=0``: DummyVecEnv of 16 in this process, else SubprocVecEnv of that many."""
    import functools

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    make = functools.partial(_make_env, str(ds.path), tuple(takes))
    n = processes or 16
    env = SubprocVecEnv([make] * n, start_method="spawn") if processes else DummyVecEnv([make] * n)
    model = PPO("MlpPolicy", env, n_steps=steps // n, batch_size=minibatch, n_epochs=epochs, gamma=0.95,
                gae_lambda=0.95, clip_range=0.2, learning_rate=5e-5, device="cpu", verbose=0, seed=0,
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
    ap.add_argument("--steps", type=int, default=8192, help="samples per iteration (all workers together)")
    ap.add_argument("--iterations", type=int, default=2, help="timed iterations (after one warm-up)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the multi-worker rows (default 2)")
    ap.add_argument("--envs", type=int, default=16, help="environments per worker (default 16)")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--minibatch", type=int, default=2048)
    ap.add_argument("--desired-kl", type=float, default=0.0, help="adapt the policy's rate to this KL (egopose only)")
    ap.add_argument("--action-std", type=float, help="σ of the policy's Gaussian (egopose; default the paper's)")
    ap.add_argument("--pose-half-angle", action="store_true", help="Eq. 3 on half the angle (the long runs' setting)")
    ap.add_argument("--overlap", action="store_true", help="also time the multi-worker row with overlapped collection")
    ap.add_argument("--data", help="dataset (default: build the embedded one in a temp folder)")
    ap.add_argument("--physics-seconds", type=float, default=5.0, help="time of each physics measurement")
    ap.add_argument("--skip-sb3", action="store_true")
    ap.add_argument("--torch-threads", type=int, default=os.cpu_count() or 1,
                    help="threads for the learners' updates, egopose's and SB3's alike (default: all cores; the "
                    "rollout workers of both run single-threaded)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.torch_threads)
    from egopose.data.build import build_embedded
    from egopose.data.dataset import Dataset
    from egopose.rl.tracking import single_subject_takes

    ds = Dataset(args.data) if args.data else build_embedded(tempfile.mkdtemp() + "/cmu", progress=False)
    takes = single_subject_takes(ds, "train")
    N = args.workers
    phys = {t: physics(ds, takes, args, t, args.physics_seconds) for t in sorted({1, N, 2})}
    rows = []  # (what, samples/s, threads it collects on, collect s, update s)
    one = ours(ds, takes, args, 1)
    rows.append(("egopose PPO, 1 worker (in process)", one[0], 1, *one[1:]))
    many = ours(ds, takes, args, N)
    rows.append((f"egopose PPO, {N} worker processes", many[0], N, *many[1:]))
    if args.overlap:
        ov = ours(ds, takes, args, N, overlap=True)
        rows.append((f"egopose PPO, {N} worker processes, overlapped", ov[0], N, *ov[1:]))
    nan = float("nan")
    if not args.skip_sb3:
        base = sb3(ds, takes, args.steps, args.iterations, minibatch=args.minibatch, epochs=args.epochs)
        rows.append(("Stable-Baselines3 PPO, DummyVecEnv(16)", base, 1, nan, nan))
        rows.append(("Stable-Baselines3 PPO, SubprocVecEnv(2)", sb3(ds, takes, args.steps, args.iterations, 2,
                                                                    args.minibatch, args.epochs), 2, nan, nan))
    else:
        base = nan
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; {args.steps} samples "
          f"per iteration, {args.envs} envs per worker, {args.epochs} epochs of minibatch {args.minibatch}, desired "
          f"KL {args.desired_kl}; {args.iterations} timed iterations after one warm-up; torch threads "
          f"{args.torch_threads}")
    print("command: " + " ".join([os.path.basename(sys.executable), *sys.argv]))
    for t, r in phys.items():
        print(f"physics (mujoco.rollout, {t} thread{'s' if t > 1 else ''}, {args.envs * t} envs per call): "
              f"{r:.0f} policy steps/s")
    print(f"{'what':<48}{'samples/s':>11}{'vs SB3':>8}{'vs physics':>12}{'collect s':>11}{'update s':>10}")
    for name, r, t, c, u in rows:
        print(f"{name:<48}{r:>11.0f}{r / base:>8.2f}{r / phys[t]:>12.2f}{c:>11.2f}{u:>10.2f}")
    print(f"{N} workers / 1 worker: {many[0] / one[0]:.2f}x (linear: {N:.2f}x); physics {N} / 1 threads: "
          f"{phys[N] / phys[1]:.2f}x")
    print(f"peak resident memory: learner {me:.0f} MB, largest worker {kids:.0f} MB "
          f"(total for {N} workers about {me + N * kids:.0f} MB; goal under 4 GB)")


if __name__ == "__main__":
    main()
