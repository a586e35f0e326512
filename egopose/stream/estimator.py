"""Streaming estimation: one frame in, the estimate of an earlier frame out (paper Sec. 3.3, real time).

Per incoming frame t: optical flow from frame t − 1 (DIS, :class:`~egopose.features.flow.FlowEstimator`) →
ψ_t (the model's flow CNN, one frame) → :class:`~egopose.stream.context.LookaheadContext`, which completes F's
output (ẑ_k, φ_k) for k = t − L → :class:`~egopose.infer.stepper.EstimationStepper`: the value and the
fail-safe of frame k − 1 (its observation holds ẑ_k, φ_k), then the policy's step under physics to frame k.
So frame k's estimate is out once frame k + 1 + L has arrived: a latency of L + 1 frames plus the processing
(the value of s_k needs F's output for frame k + 1). The order of operations is offline estimation's exactly:
fed the same ẑ, φ, :class:`StreamEstimator` and :func:`~egopose.infer.estimate.simulate_estimate` give the
same numbers (tests/test_stream.py), so the streaming modes differ from offline only by the look-ahead.

Every ``forecast_every`` frames (9 = 0.3 s) the estimated state is handed to a
:class:`~egopose.stream.forecast.ForecastWorker`, which never makes estimation wait.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from egopose.features.flow import FlowEstimator, normalise
from egopose.infer.forecast import CONTEXT_FRAMES
from egopose.infer.stepper import EstimationStepper
from egopose.stream.context import LookaheadContext
from egopose.stream.forecast import Forecast, ForecastRequest, ForecastWorker

STAGES = ("decode", "flow", "cnn", "context", "policy", "forecast")


@dataclass
class FrameResult:
    """The estimate of one frame: qpos (nq,), V(s) (NaN at frame 0 or a blown-up state), whether the
    fail-safe reset it, F's ẑ (S,), and when the frame arrived and its estimate came out (perf_counter s)."""

    frame: int
    qpos: np.ndarray
    value: float
    reset: bool
    z: np.ndarray
    arrived: float = float("nan")
    emitted: float = float("nan")

    @property
    def latency(self) -> float:
        """Seconds from the frame's arrival to its estimate."""
        return self.emitted - self.arrived


@dataclass
class StageTimes:
    """Seconds spent per stage (:data:`STAGES`) and frames counted."""

    seconds: dict = field(default_factory=lambda: {s: 0.0 for s in STAGES})
    frames: int = 0

    def ms_per_frame(self) -> dict[str, float]:
        """Milliseconds per frame of every stage."""
        return {s: 1e3 * v / max(self.frames, 1) for s, v in self.seconds.items()}


class TorchCNN:
    """ψ of one flow field with the model's PyTorch encoder: (H, W, 2) normalised -> (F,) float32."""

    name = "torch"

    def __init__(self, encoder):
        import torch

        self.net, self.torch = encoder.eval(), torch

    def __call__(self, flow: np.ndarray) -> np.ndarray:
        from egopose.features.cnn import flow_to_tensor

        with self.torch.no_grad():
            return self.net(flow_to_tensor(flow[None]))[0].numpy()


