"""Where one PPO iteration's time goes, section by section: a worker's physics, the env's own code, policy
inference, GAE; the batch's trip to the learner; the learner's update and z-filter.

    .venv/bin/python benchmarks/profile_ppo.py [--steps 10000] [--workers 2] [--envs 16] [--epochs 5]
        [--minibatch 4096] [--desired-kl 0.01] [--action-std 0.1] [--pose-half-angle] [--data DIR]

One worker collects its share (``steps / workers`` samples, ``--envs`` environments) in this process with one
BLAS thread, as a worker process runs; the sections are timed with ``perf_counter`` around the functions
named in the table (no cProfile in the worker: its per-call cost would inflate the many small NumPy calls).
The batch's trip is measured on the real batch: pickling (as ``multiprocessing`` does) and a pipe from a
thread to this one. The update runs on ``workers`` copies of the batch (the learner's real input size) under
cProfile, whose few, large torch calls it barely slows. A warm-up collection and update come first.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import platform
import pstats
import sys
import tempfile
import threading
import time

import numpy as np


class Sections:
    """Accumulated seconds and calls of named sections: ``wrap(name, fn)`` returns a timed ``fn``."""

    def __init__(self):
        self.s: dict[str, float] = {}
        self.n: dict[str, int] = {}

    def wrap(self, name, fn):
        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.s[name] = self.s.get(name, 0.0) + time.perf_counter() - t
                self.n[name] = self.n.get(name, 0) + 1
        return timed

    def clear(self):
        self.s.clear()
        self.n.clear()


def profile_worker(tr, per_worker: int, gamma: float, lam: float):
    """One collection of worker 0 with its sections timed; returns (batch, seconds by section, wall)."""
    import mujoco
    from threadpoolctl import threadpool_limits

    from egopose.rl import rollout

    w = tr.pool.workers[0]
    env = w.env
    sec = Sections()
    real = (mujoco.mj_step, rollout.mlp_forward, rollout.gae)
    mujoco.mj_step = sec.wrap("physics (mj_step x substeps)", mujoco.mj_step)
    rollout.mlp_forward = sec.wrap("policy + value inference (NumPy MLPs)", rollout.mlp_forward)
    rollout.gae = sec.wrap("GAE", rollout.gae)
    for name in ("step", "reward_terms", "observe", "reset_env"):
        setattr(env, name, sec.wrap(name, getattr(env, name)))
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            w.collect(tr.params(), per_worker, gamma, lam)  # warm-up
            sec.clear()
            t0 = time.perf_counter()
            batch = w.collect(tr.params(), per_worker, gamma, lam)
            wall = time.perf_counter() - t0
    finally:
        mujoco.mj_step, rollout.mlp_forward, rollout.gae = real
        for name in ("step", "reward_terms", "observe", "reset_env"):
            delattr(env, name)
    s = sec.s
    phys = s["physics (mj_step x substeps)"]
    resets = s.get("reset_env", 0.0)
    # mj_step runs inside env.step's simulate only (resets call mj_forward): the rest of step is the env's code
    out = {
        "physics (mj_step x substeps)": phys,
        "env: reward terms": s["reward_terms"],
        "env: observations": s["observe"],
        "env: episode resets": resets,
        "env: rest of step (ctrl, kinematics, reads, falls)": s["step"] - phys - s["reward_terms"] - s["observe"]
        - resets,
        "policy + value inference (NumPy MLPs)": s["policy + value inference (NumPy MLPs)"],
        "GAE": s["GAE"],
    }
    out["rest of collect (noise, buffers, stacking, packing)"] = wall - s["step"] - out[
        "policy + value inference (NumPy MLPs)"] - out["GAE"]
    out["_mlp_per_step"] = sec.n["policy + value inference (NumPy MLPs)"] / sec.n["step"]
    return batch, out, wall


def transfer(batch) -> dict[str, float]:
    """Pickled size (MB) of the batch and the seconds of pickling, unpickling and a pipe transfer."""
    import multiprocessing as mp
    import pickle
    from multiprocessing.reduction import ForkingPickler

    t0 = time.perf_counter()
    data = bytes(ForkingPickler.dumps(batch))
    t1 = time.perf_counter()
    pickle.loads(data)
    t2 = time.perf_counter()
    a, b = mp.Pipe()
    th = threading.Thread(target=a.send, args=(batch,))
    t3 = time.perf_counter()
    th.start()
    b.recv()
    th.join()
    t4 = time.perf_counter()
    return {"mb": len(data) / 1e6, "dumps": t1 - t0, "loads": t2 - t1, "pipe": t4 - t3}


#: the update's sections: label -> the functions whose cumulative time they are (cProfile names)
UPDATE_GROUPS = (("backward", ("run_backward",)), ("forward, also the no-grad ones", ("linear", "relu")),
                 ("Adam steps", ("_single_tensor_adam", "_multi_tensor_adam", "_fused_adam")),
                 ("gradient clipping", ("clip_grad_norm_",)))


def _named(key: tuple, names) -> bool:
    """Whether a cProfile entry's function is one of ``names`` (Python functions, methods or builtins)."""
    f = key[2]
    return any(f == n or f.startswith(f"<method '{n}'") or f.endswith(f".{n}>") for n in names)


