"""Render takes into egocentric video, a side view and 2D keypoints (kinematic playback at 30 fps).

Per take, in ``OUT/`` (written as one folder, atomically: it appears whole or not at all)::

    ego.npy              (T, H, W, 3) uint8   egocentric frames: the cache the optical-flow step reads
    ego.mp4              the same frames for people (libx264)
    side.mp4             the side view for people (side.npy too with RenderConfig.side_npy)
    keypoints.npy        (T, K, 2) float32    side-view pixel coordinates (OpenCV convention), K = 15
    keypoints_visible.npy (T, K) bool         in front of the side camera and inside its image
    side_camera.npz      pos (T, 3), xmat (T, 3, 3) float64: the side camera per frame
    meta.json            family, seeds, sizes, fields of view, keypoint names and sources, camera
                         parameters, fps, scene summary, augmentation draws, timings

Playback sets ``qpos``, runs ``mj_kinematics`` + ``mj_camlight`` and renders offscreen (MuJoCo's own
renderer on an EGL/OSMesa context, :class:`egopose.video.gl.OffscreenRenderer`: no shadows, no
reflections, no multisampling). The wild family adds the camera effects of
:class:`egopose.video.camera.AugmentConfig` (mounting wobble, motion blur, exposure/colour shift, noise);
the lab family renders clean frames. :func:`render_dataset` renders every take of a dataset into
``DATASET/video/<family>/<take>/`` with per-take seeds derived from the base seed and the take name
(:func:`take_seed`); its ``scene=k`` >= 1 renders the take's ``k``-th extra scene, from another seed, into
``DATASET/video/<family>-<k>/<take>/`` (:func:`egopose.data.dataset.scene_family`).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.geometry import quat_mul
from egopose.humanoid.model import Humanoid
from egopose.io import atomic_dir, write_json
from egopose.video.camera import (EGO_CAMERA, KEYPOINT_NAMES, KEYPOINT_SOURCES, SIDE_CAMERA, AugmentConfig,
                                  Augmenter, Pinhole, jitter_quats, keypoint_sources, keypoints_world, project,
                                  visible)
from egopose.video.gl import OffscreenRenderer, write_mp4  # picks the headless GL backend itself (EGL, then OSMesa)
from egopose.video.scene import SceneConfig, derive_seed, make_scene

PIXEL_CONVENTION = "OpenCV: (u, v) = (column, row), centre of the top-left pixel at (0, 0)"


@dataclass(frozen=True)
class RenderConfig:
    ego_size: tuple[int, int] = (128, 128)    # (width, height)
    side_size: tuple[int, int] = (160, 120)
    fps: float = 30.0
    side: bool = True                          # render the side view (keypoints are projected regardless)
    mp4: bool = True                           # ego.mp4 and side.mp4 for people
    side_npy: bool = False                     # also keep the side frames as side.npy
    augment: bool | None = None                # camera effects; None: on for wild, off for lab
    scene: SceneConfig = field(default_factory=SceneConfig)
    effects: AugmentConfig = field(default_factory=AugmentConfig)


class _CameraRenderer(OffscreenRenderer):
    """An :class:`OffscreenRenderer` looking through one of the model's cameras, with the model's own lights."""

    def __init__(self, model: mujoco.MjModel, size: tuple[int, int], camera: str, outdoor: bool = False):
        super().__init__(model, size[0], size[1])
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(outdoor)

    def update_scene(self, data: mujoco.MjData) -> None:
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene)


def _check(h: Humanoid, qpos: np.ndarray, cfg: RenderConfig) -> np.ndarray:
    qpos = np.asarray(qpos, float)
    if qpos.ndim != 2 or len(qpos) == 0 or qpos.shape[1] != h.nq:
        raise InputError(None, f"qpos has shape {qpos.shape}, expected (T > 0, {h.nq})")
    bad = np.flatnonzero(~np.isfinite(qpos).all(axis=1))
    if len(bad):
        raise InputError(None, "qpos is not finite", frame=int(bad[0]))
    for name, (w, hh) in (("ego", cfg.ego_size), ("side", cfg.side_size)):
        if w < 16 or hh < 16 or w % 2 or hh % 2:
            raise InputError(None, f"{name} size {w}x{hh}: width and height must be even and at least 16")
    return qpos


def scene_for_take(humanoid: Humanoid, qpos: np.ndarray, family: str, seed: int,
                   config: RenderConfig | None = None) -> tuple[RenderConfig, mujoco.MjModel, dict]:
    """The scene :func:`render_take` renders ``qpos`` in: ``(config as used, model, info)``; the side
    camera's field is fitted to ``config.side_size``'s aspect ratio."""
    cfg = config or RenderConfig()
    side_cfg = replace(cfg.scene.side, aspect=cfg.side_size[0] / cfg.side_size[1], fps=cfg.fps)
    cfg = replace(cfg, scene=replace(cfg.scene, side=side_cfg))
    model, info = make_scene(humanoid.path, family, seed, np.asarray(qpos)[:, :3], cfg.scene)
    return cfg, model, info


def render_take(humanoid: Humanoid, qpos: np.ndarray, family: str, seed: int, ego_size: tuple[int, int] | None = None,
                side_size: tuple[int, int] | None = None, out_dir: str | Path | None = None,
                config: RenderConfig | None = None, name: str = "",
                on_frame: Callable[[int], None] | None = None, meta_extra: dict | None = None) -> dict:
    """Render one take in a scene of ``family`` built with ``seed`` around its root path.

    Args:
        humanoid: the humanoid the take was retargeted to (its MJCF file is the scene's base).
        qpos: poses at ``config.fps``. Shape: (T, nq)
        family: ``"lab"`` or ``"wild"``. seed: scene and augmentation seed (same seed => same frames).
        ego_size, side_size: (width, height); ``None``: ``config``'s (128x128 and 160x120 by default).
        out_dir: if given, the take's folder (see the module docstring), written atomically.
        on_frame: called with 1 after each rendered frame (progress bars).
        meta_extra: more entries for ``meta.json``.
    Returns:
        ``ego`` (T, H, W, 3) uint8, ``side`` (T, h, w, 3) uint8 or None, ``keypoints`` (T, K, 2) float32,
        ``visible`` (T, K) bool, ``side_pos`` (T, 3), ``side_xmat`` (T, 3, 3), ``meta`` (dict, as written),
        ``out_dir`` (str or None).
    """
    cfg = config or RenderConfig()
    cfg = replace(cfg, ego_size=tuple(ego_size or cfg.ego_size), side_size=tuple(side_size or cfg.side_size))
    h = humanoid
    qpos = _check(h, qpos, cfg)
    T = len(qpos)
    augment = (family == "wild") if cfg.augment is None else cfg.augment
    cfg, model, info = scene_for_take(h, qpos, family, seed, cfg)
    track = info.pop("side_track")
    data = mujoco.MjData(model)
    ego_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, EGO_CAMERA)
    side_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, SIDE_CAMERA)
    sources = keypoint_sources(model, h.body_by_role)
    rng = np.random.default_rng(derive_seed(seed, "camera-effects"))
    base_quat = model.cam_quat[ego_id].copy()
    jit = jitter_quats(rng, T, cfg.fps, cfg.effects) if augment else None
    aug = Augmenter(rng, cfg.effects, cfg.fps) if augment else None
    ego_focal = Pinhole(np.zeros(3), np.eye(3), float(model.cam_fovy[ego_id]), cfg.ego_size).focal
    outdoor = family == "wild"

    ego = np.empty((T, cfg.ego_size[1], cfg.ego_size[0], 3), np.uint8)
    side = np.empty((T, cfg.side_size[1], cfg.side_size[0], 3), np.uint8) if cfg.side else None
    kp_world = np.empty((T, len(KEYPOINT_NAMES), 3))
    side_pos, side_xmat = np.empty((T, 3)), np.empty((T, 3, 3))
    t_ego = t_side = 0.0
    with contextlib.ExitStack() as stack:
        r_ego = _CameraRenderer(model, cfg.ego_size, EGO_CAMERA, outdoor=outdoor)
        stack.callback(r_ego.close)
        r_side = None
        if cfg.side:
            r_side = _CameraRenderer(model, cfg.side_size, SIDE_CAMERA, outdoor=outdoor)
            stack.callback(r_side.close)
        prev_rot = None
        for t in range(T):
            data.qpos[:] = qpos[t]
            if jit is not None:
                model.cam_quat[ego_id] = quat_mul(base_quat, jit[t])
            model.cam_pos[side_id] = track[t]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            mujoco.mj_camlight(model, data)
            a = time.perf_counter()
            r_ego.update_scene(data)
            img = r_ego.render()
            if aug is not None:
                rot = data.cam_xmat[ego_id].reshape(3, 3).copy()
                img = aug.apply(img, t, prev_rot, rot, ego_focal)
                prev_rot = rot
            ego[t] = img
            b = time.perf_counter()
            if r_side is not None:
                r_side.update_scene(data)
                side[t] = r_side.render()
            t_ego, t_side = t_ego + b - a, t_side + time.perf_counter() - b
            kp_world[t] = keypoints_world(data, sources)
            side_pos[t], side_xmat[t] = data.cam_xpos[side_id], data.cam_xmat[side_id].reshape(3, 3)
            if on_frame is not None:
                on_frame(1)
        backend = r_ego.backend
    model.cam_quat[ego_id] = base_quat
    cam = Pinhole(side_pos, side_xmat, float(model.cam_fovy[side_id]), cfg.side_size)
    uv, depth = project(kp_world, cam)
    vis = visible(uv, depth, cfg.side_size)
    meta = {
        "format": "egopose-video", "version": 1, "take": name, "family": family, "seed": int(seed),
        "fps": cfg.fps, "num_frames": T, "augment": bool(augment), "backend": backend,
        "ego": {"camera": EGO_CAMERA, "size": list(cfg.ego_size), "fovy": float(model.cam_fovy[ego_id]),
                "focal_px": ego_focal},
        "side": {**info.pop("side_camera"), "size": list(cfg.side_size), "focal_px": cam.focal, "rendered": cfg.side},
        "keypoints": {"names": list(KEYPOINT_NAMES), "sources": {k: list(v) for k, v in KEYPOINT_SOURCES.items()},
                      "pixels": PIXEL_CONVENTION, "fraction_visible": float(vis.mean())},
        "scene": info,  # kinds, objects, lights, room, clearance and the SceneConfig used
        "effects": ({"config": asdict(cfg.effects),
                     "drawn": {"noise_sigma": aug.sigma, "gain_rgb": aug.gain.tolist(), "gamma": aug.gamma}}
                    if aug is not None else None),
        "ms_per_frame": {"ego": 1e3 * t_ego / T, "side": 1e3 * t_side / T if cfg.side else None},
        **(meta_extra or {}),
    }
    res = {"ego": ego, "side": side, "keypoints": uv.astype(np.float32), "visible": vis, "side_pos": side_pos,
           "side_xmat": side_xmat, "meta": meta, "out_dir": None}
    if out_dir is not None:
        res["out_dir"] = str(write_take(out_dir, res, cfg))
    return res


def write_take(out_dir: str | Path, res: dict, cfg: RenderConfig) -> Path:
    """Write :func:`render_take`'s result as a take folder, atomically (the whole folder at once)."""
    out_dir = Path(out_dir)
    fps = res["meta"]["fps"]
    with atomic_dir(out_dir) as tmp:
        np.save(tmp / "ego.npy", res["ego"])
        np.save(tmp / "keypoints.npy", res["keypoints"])
        np.save(tmp / "keypoints_visible.npy", res["visible"])
        np.savez(tmp / "side_camera.npz", pos=res["side_pos"], xmat=res["side_xmat"])
        files = ["ego.npy", "keypoints.npy", "keypoints_visible.npy", "side_camera.npz"]
        if cfg.mp4:
            write_mp4(tmp / "ego.mp4", res["ego"], fps)
            files.append("ego.mp4")
        if res["side"] is not None:
            if cfg.mp4:
                write_mp4(tmp / "side.mp4", res["side"], fps)
                files.append("side.mp4")
            if cfg.side_npy:
                np.save(tmp / "side.npy", res["side"])
                files.append("side.npy")
        write_json(tmp / "meta.json", {**res["meta"], "files": files + ["meta.json"]})
    return out_dir


def take_seed(seed: int, family: str, take: str, scene: int = 0) -> int:
    """The scene and camera-effects seed of scene ``scene`` of a take: scene 0's is the one every render
    before several scenes per take used (so existing videos stay valid), the others add ``scene-<k>``."""
    return derive_seed(seed, family, take) if scene == 0 else derive_seed(seed, family, take, f"scene-{scene}")


def _rendered(folder: Path, seed: int, num_frames: int) -> bool:
    """Whether ``folder`` already holds a complete render of a take with this seed and length."""
    import json

    try:
        m = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        return False
    return m.get("seed") == seed and m.get("num_frames") == num_frames and (folder / "ego.npy").exists()


def _render_job(args) -> str:
    dataset_path, name, family, seed, cfg, folder, humanoid_path, extra = args
    from egopose.data.dataset import Dataset

    h = Humanoid.load(humanoid_path)
    res = render_take(h, Dataset(dataset_path).take(name).qpos, family, seed, out_dir=folder, config=cfg, name=name,
                      meta_extra=extra)
    return res["out_dir"]


def render_dataset(dataset_path: str | Path, family: str, seed: int = 0, takes: Sequence[str] | None = None,
                   config: RenderConfig | None = None, out_root: str | Path | None = None,
                   progress: bool = True, humanoid: Humanoid | None = None, workers: int = 1,
                   resume: bool = False, scene: int = 0) -> list[Path]:
    """Render every take (or ``takes``) of a dataset into ``OUT_ROOT/<family>/<take>/``.

    ``out_root`` defaults to ``<dataset>/video``. Each take gets the seed ``take_seed(seed, family, take)``.
    ``scene`` >= 1: the takes' extra scene number ``scene`` of ``family`` (seed ``take_seed(..., scene)``)
    into ``OUT_ROOT/<family>-<scene>/<take>/``; ``meta.json`` records ``scene_index``.
    ``workers`` > 1 renders takes in that many processes (each its own GL context); ``resume`` skips takes
    already rendered with the same seed (a killed render goes on where it stopped). Returns the take
    folders. A take that fails leaves the folders already written complete and no partial one.
    """
    from egopose.data.dataset import Dataset, scene_family

    ds = Dataset(dataset_path)
    folder_family = scene_family(family, scene)
    names = list(takes) if takes else ds.take_names
    unknown = [n for n in names if n not in ds.take_names]
    if unknown:
        from egopose.data.dataset import name_list

        raise InputError(ds.path, f"no take {unknown[0]!r}; takes: {name_list(ds.take_names)}")
    if abs(ds.fps - (config or RenderConfig()).fps) > 1e-6:
        raise InputError(ds.path, f"dataset is at {ds.fps} fps but rendering is at {(config or RenderConfig()).fps}")
    h = humanoid or Humanoid.load()
    root = Path(out_root) if out_root is not None else ds.video_root
    cfg = config or RenderConfig()
    extra = {"base_seed": int(seed), "dataset": str(ds.path), **({"scene_index": scene} if scene else {})}
    jobs, out = [], []
    for n in names:
        folder = ds.video_dir(folder_family, n) if out_root is None else root / folder_family / n
        out.append(folder)
        s = take_seed(seed, family, n, scene)
        if resume and _rendered(folder, s, ds.entry(n)["num_frames"]):
            continue
        jobs.append((n, s, folder))
    total = sum(ds.entry(n)["num_frames"] for n, _, _ in jobs)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"render {folder_family}", unit="frame")
    try:
        if workers <= 1:
            for n, s, folder in jobs:
                if bar is not None:
                    bar.set_postfix_str(n)
                render_take(h, ds.take(n).qpos, family, s, out_dir=folder, config=cfg, name=n,
                            on_frame=None if bar is None else bar.update, meta_extra=extra)
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            hp = None if Path(h.path).name == "humanoid_cmu.xml" else h.path
            args = [(str(ds.path), n, family, s, cfg, folder, hp, extra) for n, s, folder in jobs]
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
                for (n, _, _), _done in zip(jobs, ex.map(_render_job, args)):
                    if bar is not None:
                        bar.update(ds.entry(n)["num_frames"])
    finally:
        if bar is not None:
            bar.close()
    return out
