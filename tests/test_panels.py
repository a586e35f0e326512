"""The panel videos (``egopose.viz.panels``): frame count, panel layout and labels of the estimate video."""

from __future__ import annotations

import numpy as np


def test_estimate_video_has_one_frame_per_pose_and_three_panels(humanoid, tmp_path):
    import imageio.v2 as imageio

    from egopose.viz.estimate_video import render_estimate_video

    T, w, h = 5, 64, 48
    q = np.repeat(humanoid.model.qpos0[None], T, axis=0)
    q[:, 0] = np.linspace(0.0, 0.4, T)  # the root walks; the panel camera follows it
    ego = np.full((T, 30, 40, 3), 200, np.uint8)
    out = render_estimate_video(humanoid, q, q, ego, tmp_path / "e.mp4", size=(w, h), resets=[2])
    with imageio.get_reader(out, format="FFMPEG") as rd:
        frames = [f for f in rd]
    assert len(frames) == T
    # [egocentric (h × h) | estimate (w × h) | ground truth (w × h)]
    assert frames[0].shape[:2] == (h, h + 2 * w)
    # same pose in both humanoid panels, camera on each root: the two panels agree (mp4 noise aside)
    est, gt = frames[3][:, h:h + w].astype(float), frames[3][:, h + w:].astype(float)
    assert np.abs(est - gt)[h // 2:].mean() < 8.0  # lower half: the labels differ, the humanoids do not


def test_estimate_video_without_ego_or_truth_is_one_panel(humanoid, tmp_path):
    import imageio.v2 as imageio

    from egopose.viz.estimate_video import render_estimate_video

    q = np.repeat(humanoid.model.qpos0[None], 3, axis=0)
    out = render_estimate_video(humanoid, q, None, None, tmp_path / "one.mp4", size=(64, 48))
    with imageio.get_reader(out, format="FFMPEG") as rd:
        assert [f.shape[:2] for f in rd] == [(48, 64)] * 3
