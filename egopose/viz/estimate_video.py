"""Video of an estimate: the egocentric input, the estimated humanoid and the ground truth side by side.

Each humanoid panel has its own free camera that follows its root at a fixed height and azimuth (the
estimate drifts in the world by design; the panels compare poses). The estimate is drawn solid; frames
where the fail-safe reset the humanoid are marked in its label.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.io import atomic_path
from egopose.video.gl import OffscreenRenderer, write_mp4
from egopose.viz.mocap_show import draw_labels


def _panel(r: OffscreenRenderer, d: mujoco.MjData, qpos: np.ndarray, root_z: float) -> np.ndarray:
    d.qpos[:] = qpos
    mujoco.mj_kinematics(r.model, d)
    r.camera.lookat[:] = [qpos[0], qpos[1], root_z]
    r.update_scene(d)
    return r.render()


def render_estimate_video(humanoid, qpos_est: np.ndarray, qpos_gt: np.ndarray | None, ego: np.ndarray | None,
                          out_mp4: str | Path, size: tuple[int, int] = (320, 240), fps: float = 30.0,
                          resets: Sequence[int] = (), title: str = "", progress: bool = False) -> Path:
    """Write ``out_mp4``: [egocentric frame | estimate | ground truth] per frame (panels that are ``None`` are
    left out). qpos_*: (T, nq); ego: (T, h, w, 3) uint8. ``progress``: a bar over the frames."""
    from tqdm import tqdm

    qpos_est = np.asarray(qpos_est, float)
    T = len(qpos_est)
    if T == 0 or not np.isfinite(qpos_est).all():
        raise InputError(None, "nothing to render: the estimate is empty or not finite")
    w, h = size
    m = humanoid.model
    r = OffscreenRenderer(m, w, h)
    try:
        r.camera.distance, r.camera.elevation, r.camera.azimuth = 3.2, -12.0, 135.0
        d = mujoco.MjData(m)
        z = float(np.median(qpos_est[:, 2])) if qpos_gt is None else float(np.median(qpos_gt[:, 2]))
        reset_set = set(int(i) for i in resets)
        frames = []
        for t in tqdm(range(T), desc="render", unit="frame", disable=not progress):
            row = []
            if ego is not None:
                e = cv2.resize(np.ascontiguousarray(ego[min(t, len(ego) - 1)]), (h, h), interpolation=cv2.INTER_NEAREST)
                draw_labels(e, ["egocentric input"])
                row.append(e)
            est = _panel(r, d, qpos_est[t], z)
            draw_labels(est, [f"estimate {title}".strip(), f"frame {t}" + ("  RESET" if t in reset_set else "")])
            row.append(est)
            if qpos_gt is not None:
                gt = _panel(r, d, qpos_gt[min(t, len(qpos_gt) - 1)], z)
                draw_labels(gt, ["ground truth"])
                row.append(gt)
            frames.append(np.concatenate(row, axis=1))
    finally:
        r.close()
    out = Path(out_mp4)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".mp4") as tmp:
        write_mp4(tmp, frames, fps)
    return out
