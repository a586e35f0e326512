"""Ego-pose forecasting's shared contract (paper Sec. 3.2): what every forecaster takes and returns.

A forecaster sees the ψ features of the past ``f`` frames V_{−f:0} (the context, paper: f = 30) and a start
state (the ego-pose estimate at frame 0, or the ground truth during training), and predicts the next ``horizon``
frames (paper: 90 at 30 Hz = 3 s) with no further video. The control method (:mod:`egopose.models.forecaster`)
and the kinematic baselines ERD and acLSTM (:mod:`egopose.models.forecast_baselines`) all implement
:class:`PoseForecaster`, so ``egopose eval --task forecast``, ``egopose forecast`` and the streaming worker use
one code path for every method.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

#: The paper's forecasting protocol: 30 context frames, 90 forecast frames (3 s at 30 Hz), windows every 1 s.
CONTEXT_FRAMES = 30
HORIZON_FRAMES = 90
WINDOW_STRIDE = 30


@dataclass
class ForecastInput:
    """One forecasting query.

    ``psi_context`` (f, D): ψ_t of the past frames, oldest first; ``qpos0`` (nq,), ``qvel0`` (nv,): the state at
    the last context frame (world frame, the humanoid's MuJoCo layout); ``horizon``: frames to forecast;
    ``head_z_min``: the fall check's lowest head height (m; the control method's ``fell_at`` fires when the head is
    below it minus the trained margin; training uses the take's lowest head height), ``None``: the start state's."""

    psi_context: np.ndarray
    qpos0: np.ndarray
    qvel0: np.ndarray
    horizon: int = HORIZON_FRAMES
    head_z_min: float | None = None

    def __post_init__(self):
        if self.psi_context.ndim != 2 or len(self.psi_context) < 1:
            raise ValueError(f"psi_context must be (frames, D) with frames >= 1, got {self.psi_context.shape}")
        if self.qpos0.ndim != 1 or self.qvel0.ndim != 1:
            raise ValueError(f"qpos0 and qvel0 must be vectors, got {self.qpos0.shape} and {self.qvel0.shape}")
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {self.horizon!r}")


@dataclass
class ForecastOutput:
    """``qpos`` (horizon, nq): the forecast poses of frames 1 … horizon after the start state. ``fell_at``: for
    the control method, the first forecast frame (0-based) at which the simulated humanoid fell, ``None`` if
    it stayed up for the whole horizon (kinematic methods: always ``None``). ``force_bw`` (horizon,): the size of
    the external root force a residual-force policy applied at each frame, in body weights (``None``: none)."""

    qpos: np.ndarray
    fell_at: int | None = None
    force_bw: np.ndarray | None = None

    @property
    def stayed_up(self) -> bool:
        return self.fell_at is None


class PoseForecaster(Protocol):
    """Anything with a ``name`` and ``forecast(ForecastInput) -> ForecastOutput``."""

    name: str

    def forecast(self, inp: ForecastInput) -> ForecastOutput:
        """The next ``inp.horizon`` poses. Shape of ``.qpos``: (horizon, nq)."""
        ...
