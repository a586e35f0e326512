"""Side-by-side panel videos of humanoid poses: the one owner of the renderer, the cameras and the mp4 write
for :mod:`egopose.viz.estimate_video` and :mod:`egopose.viz.forecast_video`.

Each humanoid panel has its own free camera that follows its root at a fixed height and azimuth (an estimate
drifts in the world by design; the panels compare poses).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import cv2
import mujoco
import numpy as np

from egopose.io import atomic_path
from egopose.video.gl import OffscreenRenderer, write_mp4
from egopose.viz.mocap_show import draw_labels

#: (distance m, elevation °, azimuth °) of every humanoid panel's camera
CAMERA = (3.2, -12.0, 135.0)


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


def ego_panel(frame: np.ndarray, side: int, label: str) -> np.ndarray:
    """An egocentric frame (H, W, 3) uint8 resized to a (side, side) panel with ``label`` drawn on it."""
    e = cv2.resize(np.ascontiguousarray(frame), (side, side), interpolation=cv2.INTER_NEAREST)
    draw_labels(e, [label])
    return e


Pose = Callable[..., np.ndarray]
"""``pose(qpos, labels, alpha=1.0) -> panel``: renders one humanoid panel and draws its labels."""


def write_panel_video(humanoid, n_frames: int, row: Callable[[int, Pose], list[np.ndarray]], out_mp4: str | Path,
                      root_z: float, size: tuple[int, int] = (320, 240), fps: float = 30.0,
                      progress: bool = False) -> Path:
    """Write ``out_mp4`` (atomically) with ``n_frames`` frames, frame t = the panels ``row(t, pose)`` side by
    side; ``pose`` renders a humanoid panel of ``size`` with every camera at height ``root_z``."""
    from tqdm import tqdm

    w, h = size
    r = OffscreenRenderer(humanoid.model, w, h)
    try:
        r.camera.distance, r.camera.elevation, r.camera.azimuth = CAMERA
        d = mujoco.MjData(humanoid.model)

        def pose(qpos: np.ndarray, labels: list[str], alpha: float = 1.0) -> np.ndarray:
            img = render_pose(r, d, qpos, root_z, alpha)
            draw_labels(img, labels)
            return img

        frames = [np.concatenate(row(t, pose), axis=1)
                  for t in tqdm(range(n_frames), desc="render", unit="frame", disable=not progress)]
    finally:
        r.close()
    out = Path(out_mp4)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".mp4") as tmp:
        write_mp4(tmp, frames, fps)
    return out
