"""Rollout worker processes run their numeric libraries single-threaded; the parent's settings survive."""

from __future__ import annotations

import os

from egopose.rl.pool import WORKER_THREAD_ENV, ProcessPool, _environment


def test_environment_block_sets_then_restores(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "7")
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    with _environment({"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}):
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1" and os.environ["MKL_NUM_THREADS"] == "1"
    assert os.environ["OPENBLAS_NUM_THREADS"] == "7" and "MKL_NUM_THREADS" not in os.environ


def test_process_workers_are_single_threaded(embedded_dataset, monkeypatch):
    from egopose.rl.rollout import WorkerSpec
    from egopose.rl.tracking import TRACKING_ENV

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    spec = WorkerSpec(str(embedded_dataset.path), tuple(embedded_dataset.take_names[:1]), TRACKING_ENV, num_envs=1)
    pool = ProcessPool(spec, 2, seed=0)
    try:
        settings = pool.thread_settings()
    finally:
        pool.close()
    assert len(settings) == 2
    for s in settings:
        assert {k: s[k] for k in WORKER_THREAD_ENV} == WORKER_THREAD_ENV
        assert s["torch_threads"] in (None, 1)
    assert "OPENBLAS_NUM_THREADS" not in os.environ  # the learner keeps its own threads


def test_inline_workers_collect_with_one_blas_thread(embedded_dataset, monkeypatch):
    from threadpoolctl import threadpool_info

    from egopose.rl.pool import InlinePool
    from egopose.rl.rollout import RolloutWorker, WorkerSpec
    from egopose.rl.tracking import TRACKING_ENV

    seen = []
    monkeypatch.setattr(RolloutWorker, "collect", lambda self, *a: seen.append(
        [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]))
    spec = WorkerSpec(str(embedded_dataset.path), tuple(embedded_dataset.take_names[:1]), TRACKING_ENV, num_envs=1)
    InlinePool(spec, 1, seed=0).collect(None, 1, 0.95, 0.95)
    assert seen and seen[0] and all(n == 1 for n in seen[0])
