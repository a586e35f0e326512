"""What every job shares: where the shipped model is, opening a dataset, reading a video, rendering missing video.

Reports: ``echo`` (a job's results, stdout by default) and ``note`` (what it is doing, stderr by default).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, Sequence

from egopose.errors import InputError

#: where a job reports: called with one message (may span lines)
Echo = Callable[[str], None]


def stderr(msg: str) -> None:
    """Print ``msg`` to stderr (the default ``note`` of every job: what it is doing, not what it made)."""
    print(msg, file=sys.stderr)


def default_model_dir() -> Path:
    """The pretrained estimation model shipped in the package (``egopose/pretrained/estimator``)."""
    from egopose.pretrained import pretrained_dir

    return pretrained_dir("estimator")


def default_pathpose_dir() -> Path:
    """The shipped PathPose bank (``egopose/pretrained/pathpose``), on the shipped estimator's ψ."""
    from egopose.pretrained import pretrained_dir

    return pretrained_dir("pathpose")


def default_vgail_dir() -> Path:
    """The shipped VGAIL baseline (``egopose/pretrained/vgail``), an estimation model folder."""
    from egopose.pretrained import pretrained_dir

    return pretrained_dir("vgail")


def open_dataset(path: str | Path | None = None, note: Echo = stderr, progress: bool = True):
    """The dataset at ``path``; with ``None``, the embedded dataset (built first if it is not there yet)."""
    from egopose.data.build import open_dataset as open_or_build

    return open_or_build(path, note if progress else None)


def read_frames(path: str | Path, fps: float | None = None):
    """Egocentric frames (T, H, W, 3) uint8 from a video file (resampled to 30 fps; ``fps`` overrides its
    metadata), a rendered or imported take folder (its ``ego.npy``) or an ``ego.npy``."""
    import numpy as np

    from egopose.features.flow import FRAMES_FILE, load_frames, read_frames_file
    from egopose.video.io import import_video

    path = Path(path)
    if not path.exists():
        raise InputError(path, "missing: no such file or folder")
    if path.is_dir():
        if not (path / FRAMES_FILE).exists():
            raise InputError(path, f"a take folder needs {FRAMES_FILE} (render or import the video first)")
        return np.asarray(load_frames(path))
    if path.suffix == ".npy":
        return read_frames_file(path)
    return import_video(path, input_fps=fps)


def ensure_video(ds, protocols: Sequence[str], held_out: str | None = None, note: Echo = stderr,
                 progress: bool = True) -> None:
    """Render the protocol takes' video (and nothing else) if it is missing."""
    from egopose.data.protocols import eval_set
    from egopose.video.render import render_dataset

    for proto in protocols:
        es = eval_set(ds, proto, held_out)
        missing = [n for n in es.takes if not (ds.video_dir(es.family, n) / "meta.json").exists()]
        if missing:
            note(f"rendering {es.family} video of {', '.join(missing)} ...")
            render_dataset(ds.path, es.family, seed=0, takes=missing, progress=progress)
