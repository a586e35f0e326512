"""Video of an estimate: the egocentric input, the estimated humanoid and the ground truth side by side.

Each humanoid panel has its own free camera that follows its root at a fixed height and azimuth (the
estimate drifts in the world by design; the panels compare poses). The estimate is drawn solid; frames
where the fail-safe reset the humanoid are marked in its label.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from egopose.errors import InputError
from egopose.viz.panels import ego_panel, write_panel_video


def render_estimate_video(humanoid, qpos_est: np.ndarray, qpos_gt: np.ndarray | None, ego: np.ndarray | None,
                          out_mp4: str | Path, size: tuple[int, int] = (320, 240), fps: float = 30.0,
                          resets: Sequence[int] = (), title: str = "", progress: bool = False) -> Path:
    """Write ``out_mp4``: [egocentric frame | estimate | ground truth] per frame (panels that are ``None`` are
    left out). qpos_*: (T, nq); ego: (T, h, w, 3) uint8. ``progress``: a bar over the frames."""
    qpos_est = np.asarray(qpos_est, float)
    T = len(qpos_est)
    if T == 0 or not np.isfinite(qpos_est).all():
        raise InputError(None, "nothing to render: the estimate is empty or not finite")
    z = float(np.median(qpos_est[:, 2])) if qpos_gt is None else float(np.median(qpos_gt[:, 2]))
    reset_set = set(int(i) for i in resets)

    def row(t, pose):
        panels = [] if ego is None else [ego_panel(ego[min(t, len(ego) - 1)], size[1], "egocentric input")]
        panels.append(pose(qpos_est[t], [f"estimate {title}".strip(),
                                         f"frame {t}" + ("  RESET" if t in reset_set else "")]))
        if qpos_gt is not None:
            panels.append(pose(qpos_gt[min(t, len(qpos_gt) - 1)], ["ground truth"]))
        return panels

    return write_panel_video(humanoid, T, row, out_mp4, z, size, fps, progress)