def profile_update(tr, batches) -> tuple[float, dict[str, float]]:
    """The trainer's update on ``batches`` (as ``Trainer.iterate`` concatenates them) under cProfile."""
    from egopose.rl.ppo import ppo_update

    t0 = time.perf_counter()
    batch = tr.learner_batch(batches)
    concat = time.perf_counter() - t0
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    ppo_update(tr.policy, tr.value, tr.opt_pi, tr.opt_v, batch, tr.cfg.ppo, tr.rng)
    pr.disable()
    total = time.perf_counter() - t0
    st = pstats.Stats(pr).stats  # {(file, line, name): (cc, nc, tottime, cumtime, callers)}
    groups = {}
    for label, names in UPDATE_GROUPS:
        groups[label] = sum(v[3] for k, v in st.items() if _named(k, names))
    groups["rest (indexing, ratio, KL, losses, stats)"] = total - sum(groups.values())
    t0 = time.perf_counter()
    for b in batches:
        tr.norm_update(b)
    zf = time.perf_counter() - t0
    return concat, {**groups, "total": total}, zf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000, help="samples per iteration (all workers)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--envs", type=int, default=16, help="environments per worker")
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--minibatch", type=int, default=4096)
    ap.add_argument("--desired-kl", type=float, default=0.01)
    ap.add_argument("--action-std", type=float, default=0.1)
    ap.add_argument("--pose-half-angle", action="store_true")
    ap.add_argument("--torch-threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--data", help="dataset (default: build the embedded one in a temp folder)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.torch_threads)
    from egopose.data.build import build_embedded
    from egopose.data.dataset import Dataset
    from egopose.rl.ppo import PPOConfig
    from egopose.rl.tracking import TRACKING_ENV, single_subject_takes
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    ds = Dataset(args.data) if args.data else build_embedded(tempfile.mkdtemp() + "/cmu", progress=False)
    env = dataclasses.replace(TRACKING_ENV, pose_half_angle=args.pose_half_angle)
    ppo = dataclasses.replace(PPOConfig(), epochs=args.epochs, minibatch=args.minibatch, desired_kl=args.desired_kl,
                              action_std=args.action_std)
    cfg = PPOTrainConfig(dataset=str(ds.path), takes=tuple(single_subject_takes(ds, "train")),
                         out=tempfile.mkdtemp(), steps_per_iter=args.steps, num_workers=1, inline=True,
                         envs_per_worker=args.envs, env=env, ppo=ppo)
    tr = Trainer(cfg, progress=False)
    per_worker = -(-args.steps // args.workers)
    batch, worker, wall = profile_worker(tr, per_worker, ppo.gamma, ppo.lam)
    ipc = transfer(batch)
    batches = [batch] * args.workers
    profile_update(tr, batches)  # warm-up
    concat, update, zf = profile_update(tr, batches)
    learner = concat + update["total"] + zf
    # the iteration's wall time as the pool runs it: the workers in parallel, then the learner serially
    trip = ipc["pipe"] * args.workers  # the learner reads the workers' pipes one after the other
    it = wall + trip + learner
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; python "
          f"{platform.python_version()}, torch {torch.__version__}, torch threads {args.torch_threads}")
    print("command: " + " ".join([os.path.basename(sys.executable), *sys.argv]))
    print(f"one worker collects {batch['samples']} samples ({args.envs} envs); the learner updates on "
          f"{batch['samples'] * args.workers} ({args.epochs} epochs of minibatch {args.minibatch}, desired KL "
          f"{args.desired_kl})")
    print(f"{'section':<60}{'s / iter':>10}{'% iter':>8}{'% physics':>11}")
    phys = worker["physics (mj_step x substeps)"]
    mlp_per_step = worker.pop("_mlp_per_step")

    def line(name, s):
        print(f"{name:<60}{s:>10.3f}{100 * s / it:>8.1f}{100 * s / phys:>11.1f}")

    print("worker (each worker, in parallel):")
    for k, v in worker.items():
        line("  " + k, v)
    line("  = collection", wall)
    print(f"  ({mlp_per_step:.2f} MLP forwards per env step: policy, V(s_t), and V(s_t+1) only where an episode "
          "ended)")
    print(f"batch to the learner ({ipc['mb']:.1f} MB pickled per worker; pickling {ipc['dumps']:.3f} s, "
          f"unpickling {ipc['loads']:.3f} s of it):")
    line(f"  pipe transfer x {args.workers} workers, read one after the other", trip)
    print("learner (serial):")
    line("  concatenation", concat)
    for k, v in update.items():
        if k != "total":
            line("  update: " + k, v)
    line("  z-filter", zf)
    line("  = learner", learner)
    line("iteration (collection + transfers + learner)", it)
    print(f"physics share of the iteration: {100 * phys / it:.1f} %; samples/s of this estimate: "
          f"{batch['samples'] * args.workers / it:.0f}")


if __name__ == "__main__":
    main()
