"""The forecast worker as a separate process (``egopose stream --forecast-worker process``).

Same contract as :class:`~egopose.stream.forecast.ForecastWorker` (one slot, ``submit`` never blocks and counts
what it skips, ``poll`` collects), but the forecaster runs in a child process that loads the model itself, so
it shares no interpreter lock with estimation: the NumPy policy's small matrix products hold Python's GIL,
which a thread worker contends for. Requests and forecasts cross a pipe (a few KB each). The forecaster is
named (:data:`~egopose.stream.forecast.FORECASTERS`), because the child builds it.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path

from egopose.stream.forecast import Forecast, ForecastRequest


def _serve(conn, model_dir: str, name: str) -> None:
    """The child: load the model, build the forecaster, answer requests until ``None``."""
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(limits=1, user_api="blas")  # one core: its small matrix products gain nothing from more
    from egopose.infer.estimate import EstimationModel
    from egopose.stream.forecast import make_forecaster

    try:
        fc = make_forecaster(name, EstimationModel.load(model_dir))
        conn.send(("ready", None))
    except BaseException as e:  # reported by the parent's first call
        conn.send(("error", repr(e)))
        return
    while True:
        req = conn.recv()
        if req is None:
            return
        t0 = time.perf_counter()
        try:
            q = fc.forecast(req)
            conn.send(("ok", Forecast(req.frame, q, fc.name, time.perf_counter() - t0)))
        except BaseException as e:
            conn.send(("error", repr(e)))


class ProcessForecastWorker:
    """A named forecaster of the model in ``model_dir``, in a child process with one slot."""

    def __init__(self, model_dir: str | Path, name: str, timeout: float = 60.0):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, str(model_dir), name), name="egopose-forecast",
                                daemon=True)
        self.proc.start()
        child.close()
        self.name = name
        self.submitted = self.skipped = self.done = 0
        self.busy_seconds = 0.0
        self._busy = False
        if not self._conn.poll(timeout):
            self.close(wait=False)
            raise RuntimeError("the forecast process did not start")
        kind, msg = self._conn.recv()
        if kind != "ready":
            self.close(wait=False)
            raise RuntimeError(f"forecaster {name!r} failed to start: {msg}")

    def submit(self, request: ForecastRequest) -> bool:
        """Send a request; ``False`` (counted in ``skipped``) while the previous one runs."""
        self._collect(0.0)
        if self._busy:
            self.skipped += 1
            return False
        self._conn.send(request)
        self._busy = True
        self.submitted += 1
        return True

    def poll(self) -> list[Forecast]:
        """The forecast finished since the last call (zero or one)."""
        return self._collect(0.0)

    def close(self, wait: bool = True, timeout: float = 30.0) -> list[Forecast]:
        """Stop the process (after the running forecast, when ``wait``); returns what finished meanwhile."""
        out = self._collect(timeout) if wait and self._busy else self._collect(0.0)
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.terminate()
        self._conn.close()
        return out

    def _collect(self, timeout: float) -> list[Forecast]:
        if not self._busy or self._conn.closed or not self._conn.poll(timeout):
            return []
        kind, msg = self._conn.recv()
        self._busy = False
        if kind != "ok":
            raise RuntimeError(f"forecaster {self.name!r} failed: {msg}")
        self.done += 1
        self.busy_seconds += msg.seconds
        return [msg]
