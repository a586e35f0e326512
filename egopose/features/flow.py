"""Dense optical flow of egocentric video, one flow field per frame, on the CPU (paper Sec. 3.1).

The paper uses PWC-Net; no pretrained flow network can be fetched here, so egopose uses OpenCV's
classical methods. Default: **DIS, preset MEDIUM** — head motion is mostly rotation, where it has the
lowest error of the affordable settings. The methods' measured end-point errors and times are in
docs/video.md ("Optical flow"; ``benchmarks/bench_video.py --flow-only`` reproduces them).

Conventions:

* ``flow[t]`` is the motion of image content from frame ``t-1`` to frame ``t`` (``frame[t-1](x) ≈
  frame[t](x + flow[t](x))``), so it only uses frames up to ``t`` (causal, as streaming needs).
  ``flow[0]`` is all zeros: there is no earlier frame. u (channel 0) points right, v (channel 1) down.
* Normalised flow is ``clip(flow_px / (scale · W), -clip, clip)``: with the defaults one unit is 5 % of
  the image width (6.4 px at 128 px, ≈ 0.12 rad of head yaw with the 100° egocentric camera), and the
  clip at ±2 saturates only above ≈ 7 rad/s of yaw (the embedded takes peak at 5.2 rad/s). Both components use the same
  divisor so directions are kept, and it scales with the width so resolutions agree.

Cache: :func:`flow_for_take` keeps ``flow_<key>.npy`` (float16, normalised) beside the take's
``ego.npy``, ``key`` a hash of the :class:`FlowConfig`; a sidecar ``flow_<key>.json`` records the
sha256 of the ``ego.npy`` it came from, and a cache whose frames hash differs is recomputed in place.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from egopose.errors import InputError
from egopose.io import atomic_path, read_npy, write_json
from egopose.video.io import check_frame_size

#: Bump when the flow computation changes in a way that invalidates old caches.
FLOW_CACHE_VERSION = 1
FRAMES_FILE = "ego.npy"

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
#: Farnebäck parameters (pyr_scale, levels, winsize, iterations, poly_n, poly_sigma): OpenCV's usual ones,
#: which beat winsize 9 or 4 levels on the shifts of the comparison at 128 px.
FARNEBACK_PARAMS = (0.5, 3, 15, 3, 5, 1.2)


@dataclass(frozen=True)
class FlowConfig:
    """How flow is computed and normalised.

    Attributes:
        method: ``"dis"`` (OpenCV DIS) or ``"farneback"``.
        preset: DIS preset, ``"ultrafast" | "fast" | "medium"`` (ignored by Farnebäck).
        finest_scale: DIS only: override the preset's finest pyramid level (0 = full resolution);
            ``None`` keeps the preset's.
        scale: normalisation divisor as a fraction of the image width (flow / (scale · W)).
        clip: normalised flow is clipped to ``[-clip, clip]``.
    """

    method: str = "dis"
    preset: str = "medium"
    finest_scale: int | None = None
    scale: float = 0.05
    clip: float = 2.0

    def __post_init__(self):
        if self.method not in ("dis", "farneback"):
            raise ValueError(f"flow method must be 'dis' or 'farneback', not {self.method!r}")
        if self.preset not in DIS_PRESETS:
            raise ValueError(f"DIS preset must be one of {', '.join(DIS_PRESETS)}, not {self.preset!r}")
        if self.finest_scale is not None and not 0 <= self.finest_scale <= 4:
            raise ValueError("finest_scale must be in 0..4")
        if not (self.scale > 0 and self.clip > 0):
            raise ValueError("scale and clip must be positive")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FlowConfig":
        return cls(**d)

    def key(self) -> str:
        """A short stable hash of the config (and the cache version). Shape: 12 hex digits."""
        blob = json.dumps({"v": FLOW_CACHE_VERSION, **self.to_dict()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def label(self) -> str:
        if self.method == "farneback":
            return "farneback"
        return f"dis {self.preset}" + ("" if self.finest_scale is None else f", scale {self.finest_scale}")


class FlowEstimator:
    """Stateful pairwise flow: keeps the OpenCV object (and, for streaming, the previous frame).

    ``pair(prev, next)``: grayscale uint8 (H, W) twice -> pixel flow (H, W, 2) float32.
    ``step(frame)``: RGB uint8 (H, W, 3) -> pixel flow from the previous ``step`` frame (zeros first).
    """

    def __init__(self, cfg: FlowConfig = FlowConfig()):
        self.cfg = cfg
        self._prev: np.ndarray | None = None
        self._dis = None
        if cfg.method == "dis":
            self._dis = cv2.DISOpticalFlow_create(DIS_PRESETS[cfg.preset])
            if cfg.finest_scale is not None:
                self._dis.setFinestScale(cfg.finest_scale)

    def pair(self, prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        if self._dis is not None:
            return self._dis.calc(prev, nxt, None)
        return cv2.calcOpticalFlowFarneback(prev, nxt, None, *FARNEBACK_PARAMS, 0)

    def step(self, frame: np.ndarray) -> np.ndarray:
        gray = to_gray(frame)
        out = np.zeros(gray.shape + (2,), np.float32) if self._prev is None else self.pair(self._prev, gray)
        self._prev = gray
        return out

    def reset(self) -> None:
        self._prev = None


def to_gray(frame: np.ndarray) -> np.ndarray:
    """RGB uint8 (H, W, 3) -> gray uint8 (H, W)."""
    return cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)


def normalise(flow_px: np.ndarray, cfg: FlowConfig) -> np.ndarray:
    """Pixel flow (..., H, W, 2) -> normalised float32 of the same shape (see module notes)."""
    width = flow_px.shape[-2]
    out = np.asarray(flow_px, np.float32) / np.float32(cfg.scale * width)
    return np.clip(out, -cfg.clip, cfg.clip, out=out)


def check_frames(frames, path: str | Path | None = None, min_frames: int = 2) -> np.ndarray:
    """Validate an egocentric clip: (T, H, W, 3) uint8, T >= ``min_frames``; raise :class:`InputError`."""
    if not isinstance(frames, np.ndarray):
        raise InputError(path, f"frames must be a NumPy array, not {type(frames).__name__}")
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise InputError(path, f"frames must have shape (T, H, W, 3), got {frames.shape}")
    if frames.dtype != np.uint8:
        raise InputError(path, f"frames must be uint8 RGB, got {frames.dtype}")
    if frames.shape[0] < min_frames:
        raise InputError(path, f"optical flow needs at least {min_frames} frames, got {frames.shape[0]}")
    check_frame_size(frames.shape[2], frames.shape[1], path)
    return frames


def compute_flow(frames: np.ndarray, cfg: FlowConfig = FlowConfig(), *, normalised: bool = True,
                 path: str | Path | None = None, progress: bool = False) -> np.ndarray:
    """Flow of every frame from its predecessor.

    Args:
        frames: RGB video, shape (T, H, W, 3) uint8, T >= 2.
        cfg: method and normalisation.
        normalised: ``False`` returns pixels (u right, v down) instead of normalised units.
        path: named in errors.
    Returns:
        (T, H, W, 2) float32; ``out[0]`` is zeros.
    """
    frames = check_frames(frames, path)
    est = FlowEstimator(cfg)
    out = np.zeros(frames.shape[:3] + (2,), np.float32)
    prev = to_gray(frames[0])
    for t in tqdm(range(1, len(frames)), desc="flow", unit="frame", disable=not progress):
        cur = to_gray(frames[t])
        out[t] = est.pair(prev, cur)
        prev = cur
    return normalise(out, cfg) if normalised else out


# ---- per-take cache ------------------------------------------------------------------------------------
_sha_memo: dict[tuple, str] = {}


def file_sha256(path: str | Path) -> str:
    """sha256 of a file's bytes, remembered in-process per (path, inode, size, mtime)."""
    path = Path(path)
    st = path.stat()
    memo_key = (str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    if memo_key not in _sha_memo:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 22), b""):
                h.update(chunk)
        _sha_memo[memo_key] = h.hexdigest()
    return _sha_memo[memo_key]


