"""The forecasting methods behind the contract of :mod:`egopose.infer.forecast`, found and loaded by name.

* ``ours``: the forecasting policy (:func:`egopose.models.forecaster.load_forecaster`, shipped in
  ``egopose/pretrained/forecaster/`` once trained — loaded only when that module and folder exist);
* ``erd``, ``acLSTM``: the kinematic baselines (:mod:`egopose.models.forecast_baselines`), shipped in
  ``egopose/pretrained/forecast_baselines/{erd,aclstm}/``.

Also the start state of a forecast: :func:`estimate_past` runs the estimator over past frames (the paper's
"ego-pose estimation on V_{−f:0}") and gives its last frame's qpos and a finite-difference qvel.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.infer.forecast import ForecastInput, ForecastOutput

#: the method names as tables print them, in table order; ``hold`` is the zero-velocity reference (no model)
METHODS = ("ours", "erd", "aclstm", "hold")
LABELS = {"ours": "Ours", "erd": "ERD", "aclstm": "acLSTM", "hold": "Hold start pose"}


class BaselinePoseForecaster:
    """ERD or acLSTM (a :class:`~egopose.models.forecast_baselines.BaselineForecaster`) as a PoseForecaster."""

    kinematic = True  # no physics: it cannot fall

    def __init__(self, model):
        from egopose.features.cnn import recorded_encoder
        from egopose.models.forecast_baselines import CONFIG_FILE

        self.model, self.name = model, model.name
        self.encoder_sha256 = model.meta.get("encoder_sha256")
        self.encoder = (None if model.path is None else
                        recorded_encoder(model.path, model.meta.get("encoder"), self.encoder_sha256,
                                         Path(model.path) / CONFIG_FILE))

    def forecast(self, inp: ForecastInput) -> ForecastOutput:
        """(horizon, nq) poses; ``fell_at`` ``None`` (no physics)."""
        return ForecastOutput(self.model.predict(inp.psi_context, inp.qpos0, inp.qvel0, inp.horizon), None)


class HoldStartPose:
    """The zero-velocity reference of motion forecasting: every forecast frame is the start pose (no model,
    kinematic). Not in the paper; tables show it so that a learned forecaster can be judged against it."""

    name = "hold"
    kinematic = True
    encoder = encoder_sha256 = None  # reads no ψ

    def forecast(self, inp: ForecastInput) -> ForecastOutput:
        """(horizon, nq): qpos0 repeated."""
        return ForecastOutput(np.repeat(np.asarray(inp.qpos0, float)[None], inp.horizon, 0), None)


def default_method_dir(method: str) -> Path:
    """Where the shipped model of ``method`` lives (it may not exist yet for ``ours``)."""
    from egopose.pretrained import pretrained_dir

    if method == "ours":
        return pretrained_dir("estimator").parent / "forecaster"
    if method in ("erd", "aclstm", "hold"):
        return pretrained_dir("forecast_baselines") / method
    raise InputError(None, f"unknown forecasting method {method!r}; choose from: {', '.join(METHODS)}")


def load_method(method: str, folder: str | Path | None = None):
    """The forecaster of ``method`` from ``folder`` (default: the shipped one). InputError when it is missing,
    damaged, or (``ours``) when this egopose has no forecasting policy code."""
    if method == "hold":
        return HoldStartPose()
    d = Path(folder) if folder is not None else default_method_dir(method)
    if method == "ours":
        try:
            from egopose.models.forecaster import load_forecaster
        except ImportError:
            raise InputError(d, "the forecasting policy ('ours') is not part of this egopose (no "
                             "egopose.models.forecaster); use --method erd or aclstm") from None
        if not d.is_dir():
            raise InputError(d, "missing: no forecasting policy here (train one with 'egopose train forecaster')")
        return load_forecaster(d)
    from egopose.models.forecast_baselines import load_baseline

    default_method_dir(method)  # checks the name
    if not d.is_dir():
        raise InputError(d, f"missing: no {method} model here (train one with 'egopose train forecast-baseline "
                         f"--method {method} --out DIR')")
    return BaselinePoseForecaster(load_baseline(d))


def available_methods() -> list[str]:
    """The methods whose shipped model exists (and, for ``ours``, whose code is installed), in table order, and
    ``hold`` (always)."""
    out = []
    for m in METHODS:
        if m == "hold":
            out.append(m)
            continue
        if not default_method_dir(m).is_dir():
            continue
        if m == "ours":
            try:
                import egopose.models.forecaster  # noqa: F401
            except ImportError:
                continue
        out.append(m)
    return out


def psi_encoder(forecaster, est_model):
    """The flow encoder whose ψ ``forecaster`` reads: its own (``forecaster.encoder``, from its model folder), or,
    for a forecaster that names none that can be found (``hold``; models trained before forecasters carried
    their encoder), the estimation model's — after checking it against the weights' sha256 the forecaster
    recorded (:class:`InputError` when they differ: a forecaster must not read another encoder's ψ)."""
    own = getattr(forecaster, "encoder", None)
    if own is not None:
        return own
    want = getattr(forecaster, "encoder_sha256", None)
    have = getattr(est_model.encoder, "weights_sha256", None)
    if want and have and want != have:
        where = getattr(getattr(forecaster, "model", None), "path", None) or getattr(forecaster, "path", None)
        raise InputError(where, f"the {forecaster.name} forecaster was trained on ψ of encoder {want[:12]}, which "
                         f"its folder does not hold; the estimation model's encoder is {have[:12]}")
    return est_model.encoder


def finite_difference_qvel(model, qpos_prev: np.ndarray, qpos: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """qvel (nv,) that moves ``qpos_prev`` to ``qpos`` (nq,) in 1/fps s (MuJoCo's tangent space)."""
    v = np.zeros(model.nv)
    mujoco.mj_differentiatePos(model, v, 1.0 / fps, np.asarray(qpos_prev, float), np.asarray(qpos, float))
    return v


#: frames the start velocity is measured over (the estimate's last K frames, 0.1 s). Chosen on people no protocol
#: scores (the test parts of paper-scale CMU people 2, 9, 12, 13, 14; 20 windows; docs/forecasting.md): the
#: hinge-velocity RMS error of the estimate's start state is 0.774 rad/s from the last 2 frames (K = 1) and 0.723
#: over the last 4 (K = 3) with the shipped estimator (the wave-1 estimator: 0.727, 0.692)
START_VELOCITY_FRAMES = 3


def estimate_past(est_model, psi: np.ndarray, start_xy=(0.0, 0.0), start_heading: float = 0.0,
                  fps: float = 30.0, velocity_frames: int = START_VELOCITY_FRAMES):
    """Estimate frames with ψ (f, D) (f ≥ 2) with the estimator (value fail-safe), the humanoid starting at
    ``start_xy``/``start_heading``. Returns (Estimate, qpos0 (nq,), qvel0 (nv,)): the estimate and its last
    frame's state, the velocity the mean over its last ``velocity_frames`` frames (fewer when f is shorter), by
    finite differences of the frames ``velocity_frames`` apart."""
    from egopose.infer.estimate import simulate_estimate

    if len(psi) < 2:
        raise ValueError(f"need at least 2 frames to estimate a start state, got {len(psi)}")
    if velocity_frames < 1:
        raise ValueError(f"velocity_frames must be at least 1, not {velocity_frames}")
    z_hat, phi = est_model.regressor.predict(np.asarray(psi, np.float32))
    est = simulate_estimate(est_model, z_hat, phi, "value", start_xy=start_xy, start_heading=start_heading)
    q = est.qpos
    k = min(int(velocity_frames), len(q) - 1)
    return est, q[-1].copy(), finite_difference_qvel(est_model.humanoid.model, q[-1 - k], q[-1], fps / k)
