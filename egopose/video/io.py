"""Real video import: any container/codec FFmpeg reads -> ``(T, H, W, 3)`` uint8 RGB frames at 30 fps.

Decoding is OpenCV's FFmpeg backend (``cv2.VideoCapture(path, cv2.CAP_FFMPEG)``), frame by frame, so only
the resized frames are kept in memory (about 1.5 MB per second of video at 128x128).

**Resampling to 30 fps, by time.** Each input frame has a time: its presentation timestamp when those
increase strictly, else ``index / input fps``. Output frame ``k`` (time ``k / 30``) is the input frame
*nearest in time* (ties to the earlier one); the output covers the input's duration (``T_in / fps_in``
seconds), so it has ``floor(duration * 30)`` frames (at least 1). A 60 fps input gives every second frame
(exact, half the count); a 24 fps input repeats every fourth frame (30 frames per 24). Nearest frames
keep every output a real, sharp frame (no ghosting from blends); the price is a duplicate, so a zero
optical flow, about every fifth frame of a 24 fps input.

**Resizing.** The frame is centre-cropped to the target's aspect ratio (a square for 128x128: the middle
``min(w, h)`` square), then resized with area averaging (cubic when enlarging). The crop box (x, y, w, h
in source pixels) is recorded in ``meta.json``.

**Frame rate metadata.** Resampling needs the input's true rate. It is taken from the container; the
video is rejected (``InputError``, asking for ``--fps``) when that rate is missing, zero, negative, NaN
or above 1000, when an AVI's stream header says 0 (FFmpeg silently substitutes 25 fps there), or when
the stream has no timing at all (a raw ``.h264`` elementary stream: no container, no timestamps; FFmpeg
guesses 25 fps). ``input_fps`` (``--fps``) overrides the container's rate and takes frames as evenly spaced.

**Rejected inputs** (each an ``InputError`` naming the file, and the frame where that applies; nothing
is written): a missing path or a folder, a zero-byte file, a still image (PNG, JPEG, BMP, TIFF, WebP by
their magic bytes or extension, or any input that decodes to a single frame), a text file, anything
FFmpeg cannot open (random bytes, an unknown codec, an mp4 cut before its index), a video with no frames,
frames under 16 px a side (:data:`MIN_FRAME_SIZE`, checked before any resizing: the rule an ``ego.npy`` meets),
and a truncated or corrupt file that decodes fewer frames than its header promises (more than
``max(1, 1%)`` missing): the error names the first frame that failed (the last good one is the frame before).
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from egopose.errors import InputError
from egopose.io import atomic_dir, write_json

#: magic bytes of still-image formats
IMAGE_MAGIC = ((b"\x89PNG\r\n\x1a\n", "PNG"), (b"\xff\xd8\xff", "JPEG"), (b"BM", "BMP"), (b"II*\x00", "TIFF"),
               (b"MM\x00*", "TIFF"))
IMAGE_EXTENSIONS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".bmp": "BMP", ".tif": "TIFF", ".tiff": "TIFF",
                    ".webp": "WebP", ".exr": "EXR", ".ppm": "PPM"}
#: elementary streams: no container, so no frame rate or timestamps
RAW_STREAM_EXTENSIONS = {".h264", ".264", ".h265", ".265", ".hevc", ".mjpeg", ".mjpg", ".m2v", ".yuv", ".ivf"}
MAX_FPS = 1000.0
#: the smallest frame side (px) anything here accepts — a decoded video's picture, an ``ego.npy``, an import's
#: output size: below it optical flow has nothing to measure (one rule for every path, :func:`check_frame_size`)
MIN_FRAME_SIZE = 16

# FFmpeg's own log lines ("moov atom not found", ...) would repeat what the InputError says
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


@dataclass(frozen=True)
class ImportConfig:
    size: tuple[int, int] = (128, 128)   # output (width, height)
    fps: float = 30.0                    # output frame rate
    input_fps: float | None = None       # override the container's frame rate (--fps)
    truncation_tolerance: float = 0.01   # fraction of the header's frame count allowed missing (at least 1)


def _sniff(path: Path) -> None:
    """Reject what is not a video before FFmpeg guesses at it."""
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        raise InputError(path, "is a folder, not a video file")
    if path.stat().st_size == 0:
        raise InputError(path, "empty file (0 bytes)")
    with open(path, "rb") as f:
        head = f.read(4096)
    for magic, kind in IMAGE_MAGIC:
        if head.startswith(magic):
            raise InputError(path, f"is a still {kind} image, not a video")
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        raise InputError(path, "is a still WebP image, not a video")
    if path.suffix.lower() in IMAGE_EXTENSIONS:
        raise InputError(path, f"has a {IMAGE_EXTENSIONS[path.suffix.lower()]} image extension: pass a video")
    if b"\x00" not in head:
        try:
            head.decode("utf-8")
        except UnicodeDecodeError as e:
            if e.start < len(head) - 4:  # not just a multi-byte character cut at the end of the block
                return
        raise InputError(path, "is a text file, not a video")


def _avi_rate(path: Path) -> float | None:
    """The video stream rate in an AVI's 'strh' header (``dwRate / dwScale``): None if not an AVI,
    0.0 if the header says 0 (FFmpeg would silently use 25 fps)."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    if head[:4] != b"RIFF" or head[8:12] != b"AVI ":
        return None
    i = head.find(b"strh")
    while 0 <= i and i + 36 <= len(head):  # 'strh', size, fccType, fccHandler, flags, priority+language,
        if head[i + 8:i + 12] == b"vids":  # initial frames, scale, rate
            scale, rate = struct.unpack("<II", head[i + 28:i + 36])
            return 0.0 if scale == 0 or rate == 0 else rate / scale
        i = head.find(b"strh", i + 4)
    return None