def read_frames_file(path: str | Path, mmap: bool = True) -> np.ndarray:
    """An ``ego.npy`` file, validated (:func:`check_frames`). Shape: (T, H, W, 3) uint8."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no egocentric frames here (render them with 'egopose video render' or import a video)")
    return check_frames(read_npy(path, mmap), path)


def load_frames(take_dir: str | Path, mmap: bool = True) -> np.ndarray:
    """A take's ``ego.npy``, validated. Shape: (T, H, W, 3) uint8."""
    return read_frames_file(Path(take_dir) / FRAMES_FILE, mmap)


def valid_cache(out: Path, frames_sha: str, *, mmap: bool = False) -> np.ndarray | None:
    """The array ``out`` (.npy) if it and its sidecar ``.json`` were written whole for the frames whose
    sha256 is ``frames_sha`` (shape and dtype as the sidecar records), else ``None``."""
    side = out.with_suffix(".json")
    if not (out.exists() and side.exists()):
        return None
    try:
        meta = json.loads(side.read_text())
        ok = isinstance(meta, dict) and meta.get("frames_sha256") == frames_sha
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        ok = False
    if ok:
        try:
            arr = read_npy(out, mmap)
            if list(arr.shape) == meta.get("shape") and str(arr.dtype) == meta.get("dtype"):
                return arr
        except InputError:
            pass
    return None


