"""Scale-out: one PPO iteration through rollout workers running as actors of a local Ray instance."""

from __future__ import annotations

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="install the ray extra: pip install -e '.[ray]'")


def test_one_iteration_on_ray(tmp_path, embedded_dataset):
    from egopose.rl.tracking import TRACKING_ENV
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    takes = tuple(embedded_dataset.take_names[:3])
    common = dict(dataset=str(embedded_dataset.path), takes=takes, iterations=1, steps_per_iter=200, num_workers=2,
                  envs_per_worker=2, seed=11, env=TRACKING_ENV)
    try:
        tr = Trainer(PPOTrainConfig(out=str(tmp_path / "ray"), ray_address="local", **common), progress=False)
        rows = tr.train()
        from egopose.rl.pool import WORKER_THREAD_ENV, RayPool
        from egopose.rl.rollout import WorkerSpec

        pool = RayPool(WorkerSpec(common["dataset"], takes[:1], TRACKING_ENV, num_envs=1), 1, 0, "local")
        settings = pool.thread_settings()
        pool.close()
    finally:
        ray.shutdown()
    assert rows[0]["samples"] == 200 and np.isfinite(rows[0]["reward"])
    assert {k: settings[0][k] for k in WORKER_THREAD_ENV} == WORKER_THREAD_ENV  # actors single-threaded too
    # the same seed through local processes gives the same iteration: workers are seeded by index
    local = Trainer(PPOTrainConfig(out=str(tmp_path / "local"), **common), progress=False).train()
    assert local[0]["reward"] == pytest.approx(rows[0]["reward"], rel=1e-12)
    assert (tmp_path / "ray" / "checkpoint" / "policy.safetensors").exists()
