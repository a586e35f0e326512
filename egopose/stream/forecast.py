"""Forecasts while streaming (paper Sec. 3.2/3.3): every 0.3 s a 3 s forecast on a separate worker.

The scheduling takes any :class:`Forecaster`. :class:`PolicyForecaster` (``"policy"``) is the paper's forecasting
policy π(a | ν, φ) (:mod:`egopose.models.forecaster`, default the shipped ``egopose/pretrained/forecaster``): its ψ
context is the last 30 ψ of the stream up to the forecast's start frame, its start state the current estimate.
Two **baselines** are provided too, named as such:

* :class:`PolicyRollForward` (``"rollforward"``): the *estimation* policy continues from the current simulated
  state under physics with its last visual context (ẑ_{t+1}, φ_{t+1} held fixed), no fail-safe;
* :class:`HoldPose` (``"hold"``): PD control holding the current joint angles under physics.

:class:`ForecastWorker` runs one forecaster on a thread with a single slot: a request that arrives while the
previous forecast is still running is skipped and counted, never queued, so estimation never waits for a
forecast and the backlog cannot grow. (MuJoCo's stepping releases Python's GIL, so the worker runs beside
estimation on a second core; benchmarks/bench_stream.py measures what it costs estimation.)
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from egopose.infer.stepper import EstimationStepper
from egopose.sim.features import state_vector


@dataclass
class ForecastRequest:
    """The estimate at ``frame``: qpos (nq,), qvel (nv,), F's output for the next frame ẑ (S,), φ (C,);
    ``psi_context`` (f, D): ψ of the last f ≤ 30 frames up to ``frame`` (the forecasting policy's context)."""

    frame: int
    qpos: np.ndarray
    qvel: np.ndarray
    z_next: np.ndarray
    phi_next: np.ndarray
    horizon: int = 90
    psi_context: np.ndarray | None = None


@dataclass
class Forecast:
    """qpos (horizon, nq) of frames ``frame + 1 …``; ``seconds``: how long the forecaster took."""

    frame: int
    qpos: np.ndarray
    forecaster: str
    seconds: float = 0.0


class Forecaster(Protocol):
    """Anything with a ``name`` and ``forecast(request) -> qpos (horizon, nq)``."""

    name: str

    def forecast(self, request: ForecastRequest) -> np.ndarray:
        """The forecast poses of frames ``request.frame + 1 … + horizon``. Shape: (horizon, nq)"""
        ...


class PolicyRollForward:
    """Baseline: the estimation policy keeps acting from the current state with its last visual context."""

    name = "rollforward"

    def __init__(self, model):
        self.stepper = EstimationStepper(model, mode="none")

    def forecast(self, request: ForecastRequest) -> np.ndarray:
        """(horizon, nq) — see the class."""
        st = self.stepper
        st.start_state(request.qpos, request.qvel)
        out = np.empty((request.horizon, request.qpos.size))
        for j in range(request.horizon):
            st.advance(request.z_next, request.phi_next)
            out[j] = st.qpos
        return out


class HoldPose:
    """Baseline: PD targets fixed at the current joint angles, under physics."""

    name = "hold"

    def __init__(self, model):
        self.stepper = EstimationStepper(model, mode="none", action_scale=0.0)

    def forecast(self, request: ForecastRequest) -> np.ndarray:
        """(horizon, nq) — see the class."""
        st = self.stepper
        st.start_state(request.qpos, request.qvel)
        target = state_vector(request.qpos, request.qvel)  # its joint angles are the PD targets
        out = np.empty((request.horizon, request.qpos.size))
        for j in range(request.horizon):
            st.advance(target, request.phi_next)
            out[j] = st.qpos
        return out


class PolicyForecaster:
    """The paper's forecasting policy (:class:`~egopose.models.forecaster.ControlForecaster`) on a stream's
    requests. ``forecaster_dir``: a forecasting model folder (default: the shipped one). ``encoder``: the flow
    encoder whose ψ its requests must carry (:func:`egopose.infer.forecasters.psi_encoder`: the forecaster's own,
    or the estimation model's after a weights check); when it is not the estimator's, the stream computes a
    second ψ per frame from the same optical flow (:func:`egopose.stream.estimator.forecaster_cnn`)."""

    name = "policy"

    def __init__(self, model, forecaster_dir=None):
        from egopose.infer.forecasters import psi_encoder
        from egopose.models.forecaster import load_forecaster
        from egopose.pretrained import pretrained_dir

        folder = pretrained_dir("forecaster") if forecaster_dir is None else forecaster_dir
        self.forecaster = load_forecaster(folder)
        self.encoder = psi_encoder(self.forecaster, model)

    def forecast(self, request: ForecastRequest) -> np.ndarray:
        """(horizon, nq) — the policy's mean action under physics from the request's state."""
        from egopose.infer.forecast import ForecastInput

        if request.psi_context is None:
            raise ValueError("the policy forecaster needs the request's psi_context")
        return self.forecaster.forecast(ForecastInput(np.asarray(request.psi_context), request.qpos, request.qvel,
                                                      request.horizon)).qpos


FORECASTERS = {"rollforward": PolicyRollForward, "hold": HoldPose, "policy": PolicyForecaster}


def make_forecaster(name: str, model) -> Forecaster:
    """One of :data:`FORECASTERS` by name, for ``model``."""
    if name not in FORECASTERS:
        raise ValueError(f"forecaster must be one of {', '.join(FORECASTERS)}, not {name!r}")
    return FORECASTERS[name](model)


@dataclass
class ForecastWorker:
    """A forecaster on its own thread with one slot. :meth:`submit` never blocks; :meth:`poll` collects."""

    forecaster: Forecaster
    submitted: int = 0
    skipped: int = 0
    done: int = 0
    busy_seconds: float = 0.0
    _pending: ForecastRequest | None = None
    _results: list = field(default_factory=list)
    _error: BaseException | None = None

    def __post_init__(self):
        self._cv = threading.Condition()
        self._stop = False
        self._busy = False
        self._thread = threading.Thread(target=self._run, name="egopose-forecast", daemon=True)
        self._thread.start()

    def submit(self, request: ForecastRequest) -> bool:
        """Hand a request to the worker; ``False`` (and counted in ``skipped``) when it is still busy."""
        with self._cv:
            self._raise()
            if self._busy or self._pending is not None:
                self.skipped += 1
                return False
            self._pending = request
            self.submitted += 1
            self._cv.notify()
            return True

    def poll(self) -> list[Forecast]:
        """The forecasts finished since the last call."""
        with self._cv:
            self._raise()
            out, self._results = self._results, []
            return out

    def close(self, wait: bool = True, timeout: float = 30.0) -> list[Forecast]:
        """Stop the worker (after the running forecast, when ``wait``); returns what finished meanwhile."""
        with self._cv:
            if wait:
                self._cv.wait_for(lambda: not self._busy and self._pending is None, timeout)
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout)
        return self.poll()

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError(f"forecaster {self.forecaster.name!r} failed: {err}") from err

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._stop or self._pending is not None)
                if self._stop:
                    return
                req, self._pending, self._busy = self._pending, None, True
            t0 = time.perf_counter()
            try:
                qpos = self.forecaster.forecast(req)
                res = Forecast(req.frame, qpos, self.forecaster.name, time.perf_counter() - t0)
            except BaseException as e:  # reported to the streaming thread at its next submit/poll
                res = None
                err = e
            with self._cv:
                self._busy = False
                self.busy_seconds += time.perf_counter() - t0
                if res is None:
                    self._error = err
                else:
                    self._results.append(res)
                    self.done += 1
                self._cv.notify_all()
