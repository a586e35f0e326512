"""Policy steps per second of the imitation env against raw MuJoCo stepping of the same humanoid.

    .venv/bin/python benchmarks/bench_env.py [--envs 16] [--seconds 10]

Both run on one core in one process: "raw" is ``mj_step(nstep=15)`` per environment with the PD targets
held (the physics alone); "env" is :class:`egopose.sim.env.ImitationBatch.step` (physics + kinematics +
every reward term + observations + resets). Also: ``mujoco.rollout`` with 1 and 2 threads.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402


def timed(fn, seconds: float) -> float:
    """Calls of ``fn`` per second over about ``seconds`` (after a warm-up)."""
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--data", help="dataset (default: build the embedded one in a temp folder)")
    args = ap.parse_args()

    from egopose.data.build import build_embedded
    from egopose.data.dataset import Dataset
    from egopose.humanoid.model import Humanoid
    from egopose.rl.tracking import TRACKING_ENV
    from egopose.sim.env import ImitationBatch
    from egopose.sim.reference import load_references

    if args.data:
        ds = Dataset(args.data)
    else:
        import tempfile

        ds = build_embedded(tempfile.mkdtemp() + "/cmu", progress=False)
    h = Humanoid.load()
    refs = load_references(ds, ds.take_names, h)
    n = args.envs
    env = ImitationBatch(h, refs, n, TRACKING_ENV, seed=0)
    env.reset()
    zeros = np.zeros((n, env.action_dim))

    # raw physics from the same reference states, PD targets = the reference pose, resets when fallen
    m = h.model
    datas = [mujoco.MjData(m) for _ in range(n)]
    starts = [(r.qpos[50], r.qvel[50]) for r in refs]

    def reset_raw(i):
        q, v = starts[i % len(starts)]
        datas[i].qpos[:], datas[i].qvel[:] = q, v
        datas[i].ctrl[:] = q[7:]

    for i in range(n):
        reset_raw(i)
    counter = [0]

    def raw_step():
        for i, d in enumerate(datas):
            mujoco.mj_step(m, d, nstep=15)
        counter[0] += 1
        if counter[0] % 15 == 0:  # episodes of the baseline last about 15-20 steps
            for i in range(n):
                reset_raw(i)

    raw = timed(raw_step, args.seconds) * n
    full = timed(lambda: env.step(zeros), args.seconds) * n

    # the physics inside the env on its own states: time spent in mj_step during env steps
    spent = [0.0]
    real_step = mujoco.mj_step

    def counted(*a, **k):
        t = time.perf_counter()
        real_step(*a, **k)
        spent[0] += time.perf_counter() - t

    mujoco.mj_step = counted
    try:
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < args.seconds:
            env.step(zeros)
            steps += n
        total = time.perf_counter() - t0
    finally:
        mujoco.mj_step = real_step
    inside = steps / spent[0]

    rows = [("raw MuJoCo (mj_step x15), own reset loop", raw), ("ImitationBatch.step", full),
            ("  of which mj_step (the env's own states)", inside)]
    try:
        from mujoco import rollout

        for threads in (1, 2):
            for batch in (16, 64):
                r = rollout.Rollout(nthread=threads)
                state0 = np.zeros((batch, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
                d = mujoco.MjData(m)
                q, v = starts[0]
                d.qpos[:], d.qvel[:] = q, v
                s = np.empty(state0.shape[1])
                mujoco.mj_getState(m, d, s, mujoco.mjtState.mjSTATE_FULLPHYSICS)
                state0[:] = s
                ctrl = np.tile(q[7:], (batch, 15, 1))
                ds_ = [mujoco.MjData(m) for _ in range(max(threads, 1))]
                rate = timed(lambda: r.rollout([m] * batch, ds_, state0, ctrl), args.seconds / 2) * batch
                rows.append((f"mujoco.rollout {threads} thread(s), {batch} envs/call", rate))
                r.close()
    except Exception as e:  # noqa: BLE001 - optional comparison
        rows.append((f"mujoco.rollout unavailable: {e}", float("nan")))

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; mujoco {mujoco.__version__}; "
          f"{n} envs, default humanoid (58 DoF), 15 substeps per policy step, contacts on")
    print(f"{'what':<46}{'policy steps/s':>16}{'vs raw':>10}")
    for name, rate in rows:
        print(f"{name:<46}{rate:>16.0f}{rate / raw:>10.2f}")
    print(f"env overhead over the physics of the same states: {100 * (total / spent[0] - 1):.1f} % "
          f"(against the separate raw loop: {100 * (raw / full - 1):.1f} %; goal: at most 15 %)")


if __name__ == "__main__":
    main()
