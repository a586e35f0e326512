"""What a stream writes: JSON lines as it goes, and the whole result as an npz at the end.

JSON lines (one object per line, flushed per line so another program can follow the file as it grows)::

    {"type": "frame", "frame": k, "time": k / 30, "qpos": [nq], "value": V or null, "reset": bool,
     "latency_ms": arrival to estimate}
    {"type": "forecast", "frame": k, "forecaster": "rollforward", "qpos": [[nq] x horizon]}   # frames k+1...
    {"type": "summary", "frames": T, "received": ..., "dropped": ..., "resets": ..., ...}      # the last line

The lines file is a live stream, written in place (not atomically): if the source breaks off, what came
before stays. The npz (:func:`save_stream`) is written atomically at the end; it holds what
:func:`~egopose.infer.estimate.save_estimate` writes (so ``egopose view`` and every reader of
``egopose estimate``'s result read it) plus ``forecast_frames`` (F,), ``forecast_qpos`` (F, horizon, nq),
``forecaster``, ``lookahead``, ``dropped``.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np


def _num(x: float):
    return None if not math.isfinite(x) else round(float(x), 6)


def _vec(a: np.ndarray) -> list:
    return np.round(np.asarray(a, float), 6).tolist()


class JsonLines:
    """Write stream records to ``path`` (``"-"``: standard output)."""

    def __init__(self, path: str | Path):
        self.path = str(path)
        if self.path == "-":
            self.f = sys.stdout
        else:
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            self.f = open(self.path, "w")

    def write(self, record: dict) -> None:
        """One record, one line, flushed."""
        self.f.write(json.dumps(record, separators=(",", ":")) + "\n")
        self.f.flush()

    def frame(self, r) -> None:
        """A :class:`~egopose.stream.estimator.FrameResult`."""
        self.write({"type": "frame", "frame": r.frame, "time": round(r.frame / 30.0, 6), "qpos": _vec(r.qpos),
                    "value": _num(r.value), "reset": bool(r.reset), "latency_ms": _num(1e3 * r.latency)})

    def forecast(self, f) -> None:
        """A :class:`~egopose.stream.forecast.Forecast`."""
        self.write({"type": "forecast", "frame": f.frame, "forecaster": f.forecaster, "qpos": _vec(f.qpos),
                    "seconds": _num(f.seconds)})

    def close(self) -> None:
        """Close the file (not standard output)."""
        if self.f is not sys.stdout:
            self.f.close()


def save_stream(path: str | Path, model, results: list, forecasts: list, actions: list, mode: str, lookahead: int,
                dropped: int, source: str, start_xy=(0.0, 0.0), start_heading: float = 0.0) -> Path:
    """The whole stream as ``result.npz`` (see the module notes), written atomically."""
    from egopose.infer.estimate import Estimate, save_estimate
    from egopose.models.regressor import integrate_states

    z = np.array([r.z for r in results])
    est = Estimate(qpos=np.array([r.qpos for r in results]),
                   qpos_regressor=integrate_states(z, model.layout, start_xy=start_xy, start_heading=start_heading),
                   z_regressor=z, values=np.array([r.value for r in results]),
                   resets=[r.frame for r in results if r.reset], mode=mode,
                   actions=np.array(actions).reshape(-1, model.humanoid.num_hinges))
    nq = model.humanoid.nq
    extra = {"forecast_frames": np.array([f.frame for f in forecasts], np.int64),
             "forecast_qpos": (np.stack([f.qpos for f in forecasts]) if forecasts else np.zeros((0, 0, nq))),
             "forecaster": np.array(forecasts[0].forecaster if forecasts else ""),
             "lookahead": np.array(lookahead), "dropped": np.array(dropped)}
    return save_estimate(path, est, model.humanoid, source=source, extra=extra)