class StreamEstimator:
    """The streaming estimate of one video. :meth:`push` each frame (or :meth:`push_psi` each ψ), then
    :meth:`finish`; both return the :class:`FrameResult` of every frame that became ready, in order.

    ``forecaster``: a :class:`~egopose.stream.forecast.Forecaster` run every ``forecast_every`` frames for
    ``horizon`` frames on a worker thread (``None``: no forecasts); :meth:`forecasts` collects them. ``cnn``:
    the ψ backend (default :class:`TorchCNN`; :class:`~egopose.stream.onnx.OnnxCNN` is the alternative);
    ``policy``: the policy's implementation (default the model's NumPy one; :func:`backends` picks both).
    ``worker``: a ready forecast worker instead (e.g. :class:`~egopose.stream.worker.ProcessForecastWorker`).
    ``forecast_cnn``: the ψ backend of the forecaster's context when it reads another encoder's ψ than the
    estimator (default: :func:`forecaster_cnn` of ``forecaster``; give it with ``worker``)."""

    def __init__(self, model, lookahead: int = 10, mode: str = "value", kappa: float = 0.6, forecaster=None,
                 forecast_every: int = 9, horizon: int = 90, cnn=None, policy=None, start_xy=(0.0, 0.0),
                 start_heading: float = 0.0, worker=None, forecast_cnn=None):
        self.model = model
        self.flow = FlowEstimator(model.encoder.flow)
        self.cnn = cnn or TorchCNN(model.encoder.encoder)
        self.forecast_cnn = (forecast_cnn if forecast_cnn is not None or forecaster is None
                             else forecaster_cnn(forecaster, model))
        self.context = LookaheadContext(model.regressor, lookahead)
        self.stepper = EstimationStepper(model, mode, kappa, policy=policy)
        self.worker = worker if worker is not None else None if forecaster is None else ForecastWorker(forecaster)
        self.forecast_every, self.horizon = int(forecast_every), int(horizon)
        self.start_xy, self.start_heading = start_xy, start_heading
        self.times = StageTimes()
        self.actions: list[np.ndarray] = []
        self._arrived: dict[int, float] = {}
        self._last = None   # (k, ẑ_k, φ_k) of the newest context
        self._psi: deque = deque(maxlen=CONTEXT_FRAMES + lookahead + 2)  # (frame, forecasting ψ) of the newest frames
        self._pushed = 0
        self._done = False

    @property
    def lookahead(self) -> int:
        """L: frames after t that φ_t's backward direction reads."""
        return self.context.lookahead

    def push(self, frame: np.ndarray, arrived: float | None = None) -> list[FrameResult]:
        """The next RGB frame (H, W, 3) uint8 -> the frames whose estimate became ready."""
        tic = time.perf_counter()
        flow = normalise(self.flow.step(frame), self.flow.cfg)
        t1 = time.perf_counter()
        psi = self.cnn(flow)
        psi_forecast = None if self.forecast_cnn is None else self.forecast_cnn(flow)
        t2 = time.perf_counter()
        self.times.seconds["flow"] += t1 - tic
        self.times.seconds["cnn"] += t2 - t1
        return self.push_psi(psi, tic if arrived is None else arrived, psi_forecast)

    def push_psi(self, psi: np.ndarray, arrived: float | None = None,
                 psi_forecast: np.ndarray | None = None) -> list[FrameResult]:
        """ψ (F,) of the next frame (precomputed) -> the frames whose estimate became ready. ``psi_forecast``: the
        frame's ψ of the forecaster's encoder (needed exactly when the stream has a ``forecast_cnn``)."""
        if self._done:
            raise RuntimeError("the stream has finished")
        if (psi_forecast is None) != (self.forecast_cnn is None):
            raise ValueError("psi_forecast is the ψ of the forecaster's own encoder: give it when, and only when, "
                             "the stream has a forecast_cnn")
        self._arrived[self._pushed] = time.perf_counter() if arrived is None else arrived
        self._psi.append((self._pushed, np.asarray(psi if psi_forecast is None else psi_forecast)))
        self._pushed += 1
        self.times.frames += 1
        t0 = time.perf_counter()
        ready = self.context.push(psi)
        self.times.seconds["context"] += time.perf_counter() - t0
        return [r for k, z, phi in ready for r in self._on_context(k, z, phi)]

    def finish(self) -> list[FrameResult]:
        """End of the stream: the remaining frames (with the look-ahead there is), the last one included."""
        if self._done:
            return []
        self._done = True
        t0 = time.perf_counter()
        ready = self.context.flush()
        self.times.seconds["context"] += time.perf_counter() - t0
        out = [r for k, z, phi in ready for r in self._on_context(k, z, phi)]
        if self._last is not None and self._last[0] >= 1:
            k, z, phi = self._last
            t0 = time.perf_counter()
            value, reset = self.stepper.check(z, z, phi)
            self.times.seconds["policy"] += time.perf_counter() - t0
            out.append(self._result(k, value, reset, z))
        return out

    def forecasts(self, wait: bool = False) -> list[Forecast]:
        """Forecasts finished since the last call (``wait``: stop the worker after the running one)."""
        if self.worker is None:
            return []
        return self.worker.close(wait=True) if wait else self.worker.poll()

    # ---- per context -----------------------------------------------------------------------------------------
    def _on_context(self, k: int, z: np.ndarray, phi: np.ndarray) -> list[FrameResult]:
        t0 = time.perf_counter()
        out = []
        if k == 0:
            self.stepper.start(z, phi, self.start_xy, self.start_heading)
            out.append(self._result(0, float("nan"), False, z))
        else:
            pk, pz, _ = self._last
            if pk >= 1:
                value, reset = self.stepper.check(pz, z, phi)
                out.append(self._result(pk, value, reset, pz))
            self._maybe_forecast(pk, z, phi)
            self.actions.append(self.stepper.advance(z, phi))
        self._last = (k, z, phi)
        self.times.seconds["policy"] += time.perf_counter() - t0
        return out

    def _maybe_forecast(self, k: int, z_next: np.ndarray, phi_next: np.ndarray) -> None:
        if self.worker is None or k == 0 or k % self.forecast_every:
            return
        t0 = time.perf_counter()
        ctx = [p for f, p in self._psi if f <= k][-CONTEXT_FRAMES:]
        self.worker.submit(ForecastRequest(k, self.stepper.qpos, self.stepper.qvel, np.asarray(z_next).copy(),
                                           np.asarray(phi_next).copy(), self.horizon,
                                           np.array(ctx, dtype=np.float32) if ctx else None))
        self.times.seconds["forecast"] += time.perf_counter() - t0

    def _result(self, k: int, value: float, reset: bool, z: np.ndarray) -> FrameResult:
        return FrameResult(k, self.stepper.qpos, value, reset, np.asarray(z), self._arrived.pop(k, float("nan")),
                           time.perf_counter())


