"""Where rollout workers run: in this process, in local processes, or on a Ray cluster.

All pools share one interface (:class:`WorkerPool`): ``collect(params, steps_per_worker, gamma, lam) ->
list[batch]`` (or the same in two halves, ``start_collect(...)`` then ``finish_collect()``, so that the learner
can work while the workers collect), ``rng_states()``, ``set_rng_states(states)``, ``thread_settings()``,
``close()``. Worker ``i`` is seeded ``seed + 1000 i`` wherever it runs, so a run is the same on every pool.

Local worker processes die with the learner: each watches its parent and exits quietly when it is gone
(killed with SIGKILL, say: no orphans), leaves Ctrl-C to the learner (which closes the pool), and treats a
closed pipe as the end of the run (no tracebacks in the log). A worker's :class:`~egopose.errors.InputError`
(a bad dataset or guides file) reaches the learner as it is.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from contextlib import contextmanager
from typing import Protocol

from egopose.errors import InputError
from egopose.rl.rollout import WORKER_THREAD_ENV, Params, RolloutWorker, WorkerSpec

#: how often a worker process checks that its parent is alive (s)
PARENT_CHECK_S = 0.25


class WorkerPool(Protocol):
    """What the trainer asks of a pool of rollout workers (:class:`~egopose.rl.rollout.RolloutWorker`)."""

    def collect(self, params: Params, steps: int, gamma: float, lam: float) -> list[dict]:
        """Every worker runs fresh episodes with ``params`` for ``steps`` samples (rounded up to whole env
        steps) and computes GAE(γ = ``gamma``, λ = ``lam``); one batch per worker, in worker order
        (:meth:`RolloutWorker.collect`). The same as :meth:`start_collect` then :meth:`finish_collect`."""

    def start_collect(self, params: Params, steps: int, gamma: float, lam: float) -> None:
        """Start :meth:`collect` and return; its batches come from :meth:`finish_collect`, which must come
        before any other call but :meth:`close` (an in-process pool may do the work there)."""

    def finish_collect(self) -> list[dict]:
        """The batches of the collection :meth:`start_collect` started (waiting for them)."""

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
        self._started = None

    def collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.collect`, one worker after the other, BLAS limited to one thread."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return [w.collect(params, steps, gamma, lam) for w in self.workers]

    def start_collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.start_collect`: only remembers the arguments (this process has no one to work
        beside the learner); :meth:`finish_collect` collects."""
        self._started = (params, steps, gamma, lam)

    def finish_collect(self):
        """:meth:`WorkerPool.finish_collect`: :meth:`collect` with :meth:`start_collect`'s arguments."""
        args, self._started = self._started, None
        return self.collect(*args)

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


def _exit_with_parent(parent_pid: int) -> None:
    """Exit this process (quietly, at once) as soon as its parent ``parent_pid`` is gone."""
    def watch():
        while os.getppid() == parent_pid:
            time.sleep(PARENT_CHECK_S)
        os._exit(0)

    threading.Thread(target=watch, name="egopose-parent-watch", daemon=True).start()


def _reply(conn, fn):
    """Send ``("ok", fn())``, or the error it raised: an :class:`InputError` as it is, others as text."""
    try:
        conn.send(("ok", fn()))
    except InputError as e:
        conn.send(("input", e))
    except Exception as e:  # noqa: BLE001 - report the worker's errors to the parent
        conn.send(("error", repr(e)))


def _serve(conn, spec, seed, parent_pid):
    """A worker process: build a :class:`RolloutWorker`, then run the parent's commands until ``close``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the learner's: it closes the pool
    _exit_with_parent(parent_pid)
    worker = []
    try:
        _reply(conn, lambda: worker.append(RolloutWorker(spec, seed)))
        while worker:
            cmd, args = conn.recv()
            if cmd == "close":
                return
            _reply(conn, lambda: getattr(worker[0], cmd)(*args))
    except (EOFError, BrokenPipeError, ConnectionResetError):
        return  # the learner is gone: nobody reads this worker's output any more


class ProcessPool:
    """One local process per worker (``spawn``: no state shared with the learner's threads)."""

    def __init__(self, spec: WorkerSpec, num_workers: int, seed: int):
        ctx = mp.get_context("spawn")
        self.conns, self.procs = [], []
        with _environment(WORKER_THREAD_ENV):
            for i in range(num_workers):
                a, b = ctx.Pipe()
                p = ctx.Process(target=_serve, args=(b, spec, _seed(seed, i), os.getpid()), daemon=True)
                p.start()
                self.conns.append(a)
                self.procs.append(p)
        self._inflight = False
        try:
            for i in range(num_workers):
                self._receive(i)
        except BaseException:
            self.close()
            raise

    def _receive(self, i: int):
        """Worker ``i``'s answer; its :class:`InputError` is raised as it is, other failures as RuntimeError."""
        try:
            status, out = self.conns[i].recv()
        except (EOFError, ConnectionResetError):
            self.procs[i].join(timeout=1)
            raise RuntimeError(f"rollout worker {i} died (exit code {self.procs[i].exitcode})") from None
        if status == "input":
            raise out
        if status != "ok":
            raise RuntimeError(f"rollout worker failed: {out}")
        return out

    def _send(self, cmd, args_list):
        for c, args in zip(self.conns, args_list):
            c.send((cmd, args))

    def _all(self, cmd, args_list):
        """Send ``cmd`` to the first ``len(args_list)`` workers (each its arguments), then collect their answers."""
        self._send(cmd, args_list)
        return [self._receive(i) for i in range(min(len(args_list), len(self.conns)))]

    def collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.collect`, the workers' processes in parallel."""
        self.start_collect(params, steps, gamma, lam)
        return self.finish_collect()

    def start_collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.start_collect`: the command goes to every worker process."""
        self._send("collect", [(params, steps, gamma, lam)] * len(self.conns))
        self._inflight = True

    def finish_collect(self):
        """:meth:`WorkerPool.finish_collect`: the workers' batches, in worker order."""
        out = [self._receive(i) for i in range(len(self.conns))]
        self._inflight = False
        return out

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
        """Ask every worker process to stop; one that has not after 5 s is terminated (at once when a collection
        is in flight: nobody will read its batch)."""
        if self._inflight:
            for p in self.procs:
                p.terminate()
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
        self._refs = None

    def collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.collect`, the actors in parallel (``params`` sent to the object store once)."""
        self.start_collect(params, steps, gamma, lam)
        return self.finish_collect()

    def start_collect(self, params, steps, gamma, lam):
        """:meth:`WorkerPool.start_collect`: one remote call per actor."""
        ref = self.ray.put(params)
        self._refs = [w.collect.remote(ref, steps, gamma, lam) for w in self.workers]

    def finish_collect(self):
        """:meth:`WorkerPool.finish_collect`: the actors' batches, in worker order."""
        refs, self._refs = self._refs, None
        return self.ray.get(refs)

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
