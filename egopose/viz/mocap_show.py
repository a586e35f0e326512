"""Render a retargeted take so a person can check the retargeting by eye.

Each frame shows the humanoid (its own orange geoms) from a third-person camera that follows the root,
and beside it the source skeleton it was retargeted from: joints as spheres and bones as capsules in
:data:`SOURCE_RGBA`, placed at the humanoid's root plus a sideways offset (camera-right), so the two
stand side by side in the same pose when the retargeting is right. Outputs: an mp4 and a PNG strip of
evenly spaced frames, each labelled with its frame index.

Rendering is headless, through :class:`egopose.video.gl.OffscreenRenderer` (which picks the GL backend).
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.humanoid.model import Humanoid
from egopose.io import atomic_path
from egopose.video.gl import OffscreenRenderer, open_mp4_writer

#: Colour of the source skeleton: green, far from the humanoid's orange and the blue-grey floor.
SOURCE_RGBA = (0.15, 0.85, 0.3, 1.0)
#: Sphere radius of a source joint and capsule radius of a source bone (m).
SOURCE_JOINT_RADIUS = 0.035
SOURCE_BONE_RADIUS = 0.015
#: Renders over this many frames show a progress bar.
PROGRESS_MIN_FRAMES = 100


# ---- the take ----------------------------------------------------------------------------------
def humanoid_parent_indices(humanoid: Humanoid) -> list[int]:
    """Parent index of each body in ``humanoid.body_names`` (-1 for the root): the bone list to draw
    ``Reference.source_pos`` with."""
    names = humanoid.body_names
    return [-1 if humanoid.parent(b) is None else names.index(humanoid.parent(b)) for b in names]


def source_leaf_ends(motion, roles, humanoid: Humanoid, scale: float, fps: float = 30.0) -> np.ndarray:
    """Far end of the source bone behind each humanoid body that ends a chain (feet, hands, head), in the
    frame of ``Reference.source_pos`` (root-relative, scaled). ``source_pos`` alone stops at those joints, so
    without these ends a foot's, hand's or head's direction cannot be compared. NaN for other bodies.

    Args:
        motion, roles: the canonical source motion and its roles, as given to ``retarget``.
        scale: ``Reference.meta["scale"]``. fps: the reference's frame rate.

    Returns:
        Shape: (T, B, 3), T frames at ``fps`` like the reference.
    """
    from egopose.geometry import quat_rotate
    from egopose.humanoid.retarget import source_joint_for

    h = humanoid
    m = motion.resampled(fps)
    D = m.delta_rotations()
    pelvis = m.positions[:, roles["pelvis"]]
    out = np.full((m.num_frames, len(h.body_names), 3), np.nan)
    leaves = [b for b in h.body_names if not any(h.parent(c) == b for c in h.body_names)]
    for b in leaves:
        k = source_joint_for(h.role(b), roles)
        rest = m.far_end(k) - m.rest_pos[k]
        if np.linalg.norm(rest) < 1e-6:
            continue
        end = m.positions[:, k] + quat_rotate(D[:, k], np.broadcast_to(rest, (m.num_frames, 3)))
        out[:, h.body_names.index(b)] = scale * (end - pelvis)
    return out


def _camera_right(azimuth_deg: float) -> np.ndarray:
    """Horizontal unit vector to the right in the image of MuJoCo's free camera at ``azimuth_deg``
    (the camera looks along (cos az, sin az, ·))."""
    a = np.deg2rad(azimuth_deg)
    return np.array([np.sin(a), -np.cos(a), 0.0])


def draw_labels(img: np.ndarray, lines: Sequence[str]) -> None:
    import cv2

    h = img.shape[0]
    scale = max(0.3, h / 720)
    thick = 1 if h < 480 else 2
    y = 0
    for text in lines:
        if not text:
            continue
        (_, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
        y += th + base + 2
        cv2.putText(img, text, (4, y - base), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(img, text, (4, y - base), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)


def render_beside_source(humanoid: Humanoid, qpos: np.ndarray, source_pos: np.ndarray | None = None,
                         source_parents: Sequence[int] | None = None, *, source_ends: np.ndarray | None = None,
                         out_mp4: str | Path | None = None,
                         out_png: str | Path | None = None, width: int = 480, height: int = 360, fps: float = 30,
                         strip_frames: int = 8, title: str = "", source_offset: float = 1.0, distance: float = 3.5,
                         elevation: float = -15.0, azimuth: float = 135.0, progress: bool | None = None,
                         fast: bool = True) -> dict:
    """Render ``qpos`` on ``humanoid`` with the source skeleton beside it; write an mp4 and/or a PNG strip.

    Args:
        qpos: humanoid poses. Shape: (T, nq)
        source_pos: source joint positions relative to the humanoid root, already scaled to the humanoid
            (``Reference.source_pos``). Shape: (T, B, 3); NaN joints are left out.
        source_parents: parent index per source joint (-1: none), for the bones. Defaults to the humanoid's
            body tree when B equals its number of bodies (the layout of ``Reference.source_pos``).
        source_ends: far ends of the source's end bones (feet, hands, head), in the frame of ``source_pos``
            (:func:`source_leaf_ends`), drawn as one more bone from each joint; NaN where none. Shape: (T, B, 3)
        out_mp4, out_png: outputs (either may be ``None``); written atomically, folders created.
        strip_frames: frames in the PNG strip, evenly spaced over the take (fewer if the take is shorter);
            the strip is ``n * width`` pixels wide and ``height`` high.
        source_offset: how far (m) to the camera's right the source skeleton stands; 0 overlays it.
        distance, elevation, azimuth: the free camera, which looks at the root (shifted half way towards
            the source skeleton) and keeps a fixed height.
        progress: show a tqdm bar; default: for takes of :data:`PROGRESS_MIN_FRAMES` frames or more.
        fast: render with :data:`FAST_QUALITY` (no antialiasing, coarser capsules), about 2.5x faster
            on a CPU rasteriser; ``False`` keeps the model's own quality settings.

    Returns:
        ``{"mp4", "png"}`` (paths as str, or None), ``"frames"`` rendered, ``"strip_indices"``,
        ``"s_per_frame"`` (scene update + render + read-back, measured), ``"s_per_frame_total"``
        (including drawing labels and encoding) and ``"backend"``.
    """
    h = humanoid
    qpos = np.asarray(qpos, dtype=float)
    if qpos.ndim != 2 or qpos.shape[0] == 0:
        raise InputError(None, f"nothing to render: qpos has shape {qpos.shape}, expected (T > 0, {h.nq})")
    if qpos.shape[1] != h.nq:
        raise InputError(None, f"qpos has {qpos.shape[1]} columns but the humanoid has nq = {h.nq}")
    if not np.isfinite(qpos).all():
        bad = int(np.flatnonzero(~np.isfinite(qpos).all(axis=1))[0])
        raise InputError(None, "qpos is not finite", frame=bad)
    T = len(qpos)
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise InputError(None, f"frame size {width}x{height}: width and height must be even and at least 16 "
                         "(the mp4 encoder needs even sizes)")
    if strip_frames < 1:
        raise InputError(None, f"strip_frames must be at least 1, got {strip_frames}")
    if fps <= 0:
        raise InputError(None, f"fps must be positive, got {fps}")
    parents: list[int] = []
    if source_pos is not None:
        source_pos = np.asarray(source_pos, dtype=float)
        if source_pos.ndim != 3 or source_pos.shape[0] != T or source_pos.shape[2] != 3:
            raise InputError(None, f"source_pos has shape {source_pos.shape}, expected ({T}, B, 3)")
        B = source_pos.shape[1]
        if source_parents is None:
            if B != len(h.body_names):
                raise InputError(None, f"source_pos has {B} joints, not one per humanoid body "
                                 f"({len(h.body_names)}): pass source_parents")
            parents = humanoid_parent_indices(h)
        else:
            parents = [int(p) for p in source_parents]
            if len(parents) != B or any(p >= B or p < -1 for p in parents):
                raise InputError(None, f"source_parents must give a parent in [-1, {B}) for each of the {B} "
                                 "source joints")
        if source_ends is not None:
            source_ends = np.asarray(source_ends, dtype=float)
            if source_ends.shape != source_pos.shape:
                raise InputError(None, f"source_ends has shape {source_ends.shape}, expected {source_pos.shape} "
                                 "like source_pos")
    elif source_ends is not None:
        raise InputError(None, "source_ends needs source_pos")

    strip_idx = np.unique(np.linspace(0, T - 1, min(strip_frames, T)).round().astype(int))
    right = _camera_right(azimuth)
    offset = source_offset * right
    data = h.make_data()
    root_id = h.body_id(h.root_body)
    look_z = float(np.median(qpos[:, 2]))
    n_extra = 0 if source_pos is None else 4 * source_pos.shape[1]
    show_bar = T >= PROGRESS_MIN_FRAMES if progress is None else progress

    renderer = OffscreenRenderer(h.model, width, height, extra_geoms=n_extra, fast=fast)
    cam = renderer.camera
    cam.distance, cam.elevation, cam.azimuth = distance, elevation, azimuth
    legend = "orange: humanoid, green: source" if source_pos is not None and width >= 320 else ""
    strip = []
    t_render = 0.0
    t0 = time.perf_counter()
    try:
        with contextlib.ExitStack() as stack:
            # entered before the writer, so renames happen only after the encoder has finished cleanly
            tmp_png = stack.enter_context(atomic_path(out_png)) if out_png is not None else None
            writer = None
            if out_mp4 is not None:
                tmp_mp4 = stack.enter_context(atomic_path(out_mp4))
                writer = stack.enter_context(open_mp4_writer(tmp_mp4, fps))
            bar = None
            if show_bar:
                from tqdm import tqdm

                bar = stack.enter_context(tqdm(total=T, desc="render", unit="frame", leave=False))
            for t in range(T):
                a = time.perf_counter()
                data.qpos[:] = qpos[t]
                mujoco.mj_kinematics(h.model, data)
                mujoco.mj_comPos(h.model, data)
                mujoco.mj_camlight(h.model, data)
                root = data.xpos[root_id].copy()
                cam.lookat[:] = root + 0.5 * offset
                cam.lookat[2] = look_z
                renderer.update_scene(data)
                if source_pos is not None:
                    pts = root + offset + source_pos[t]
                    ok = np.isfinite(pts).all(axis=1)
                    for j, p in enumerate(parents):
                        if ok[j]:
                            renderer.add_sphere(pts[j], SOURCE_JOINT_RADIUS, SOURCE_RGBA)
                        if p >= 0 and ok[j] and ok[p] and np.linalg.norm(pts[j] - pts[p]) > 1e-6:
                            renderer.add_capsule(pts[p], pts[j], SOURCE_BONE_RADIUS, SOURCE_RGBA)
                    if source_ends is not None:
                        ends = root + offset + source_ends[t]
                        for j in np.flatnonzero(ok & np.isfinite(ends).all(axis=1)):
                            renderer.add_capsule(pts[j], ends[j], SOURCE_BONE_RADIUS, SOURCE_RGBA)
                            renderer.add_sphere(ends[j], 0.6 * SOURCE_JOINT_RADIUS, SOURCE_RGBA)
                img = renderer.render()
                t_render += time.perf_counter() - a
                draw_labels(img, [title, f"frame {t}", legend])
                if writer is not None:
                    writer.append_data(img)
                if t in strip_idx:
                    strip.append(img)
                if bar is not None:
                    bar.update(1)
            if tmp_png is not None:
                import cv2

                if not cv2.imwrite(str(tmp_png), cv2.cvtColor(np.concatenate(strip, axis=1), cv2.COLOR_RGB2BGR)):
                    raise InputError(out_png, "cannot write the PNG strip")
    finally:
        backend = renderer.backend
        renderer.close()
    total = time.perf_counter() - t0
    return {"mp4": None if out_mp4 is None else str(out_mp4), "png": None if out_png is None else str(out_png),
            "frames": T, "strip_indices": [int(i) for i in strip_idx], "s_per_frame": t_render / T,
            "s_per_frame_total": total / T, "backend": backend}


def render_reference(humanoid: Humanoid, ref, motion=None, roles=None, **kwargs) -> dict:
    """:func:`render_beside_source` for a retargeted :class:`~egopose.humanoid.retarget.Reference`: its qpos, source
    skeleton and frame rate, titled with its source unless ``title`` is given. With the ``motion`` and
    ``roles`` it was retargeted from, the source's feet, hands and head get their end bones too."""
    kwargs.setdefault("fps", ref.fps)
    kwargs.setdefault("title", Path(str(ref.source)).name)
    if motion is not None and roles is not None and ref.source_pos is not None and "source_ends" not in kwargs:
        kwargs["source_ends"] = source_leaf_ends(motion, roles, humanoid, ref.meta["scale"], ref.fps)
    return render_beside_source(humanoid, ref.qpos, ref.source_pos, **kwargs)
