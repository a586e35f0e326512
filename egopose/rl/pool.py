"""Where rollout workers run: in this process, in local processes, or on a Ray cluster.

All pools share one interface (:class:`WorkerPool`): ``collect(params, steps_per_worker, gamma, lam) ->
list[batch]``, ``rng_states()``, ``set_rng_states(states)``, ``thread_settings()``, ``close()``. Worker ``i`` is
seeded ``seed + 1000 i`` wherever it runs, so a run is the same on every pool.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from contextlib import contextmanager
from typing import Protocol

from egopose.rl.rollout import WORKER_THREAD_ENV, Params, RolloutWorker, WorkerSpec


class WorkerPool(Protocol):
    """What the trainer asks of a pool of rollout workers (:class:`~egopose.rl.rollout.RolloutWorker`)."""

    def collect(self, params: Params, steps: int, gamma: float, lam: float) -> list[dict]:
        """Every worker runs fresh episodes with ``params`` for ``steps`` samples (rounded up to whole env
        steps) and computes GAE(γ = ``gamma``, λ = ``lam``); one batch per worker, in worker order
        (:meth:`RolloutWorker.collect`)."""

    def rng_states(self) -> list[dict]:
        """Each worker's RNG states, in worker order (what a checkpoint stores to resume exactly)."""

    def set_rng_states(self, states: list[dict]) -> None:
        """Restore the workers' RNG states from :meth:`rng_states`' list."""

    def thread_settings(self) -> list[dict]:
        """Each worker's thread settings (:meth:`RolloutWorker.thread_settings`), in worker order."""

    def close(self) -> None:
        """Stop the workers; the pool is unusable afterwards."""


@contextmanager
def _environment(values: dict[str, str]):
    """Set environment variables for processes started inside the block (spawned children read them
    before they import NumPy), then restore the parent's."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _seed(seed: int, i: int) -> int:
    return seed + 1000 * i


class InlinePool:
    """Workers in the learner's process. NumPy's BLAS is already loaded here, so instead of the environment
    the pool limits its thread pool to one thread while collecting (``threadpoolctl``); the learner's
    update keeps its threads."""

    def __init__(self, spec: WorkerSpec, num_workers: int, seed: int):
        self.workers = [RolloutWorker(spec, _seed(seed, i)) for i in range(num_workers)]

    def collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.collect`, one worker after the other, BLAS limited to one thread."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return [w.collect(params, steps, gamma, lam) for w in self.workers]

    def rng_states(self):
        """:meth:`WorkerPool.rng_states`."""
        return [w.get_rng_state() for w in self.workers]

    def set_rng_states(self, states):
        """:meth:`WorkerPool.set_rng_states`."""
        for w, s in zip(self.workers, states):
            w.set_rng_state(s)

    def thread_settings(self):
        """:meth:`WorkerPool.thread_settings`: in-process workers share the learner's settings."""
        return [w.thread_settings() for w in self.workers]

    def close(self):
        """Nothing to stop: the workers live in this process."""


def _serve(conn, spec, seed):
    try:
        w = RolloutWorker(spec, seed)
        conn.send(("ok", None))
    except Exception as e:  # noqa: BLE001 - report construction errors to the parent
        conn.send(("error", repr(e)))
        return
    while True:
        cmd, args = conn.recv()
        if cmd == "close":
            return
        try:
            out = getattr(w, cmd)(*args)
            conn.send(("ok", out))
        except Exception as e:  # noqa: BLE001
            conn.send(("error", repr(e)))


class ProcessPool:
    """One local process per worker (``spawn``: no state shared with the learner's threads)."""

    def __init__(self, spec: WorkerSpec, num_workers: int, seed: int):
        ctx = mp.get_context("spawn")
        self.conns, self.procs = [], []
        with _environment(WORKER_THREAD_ENV):
            for i in range(num_workers):
                a, b = ctx.Pipe()
                p = ctx.Process(target=_serve, args=(b, spec, _seed(seed, i)), daemon=True)
                p.start()
                self.conns.append(a)
                self.procs.append(p)
        for c in self.conns:
            self._check(c.recv())

    @staticmethod
    def _check(msg):
        status, out = msg
        if status != "ok":
            raise RuntimeError(f"rollout worker failed: {out}")
        return out

    def _all(self, cmd, args_list):
        for c, args in zip(self.conns, args_list):
            c.send((cmd, args))
        return [self._check(c.recv()) for c in self.conns]

    def collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.collect`, the workers' processes in parallel."""
        return self._all("collect", [(params, steps, gamma, lam)] * len(self.conns))

    def rng_states(self):
        """:meth:`WorkerPool.rng_states`."""
        return self._all("get_rng_state", [()] * len(self.conns))

    def set_rng_states(self, states):
        """:meth:`WorkerPool.set_rng_states`."""
        self._all("set_rng_state", [(s,) for s in states])

    def thread_settings(self):
        """:meth:`WorkerPool.thread_settings`: one thread per numeric library (``WORKER_THREAD_ENV``)."""
        return self._all("thread_settings", [()] * len(self.conns))

    def close(self):
        """Ask every worker process to stop; one that has not after 5 s is terminated."""
        for c in self.conns:
            try:
                c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()


class RayPool:
    """Rollout workers as Ray actors (``address``: a cluster's address, or ``"local"`` to start one here)."""

    def __init__(self, spec: WorkerSpec, num_workers: int, seed: int, address: str):
        import ray

        if not ray.is_initialized():
            if address == "local":
                ray.init(num_cpus=max(num_workers, 1), include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        self.ray = ray
        actor = ray.remote(num_cpus=1, runtime_env={"env_vars": WORKER_THREAD_ENV})(RolloutWorker)
        self.workers = [actor.remote(spec, _seed(seed, i)) for i in range(num_workers)]

    def collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.collect`, the actors in parallel (``params`` sent to the object store once)."""
        ref = self.ray.put(params)
        return self.ray.get([w.collect.remote(ref, steps, gamma, lam) for w in self.workers])

    def rng_states(self):
        """:meth:`WorkerPool.rng_states`."""
        return self.ray.get([w.get_rng_state.remote() for w in self.workers])

    def set_rng_states(self, states):
        """:meth:`WorkerPool.set_rng_states`."""
        self.ray.get([w.set_rng_state.remote(s) for w, s in zip(self.workers, states)])

    def thread_settings(self):
        """:meth:`WorkerPool.thread_settings`: one thread per numeric library (``WORKER_THREAD_ENV``)."""
        return self.ray.get([w.thread_settings.remote() for w in self.workers])

    def close(self):
        """Kill the actors (a cluster started with ``"local"`` keeps running until the process ends)."""
        for w in self.workers:
            self.ray.kill(w)


def make_pool(spec: WorkerSpec, num_workers: int, seed: int, ray_address: str | None = None,
              inline: bool = False) -> WorkerPool:
    """The pool a run asks for: Ray actors with ``ray_address``; in-process workers with ``inline`` or one
    worker; else one local process per worker."""
    if ray_address:
        return RayPool(spec, num_workers, seed, ray_address)
    if inline or num_workers == 1:
        return InlinePool(spec, num_workers, seed)
    return ProcessPool(spec, num_workers, seed)
