"""Fig. 1-style video of a forecast: the past estimate solid, the forecast translucent, the truth beside it.

Frames 0 … a − 1 show the egocentric input and the estimated humanoid (opaque); frames a … a + h − 1 show
the forecast humanoid drawn translucent (every humanoid geom's alpha set to ``alpha`` in the MuJoCo scene),
while the egocentric panel holds the last frame the forecaster saw. With a ground truth, a third panel shows
it (solid) for every frame. Each humanoid panel follows its own root (as in :mod:`egopose.viz.estimate_video`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.io import atomic_path
from egopose.video.gl import OffscreenRenderer, write_mp4
from egopose.viz.mocap_show import draw_labels

#: alpha of the forecast humanoid's geoms
FORECAST_ALPHA = 0.35


def render_pose(r: OffscreenRenderer, d: mujoco.MjData, qpos: np.ndarray, root_z: float,
                alpha: float = 1.0) -> np.ndarray:
    """One humanoid pose (nq,) rendered with the camera on its root; the humanoid's geoms (not the floor) get
    alpha ``alpha``. -> (height, width, 3) uint8"""
    d.qpos[:] = qpos
    mujoco.mj_kinematics(r.model, d)
    r.camera.lookat[:] = [qpos[0], qpos[1], root_z]
    r.update_scene(d)
    if alpha < 1.0:
        for i in range(r.scene.ngeom):
            g = r.scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and r.model.geom_bodyid[g.objid] != 0:
                g.rgba[3] = alpha
    return r.render()


def render_forecast_video(humanoid, past: np.ndarray, forecast: np.ndarray, out_mp4: str | Path,
                          truth: np.ndarray | None = None, ego: np.ndarray | None = None,
                          size: tuple[int, int] = (320, 240), fps: float = 30.0, alpha: float = FORECAST_ALPHA,
                          title: str = "", fell_at: int | None = None, progress: bool = False) -> Path:
    """Write ``out_mp4`` with a + h frames: [egocentric | estimate, then forecast | ground truth].

    past (a, nq): the estimate up to the forecast's start; forecast (h, nq); truth (≥ a + h, nq) or ``None``;
    ego (≥ a, H, W, 3) uint8 or ``None``. Written atomically."""
    from tqdm import tqdm

    past, forecast = np.asarray(past, float), np.asarray(forecast, float)
    if len(past) == 0 or len(forecast) == 0 or not (np.isfinite(past).all() and np.isfinite(forecast).all()):
        raise InputError(None, "nothing to render: the past estimate or the forecast is empty or not finite")
    a, h = len(past), len(forecast)
    w, hh = size
    r = OffscreenRenderer(humanoid.model, w, hh)
    try:
        r.camera.distance, r.camera.elevation, r.camera.azimuth = 3.2, -12.0, 135.0
        d = mujoco.MjData(humanoid.model)
        z = float(np.median((truth if truth is not None else past)[:, 2]))
        frames = []
        for t in tqdm(range(a + h), desc="render", unit="frame", disable=not progress):
            row = []
            if ego is not None:
                e = cv2.resize(np.ascontiguousarray(ego[min(t, a - 1, len(ego) - 1)]), (hh, hh),
                               interpolation=cv2.INTER_NEAREST)
                draw_labels(e, ["egocentric input" if t < a else "no video (forecast)"])
                row.append(e)
            if t < a:
                img = render_pose(r, d, past[t], z)
                draw_labels(img, ["estimate (past)", f"frame {t}"])
            else:
                k = t - a
                img = render_pose(r, d, forecast[k], z, alpha)
                fell = fell_at is not None and k >= fell_at
                draw_labels(img, [f"forecast {title}".strip(), f"+{(k + 1) / fps:.2f} s" + ("  FELL" if fell else "")])
            row.append(img)
            if truth is not None:
                gt = render_pose(r, d, truth[min(t, len(truth) - 1)], z)
                draw_labels(gt, ["ground truth"])
                row.append(gt)
            frames.append(np.concatenate(row, axis=1))
    finally:
        r.close()
    out = Path(out_mp4)
    with atomic_path(out, suffix=".mp4") as tmp:
        write_mp4(tmp, frames, fps)
    return out
