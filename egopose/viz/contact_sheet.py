"""A contact sheet of rendered takes: egocentric frames, their optical flow, the side view with keypoints.

For each take folder (a lab take and a wild take), three rows over ``frames`` evenly spaced frames:

1. the egocentric frame ``t``;
2. the optical flow from ``t`` to ``t + 1``, colour-coded: hue = direction (red = rightwards, then
   anticlockwise through yellow, green = upwards in the image... as OpenCV's HSV wheel), value =
   magnitude (black = still, full brightness at the take's 99th-percentile magnitude, printed on the label);
3. the side view with the 15 keypoints and their limbs drawn (right side red, left side blue, centre green;
   keypoints outside the image are skipped).

The flow is :func:`egopose.features.flow.compute_flow` in pixels. The PNG is palette-quantised to stay small.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from egopose.errors import InputError
from egopose.features.flow import compute_flow, read_frames_file
from egopose.io import atomic_path, read_json, read_npy

#: limbs of the 15 keypoints (BODY_25 order) and their colour side
LIMBS = ((1, 0, "c"), (1, 2, "r"), (2, 3, "r"), (3, 4, "r"), (1, 5, "l"), (5, 6, "l"), (6, 7, "l"), (1, 8, "c"),
         (8, 9, "r"), (9, 10, "r"), (10, 11, "r"), (8, 12, "l"), (12, 13, "l"), (13, 14, "l"))
SIDE_COLOUR = {"r": (230, 40, 40), "l": (40, 90, 240), "c": (40, 200, 60)}
CELL = 128  # width of every cell (pixels)


def compute_flow_pairs(frames: np.ndarray) -> np.ndarray:
    """Optical flow between consecutive frames. frames: (T, H, W, 3) uint8 -> (T-1, H, W, 2) float32 (dx, dy)."""
    flow = np.asarray(compute_flow(frames, normalised=False), np.float32)  # (T, H, W, 2), flow[0] is zero
    return flow[1:]


def flow_to_rgb(flow: np.ndarray, scale: float) -> np.ndarray:
    """Colour-code flow (H, W, 2): hue = direction, value = magnitude / ``scale`` (clipped). -> (H, W, 3) uint8"""
    mag, ang = cv2.cartToPolar(flow[..., 0].astype(np.float32), flow[..., 1].astype(np.float32))
    hsv = np.zeros((*flow.shape[:2], 3), np.uint8)
    hsv[..., 0] = (ang * (90 / np.pi)).astype(np.uint8)  # OpenCV hue: 0..180
    hsv[..., 1] = 255
    hsv[..., 2] = np.clip(mag / max(scale, 1e-6) * 255, 0, 255).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def draw_keypoints(img: np.ndarray, kp: np.ndarray, vis: np.ndarray | None = None, scale: float = 1.0) -> np.ndarray:
    """Draw keypoints (K, 2) (pixel coordinates of the image before resizing by ``scale``) and limbs on a copy."""
    out = np.ascontiguousarray(img).copy()
    p = kp * scale + (scale - 1) / 2  # pixel centres stay centres when the image is resized
    ok = np.isfinite(p).all(axis=1) & (True if vis is None else vis)
    for a, b, side in LIMBS:
        if ok[a] and ok[b]:
            cv2.line(out, tuple(int(round(v)) for v in p[a]), tuple(int(round(v)) for v in p[b]), SIDE_COLOUR[side], 1,
                     cv2.LINE_AA)
    for j in np.flatnonzero(ok):
        cv2.circle(out, tuple(int(round(v)) for v in p[j]), 1, (255, 255, 255), -1, cv2.LINE_AA)
    return out


def _label(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((16, img.shape[1], 3), 30, np.uint8)
    cv2.putText(bar, text, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, img], axis=0)


def _side_frames(take: Path, idx: Sequence[int]) -> list[np.ndarray] | None:
    if (take / "side.npy").exists():
        arr = read_npy(take / "side.npy", mmap=True)
        return [np.array(arr[i]) for i in idx]
    if not (take / "side.mp4").exists():
        return None
    import imageio.v2 as imageio

    want, out = set(idx), {}
    with imageio.get_reader(take / "side.mp4", format="FFMPEG") as r:
        for i, f in enumerate(r):
            if i in want:
                out[i] = f
            if i >= max(idx):
                break
    return [out[i] for i in idx] if len(out) == len(want) else None


def take_block(take_dir: str | Path, frames: int = 6) -> np.ndarray:
    """The three rows for one take folder. Shape: (h, frames * CELL, 3) uint8"""
    take = Path(take_dir)
    if not (take / "meta.json").exists() or not (take / "ego.npy").exists():
        raise InputError(take, "not a rendered take folder (no meta.json / ego.npy): run 'egopose video render'")
    meta = read_json(take / "meta.json")
    ego = read_frames_file(take / "ego.npy")
    T = len(ego)  # >= 2 (read_frames_file checks)
    idx = [int(i) for i in np.unique(np.linspace(0, T - 2, min(frames, T - 1)).round())]
    pairs = [compute_flow_pairs(np.array(ego[i:i + 2]))[0] for i in idx]
    scale = max(float(np.percentile(np.linalg.norm(np.stack(pairs), axis=-1), 99)), 0.5)
    cells_e = [cv2.resize(np.array(ego[i]), (CELL, CELL * ego.shape[1] // ego.shape[2]), interpolation=cv2.INTER_AREA)
               for i in idx]
    cells_f = [cv2.resize(flow_to_rgb(f, scale), cells_e[0].shape[1::-1], interpolation=cv2.INTER_AREA) for f in pairs]
    rows = [np.concatenate(cells_e, 1), np.concatenate(cells_f, 1)]
    side = _side_frames(take, idx)
    if side is not None and (take / "keypoints.npy").exists():
        kp = read_npy(take / "keypoints.npy")
        vis = read_npy(take / "keypoints_visible.npy") if (take / "keypoints_visible.npy").exists() else None
        s = CELL / side[0].shape[1]
        size = (CELL, int(round(side[0].shape[0] * s)))
        rows.append(np.concatenate([draw_keypoints(cv2.resize(f, size, interpolation=cv2.INTER_AREA), kp[i],
                                                   None if vis is None else vis[i], s)
                                    for f, i in zip(side, idx)], 1))
    what = (f"{meta['family']}, seed {meta['seed']}" if "family" in meta
            else f"imported, {meta.get('source_fps', '?')} fps")
    side_row = ", side + keypoints" if len(rows) == 3 else ""
    title = (f"{meta.get('take') or take.name}  [{what}]  frames {idx[0]}..{idx[-1]}"
             f"  | rows: ego, flow (full value = {scale:.1f} px){side_row}")
    return _label(np.concatenate(rows, 0), title)


def contact_sheet(take_dir_lab: str | Path, take_dir_wild: str | Path | None, out_png: str | Path,
                  frames: int = 6) -> Path:
    """Write a PNG contact sheet of a lab take and a wild take (either folder may be any rendered take;
    ``take_dir_wild`` may be None). Written atomically; palette-quantised (256 colours) to stay small."""
    if frames < 1:
        raise InputError(None, f"frames must be at least 1, got {frames}")
    blocks = [take_block(d, frames) for d in (take_dir_lab, take_dir_wild) if d is not None]
    w = max(b.shape[1] for b in blocks)
    sheet = np.concatenate([np.pad(b, ((0, 4), (0, w - b.shape[1]), (0, 0))) for b in blocks], 0)
    from PIL import Image

    img = Image.fromarray(sheet).quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    out_png = Path(out_png)
    with atomic_path(out_png, suffix=".png") as tmp:
        img.save(tmp, format="PNG", optimize=True)
    return out_png
