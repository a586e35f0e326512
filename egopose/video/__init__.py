"""Egocentric video: seeded scenes around the humanoid, the head camera and a side view, 2D keypoints,
real video import, headless GL rendering and mp4 writing.

* :mod:`egopose.video.scene`    procedural ``lab`` / ``wild`` scenes composed with ``mujoco.MjSpec``
* :mod:`egopose.video.textures` seeded tileable textures (numpy)
* :mod:`egopose.video.camera`   cameras, pinhole projection, keypoints, in-the-wild camera effects
* :mod:`egopose.video.render`   kinematic playback -> ``ego.npy`` / mp4s / ``keypoints.npy`` / ``meta.json``
* :mod:`egopose.video.io`       real video import (any FFmpeg format) resampled to 30 fps
* :mod:`egopose.video.gl`       offscreen renderer (EGL / OSMesa) and mp4 writing, used by ``video`` and ``viz``
"""