def _mp4_problem(path: Path) -> str | None:
    """For an MP4/MOV (``ftyp`` first): why it cannot open, from its top-level boxes, or None."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(8)[4:8] != b"ftyp":
            return None
        pos, boxes = 0, []
        while pos + 8 <= size:
            f.seek(pos)
            n, kind = struct.unpack(">I4s", f.read(8))
            if n == 1:
                n = struct.unpack(">Q", f.read(8))[0]
            elif n == 0:
                n = size - pos
            if n < 8:
                return "its MP4 box structure is corrupt"
            boxes.append(kind)
            if pos + n > size:
                return (f"it is truncated: its '{kind.decode('latin-1')}' box runs {pos + n - size} bytes past "
                        "the end of the file" + ("" if b"moov" in boxes else ", and the index (moov box) is missing"))
            pos += n
    return None if b"moov" in boxes else "its index (moov box) is missing: the file is truncated or incomplete"


def check_frame_size(width: int, height: int, path: str | Path | None = None, what: str = "frames") -> None:
    """Refuse frames under :data:`MIN_FRAME_SIZE` px a side (:class:`InputError` naming ``path``)."""
    if min(width, height) < MIN_FRAME_SIZE:
        raise InputError(path, f"{what} of {width}x{height} px are too small (at least {MIN_FRAME_SIZE} px a side)")


def crop_box(w: int, h: int, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """Centre crop of a w x h frame to the aspect ratio of ``size`` = (W, H): (x, y, cw, ch)."""
    W, H = size
    if w * H > h * W:  # too wide
        cw = max(1, round(h * W / H))
        return (w - cw) // 2, 0, cw, h
    ch = max(1, round(w * H / W))
    return 0, (h - ch) // 2, w, ch


def _resize(bgr: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    import cv2

    h, w = bgr.shape[:2]
    x, y, cw, ch = box = crop_box(w, h, size)
    crop = bgr[y:y + ch, x:x + cw]
    interp = cv2.INTER_AREA if cw >= size[0] else cv2.INTER_CUBIC
    return cv2.cvtColor(cv2.resize(crop, size, interpolation=interp), cv2.COLOR_BGR2RGB), box


def fit_frame(bgr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """One decoded BGR frame (h, w, 3) -> RGB (H, W, 3) uint8 at ``size`` = (W, H), cropped and resized as
    :func:`read_video` does (streaming decodes frame by frame)."""
    return _resize(bgr, size)[0]


def read_video(path: str | Path, cfg: ImportConfig | None = None) -> tuple[np.ndarray, dict]:
    """Decode, resample and resize a video without writing anything.

    Returns:
        ``(frames, meta)``: frames (T, H, W, 3) uint8 RGB at ``cfg.fps``; meta: source facts and the
        methods used (JSON-able).
    """
    import cv2

    cfg = cfg or ImportConfig()
    path = Path(path)
    W, H = cfg.size
    check_frame_size(W, H, None, "output frames")
    if cfg.fps <= 0 or not math.isfinite(cfg.fps):
        raise InputError(None, f"output fps must be positive, got {cfg.fps}")
    if cfg.input_fps is not None and not (0 < cfg.input_fps <= MAX_FPS):
        raise InputError(None, f"--fps must be in (0, {MAX_FPS:g}], got {cfg.input_fps}")
    _sniff(path)
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # OpenCV's warning on failed opens
    try:
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    finally:
        cv2.utils.logging.setLogLevel(level)
    try:
        if not cap.isOpened():
            why = _mp4_problem(path)
            raise InputError(path, f"cannot be opened as a video: {why}" if why else "cannot be opened as a video: "
                             "not a video, or an unsupported codec or container")
        meta_fps = float(cap.get(cv2.CAP_PROP_FPS))
        header = float(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        header_frames = int(header) if math.isfinite(header) and 0 < header < 1e9 else None
        raw = path.suffix.lower() in RAW_STREAM_EXTENSIONS
        avi = _avi_rate(path)
        fps_problem = None
        if cfg.input_fps is None:
            if not math.isfinite(meta_fps) or meta_fps <= 0 or meta_fps > MAX_FPS:
                fps_problem = f"its frame rate metadata is {meta_fps:g}"
            elif avi == 0.0:
                fps_problem = "its AVI header gives a frame rate of 0 (FFmpeg would assume 25)"
            elif raw:
                fps_problem = "it is a raw stream without a container: no frame rate or timestamps"
        if fps_problem:
            raise InputError(path, f"{fps_problem}; pass the true rate with --fps")
        fps_in = cfg.input_fps or meta_fps
        frames: list[np.ndarray] = []
        box = None
        prev = None            # (time, resized frame) of the last input frame
        n_in = k = 0
        use_pts = cfg.input_fps is None
        pts0 = None
        no_pts_at_all = False
        while True:
            ok, bgr = cap.read()
            if not ok or bgr is None:
                break
            pts = float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1e3
            if prev is None:
                t, pts0 = 0.0, pts
            elif use_pts and math.isfinite(pts) and pts - pts0 > prev[0] + 1e-6:
                t = pts - pts0
            else:  # no (or no more) increasing timestamps: evenly spaced from here on
                no_pts_at_all = no_pts_at_all or (use_pts and n_in == 1)
                use_pts = False
                t = prev[0] + 1.0 / fps_in
            if prev is None:  # the picture itself, before any resizing (a 1x1 video is not upscaled into one)
                _, _, cw, ch = crop_box(bgr.shape[1], bgr.shape[0], cfg.size)
                cropped = (cw, ch) != (bgr.shape[1], bgr.shape[0])
                check_frame_size(cw, ch, path, f"frames cropped from {bgr.shape[1]}x{bgr.shape[0]} to" if cropped
                                 else "frames")
            img, box = _resize(bgr, cfg.size)
            if prev is not None:
                mid = (prev[0] + t) / 2
                while k / cfg.fps < mid:  # output k is nearest to the previous input frame
                    frames.append(prev[1])
                    k += 1
            prev = (t, img)
            n_in += 1
    finally:
        cap.release()
    if header_frames is not None and header_frames - n_in > max(1, cfg.truncation_tolerance * header_frames):
        stop = f"decoding stops after frame {n_in - 1}" if n_in else "not even frame 0 decodes"
        raise InputError(path, f"truncated or corrupt: {stop}, but the header promises {header_frames} frames",
                         frame=n_in)
    if n_in == 0:
        raise InputError(path, "contains no video frames", frame=0)
    if n_in == 1:
        raise InputError(path, "has a single frame: a still image, not a video (optical flow needs 2 or more)")
    if no_pts_at_all and header_frames is None:
        raise InputError(path, "has no timestamps and no frame count, so its frame rate cannot be trusted; "
                         "pass the true rate with --fps")
    duration = prev[0] + 1.0 / fps_in
    n_out = max(1, int(math.floor(duration * cfg.fps + 1e-6)))
    while k < n_out:
        frames.append(prev[1])
        k += 1
    frames = frames[:n_out]
    meta = {"format": "egopose-video", "version": 1, "source": str(path), "fps": cfg.fps, "num_frames": n_out,
            "size": list(cfg.size), "source_fps": fps_in,
            "source_fps_from": "--fps" if cfg.input_fps else "container", "source_frames": n_in,
            "source_header_frames": header_frames, "source_duration_s": duration,
            "timing": "presentation timestamps" if use_pts else "evenly spaced at source_fps",
            "resampling": "nearest input frame in time (ties to the earlier)",
            "crop": list(box) if box else None, "resize": "centre crop to the target aspect, then area/cubic resize"}
    return np.stack(frames), meta


def import_video(path: str | Path, out_dir: str | Path | None = None, size: tuple[int, int] = (128, 128),
                 fps: float = 30.0, input_fps: float | None = None) -> np.ndarray:
    """Import a real video as egocentric frames (see the module docstring for every rule).

    Args:
        path: the video file. out_dir: if given, ``ego.npy`` and ``meta.json`` are written there (atomically,
            as one folder; only after the whole video decoded). size: output (width, height). fps: output rate.
        input_fps: the input's true frame rate, overriding its metadata (``--fps``).
    Returns:
        Shape: (T, H, W, 3) uint8 RGB, T = floor(duration * fps).
    """
    frames, meta = read_video(path, ImportConfig(size=tuple(size), fps=fps, input_fps=input_fps))
    if out_dir is not None:
        write_imported(out_dir, frames, meta)
    return frames


def write_imported(out_dir: str | Path, frames: np.ndarray, meta: dict) -> Path:
    """Write an imported video's ``ego.npy`` + ``meta.json`` as one folder, atomically."""
    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        np.save(tmp / "ego.npy", frames)
        write_json(tmp / "meta.json", {**meta, "files": ["ego.npy", "meta.json"]})
    return out_dir


def import_videos(paths: Sequence[str | Path], out_root: str | Path, size: tuple[int, int] = (128, 128),
                  fps: float = 30.0, input_fps: float | None = None, progress: bool = False) -> list[Path]:
    """Import several videos into ``OUT_ROOT/<file stem>/``. Every video is decoded and checked before
    anything is written, so one bad file leaves no output at all. ``progress``: a bar over the videos."""
    from tqdm import tqdm

    paths = [Path(p) for p in paths]
    stems = [p.stem for p in paths]
    dup = next((s for s in stems if stems.count(s) > 1), None)
    if dup is not None:
        raise InputError(None, f"two inputs would both be written to {Path(out_root) / dup}: rename one")
    cfg = ImportConfig(size=tuple(size), fps=fps, input_fps=input_fps)
    decoded = [read_video(p, cfg) for p in tqdm(paths, desc="decode", unit="video", disable=not progress)]
    return [write_imported(Path(out_root) / p.stem, f, m) for p, (f, m) in zip(paths, decoded)]