def cached_array(out: Path, frames_sha: str, compute, *, mmap: bool = False) -> np.ndarray:
    """Return ``out`` (.npy) if its sidecar ``.json`` names ``frames_sha``, else ``compute()`` and store it.

    The sidecar is removed before and rewritten after the array, so a cache is trusted only if both
    were written whole; one whose sidecar or array is damaged (unreadable, or not of the shape and dtype the
    sidecar records) is recomputed.
    """
    side = out.with_suffix(".json")
    arr = valid_cache(out, frames_sha, mmap=mmap)
    if arr is not None:
        return arr
    arr = compute()
    side.unlink(missing_ok=True)
    with atomic_path(out) as tmp:
        np.save(tmp, arr)
    write_json(side, {"frames_sha256": frames_sha, "shape": list(arr.shape), "dtype": str(arr.dtype)})
    return np.load(out, mmap_mode="r") if mmap else arr


def flow_path(take_dir: str | Path, cfg: FlowConfig) -> Path:
    return Path(take_dir) / f"flow_{cfg.key()}.npy"


def flow_for_take(take_dir: str | Path, cfg: FlowConfig = FlowConfig(), *, mmap: bool = False,
                  progress: bool = False) -> np.ndarray:
    """Normalised flow of a take's ``ego.npy``, computed once and cached beside it.

    Returns:
        (T, H, W, 2): float32, or with ``mmap=True`` a read-only float16 memory map of the cache
        (what encoder training reads, so long takes need not fit in memory).
    """
    take_dir = Path(take_dir)
    frames_file = take_dir / FRAMES_FILE
    frames = load_frames(take_dir)
    sha = file_sha256(frames_file)

    def compute():
        return compute_flow(np.asarray(frames), cfg, path=frames_file, progress=progress).astype(np.float16)

    arr = cached_array(flow_path(take_dir, cfg), sha, compute, mmap=mmap)
    return arr if mmap else np.asarray(arr, np.float32)


def read_cached_flow(take_dir: str | Path, cfg: FlowConfig = FlowConfig()) -> np.ndarray:
    """A take's cached flow (:func:`flow_for_take` with ``mmap=True``) without computing it: a cache that is
    missing, damaged or from other frames is an :class:`InputError` naming the file and the command that
    writes it. Shape: (T, H, W, 2) float16 memory map."""
    take_dir = Path(take_dir)
    frames_file = take_dir / FRAMES_FILE
    if not frames_file.exists():
        raise InputError(frames_file, "no egocentric frames here (render them with 'egopose video render')")
    out = flow_path(take_dir, cfg)
    arr = valid_cache(out, file_sha256(frames_file), mmap=True)
    if arr is None:
        raise InputError(out, f"no valid cached optical flow ({cfg.label()}) for these frames; compute it first "
                         "with 'egopose features compute DATASET --flow-only' (with --scenes for extra scenes)")
    return arr


# ---- synthetic motion with known flow (tests, benchmarks) ----------------------------------------------
def synthetic_texture(size: int = 128, seed: int = 0) -> np.ndarray:
    """Multi-scale smooth noise (Gaussian-blurred random values at σ = 1, 3, 8 px). Shape: (size, size) uint8."""
    rng = np.random.default_rng(seed)
    img = np.zeros((size, size), np.float32)
    for sigma, weight in ((1.0, 0.3), (3.0, 0.5), (8.0, 1.0)):
        layer = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), sigma,
                                 borderType=cv2.BORDER_REFLECT)
        img += weight * layer / layer.std()
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).round().astype(np.uint8)


def affine_pair(image: np.ndarray, matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Warp ``image`` (H, W) by the 2×3 ``matrix`` (source point -> destination point, bilinear).

    Returns ``(frame0, frame1, flow)``: two RGB frames (H, W, 3) uint8 and the true pixel flow of frame
    0's pixels, (H, W, 2) float32 (``matrix · p - p``).
    """
    h, w = image.shape
    warped = cv2.warpAffine(image, matrix, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([xs, ys, np.ones_like(xs)], -1)
    flow = (pts @ np.asarray(matrix, np.float64).T - pts[..., :2]).astype(np.float32)
    rgb = lambda g: np.repeat(g[..., None], 3, axis=-1)
    return rgb(image), rgb(warped), flow


def shift_matrix(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])


def rotation_zoom_matrix(size: int, degrees: float, zoom: float) -> np.ndarray:
    return cv2.getRotationMatrix2D(((size - 1) / 2, (size - 1) / 2), degrees, zoom)
