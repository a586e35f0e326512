"""Fig. 1-style video of a forecast: the past estimate solid, the forecast translucent, the truth beside it.

Frames 0 … a − 1 show the egocentric input and the estimated humanoid (opaque); frames a … a + h − 1 show
the forecast humanoid drawn translucent (every humanoid geom's alpha set to ``alpha`` in the MuJoCo scene),
while the egocentric panel holds the last frame the forecaster saw. With a ground truth, a third panel shows
it (solid) for every frame. Each humanoid panel follows its own root (:mod:`egopose.viz.panels`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from egopose.errors import InputError
from egopose.viz.panels import ego_panel, write_panel_video

#: alpha of the forecast humanoid's geoms
FORECAST_ALPHA = 0.35


def render_forecast_video(humanoid, past: np.ndarray, forecast: np.ndarray, out_mp4: str | Path,
                          truth: np.ndarray | None = None, ego: np.ndarray | None = None,
                          size: tuple[int, int] = (320, 240), fps: float = 30.0, alpha: float = FORECAST_ALPHA,
                          title: str = "", fell_at: int | None = None, progress: bool = False) -> Path:
    """Write ``out_mp4`` with a + h frames: [egocentric | estimate, then forecast | ground truth].

    past (a, nq): the estimate up to the forecast's start; forecast (h, nq); truth (≥ a + h, nq) or ``None``;
    ego (≥ a, H, W, 3) uint8 or ``None``. Written atomically."""
    past, forecast = np.asarray(past, float), np.asarray(forecast, float)
    if len(past) == 0 or len(forecast) == 0 or not (np.isfinite(past).all() and np.isfinite(forecast).all()):
        raise InputError(None, "nothing to render: the past estimate or the forecast is empty or not finite")
    a, h = len(past), len(forecast)
    z = float(np.median((truth if truth is not None else past)[:, 2]))

    def row(t, pose):
        panels = [] if ego is None else [ego_panel(ego[min(t, a - 1, len(ego) - 1)], size[1],
                                                   "egocentric input" if t < a else "no video (forecast)")]
        if t < a:
            panels.append(pose(past[t], ["estimate (past)", f"frame {t}"]))
        else:
            k = t - a
            fell = fell_at is not None and k >= fell_at
            panels.append(pose(forecast[k], [f"forecast {title}".strip(),
                                             f"+{(k + 1) / fps:.2f} s" + ("  FELL" if fell else "")], alpha))
        if truth is not None:
            panels.append(pose(truth[min(t, len(truth) - 1)], ["ground truth"]))
        return panels

    return write_panel_video(humanoid, a + h, row, out_mp4, z, size, fps, progress)