def forecaster_cnn(forecaster, model):
    """The second ψ backend a stream needs for ``forecaster`` (a PyTorch CNN on the same optical flow), or
    ``None`` when the forecaster reads no ψ or the estimation model's. A forecaster whose encoder wants another
    optical flow than the estimator's is an :class:`InputError` (one flow per frame is the stream's budget)."""
    enc = getattr(forecaster, "encoder", None)
    if enc is None or enc.weights_sha256 == getattr(model.encoder, "weights_sha256", None):
        return None
    if enc.flow != model.encoder.flow:
        from egopose.errors import InputError

        raise InputError(None, f"the forecaster's encoder {enc.weights_sha256[:12]} reads another optical flow "
                         f"({enc.flow}) than the estimator's ({model.encoder.flow}); streaming computes one flow")
    return TorchCNN(enc.encoder)


def backends(model, backend: str = "auto") -> tuple[object, object | None]:
    """(ψ backend, policy override) for ``backend``: ``"torch"`` — PyTorch CNN, NumPy policy (the reference);
    ``"onnx"`` — both in ONNX Runtime; ``"auto"`` — the ONNX Runtime CNN when it is installed (measured faster
    one frame at a time, docs/stream.md) and the NumPy policy."""
    from egopose.stream import onnx

    if backend not in onnx.BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(onnx.BACKENDS)}, not {backend!r}")
    if backend == "torch" or (backend == "auto" and not onnx.available()):
        return TorchCNN(model.encoder.encoder), None
    if not onnx.available():
        from egopose.errors import InputError

        raise InputError(None, "--backend onnx needs onnx and onnxruntime: pip install 'egopose[stream]'")
    cnn = onnx.OnnxCNN(model.encoder)
    return cnn, (onnx.OnnxPolicy(model.policy) if backend == "onnx" else None)


def stream_context(regressor, psi: np.ndarray, lookahead: int) -> tuple[np.ndarray, np.ndarray]:
    """F's output over a whole ψ sequence (T, F) as streaming computes it: (ẑ (T, S), φ (T, C)) with the given
    look-ahead (what :class:`StreamEstimator` feeds its stepper; the evaluation's streaming rows use it)."""
    ctx = LookaheadContext(regressor, lookahead)
    out = [o for p in psi for o in ctx.push(p)] + ctx.flush()
    return np.array([o[1] for o in out]), np.array([o[2] for o in out], np.float32)
