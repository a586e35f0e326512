"""Cameras: the head-mounted egocentric camera, the side-view camera, pinhole projection, 2D keypoints
and the in-the-wild camera augmentations.

**Egocentric camera.** The humanoid's own ``egocentric`` camera (fixed to the ``head`` body at the
``head_camera_mount`` site, in front of the face at eye level): vertical field of view 100 degrees (a
GoPro-like wide lens), looking along the head's forward axis tilted 20 degrees down. The camera sits
inside the head's sphere, which back-face culling leaves invisible; the hands, arms and legs are seen.

**Side camera.** On one side of the take's main direction of travel (the principal axis of its root xy
path), at ``height`` (1 m), looking perpendicular to that axis towards the mean root height. Fixed in the
world, ``distance`` (4 m) from the mean root position, or farther when the path along its main axis would
not fit the horizontal field of view; when that would be farther than ``max_fixed_distance`` (8 m, the
person would be a few pixels tall) it *tracks* instead: it keeps 4 m from the smoothed root position with
a constant orientation, so every frame is still a side view (:func:`side_camera_track`).

**Projection** (:func:`project`) matches MuJoCo's rendering: a pinhole with MuJoCo's camera frame
(x right, y up, looking along -z), vertical field of view ``fovy``, square pixels, focal length
``f = H / (2 tan(fovy / 2))`` pixels. Pixel coordinates follow OpenCV: ``(u, v)`` = (column, row) with
the centre of the top-left pixel at (0, 0), so ``u = W/2 - 0.5 + f x/(-z)``, ``v = H/2 - 0.5 - f y/(-z)``.

**Keypoints** (:data:`KEYPOINT_NAMES`, the first 15 of OpenPose BODY_25 in its order), mapped to the
humanoid by roles (the builder places each body's frame at its joint):
nose = site ``head_camera_mount`` (front of the face, eye level); neck = origin of the first ``neck`` body
(base of the neck, between the shoulders); shoulder / elbow / wrist = origins of ``upperarm`` /
``forearm`` / ``hand``; hip / knee / ankle = origins of ``thigh`` / ``shin`` / ``foot``; mid_hip = mean of
the two hips. Occlusion is not modelled; ``visible`` only says "in front of the camera and inside the image".
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

KEYPOINT_NAMES = ("nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist",
                  "mid_hip", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle")
#: keypoint -> humanoid roles whose body origins are averaged ("site:NAME" for a site)
KEYPOINT_SOURCES = {
    "nose": ("site:head_camera_mount",), "neck": ("neck",),
    "r_shoulder": ("upperarm_r",), "r_elbow": ("forearm_r",), "r_wrist": ("hand_r",),
    "l_shoulder": ("upperarm_l",), "l_elbow": ("forearm_l",), "l_wrist": ("hand_l",),
    "mid_hip": ("thigh_l", "thigh_r"), "r_hip": ("thigh_r",), "r_knee": ("shin_r",), "r_ankle": ("foot_r",),
    "l_hip": ("thigh_l",), "l_knee": ("shin_l",), "l_ankle": ("foot_l",)}
EGO_CAMERA = "egocentric"
SIDE_CAMERA = "side"


@dataclass(frozen=True)
class SideCameraConfig:
    distance: float = 4.0       # m from the mean root position (minimum)
    height: float = 1.0         # m above the floor
    fovy: float = 45.0          # degrees, vertical
    aspect: float = 4 / 3       # width / height of the side images (for fitting the path)
    margin: float = 1.0         # m kept free at both ends of the path inside the field of view
    max_fixed_distance: float = 8.0  # farther than this, the camera tracks the walker instead
    smooth_s: float = 1.0       # tracking: moving-average window of the root path (s)
    fps: float = 30.0


@dataclass(frozen=True)
class Pinhole:
    """A pinhole camera. pos: (3,) or (T, 3); xmat: (3, 3) or (T, 3, 3), columns = camera x, y, z axes in
    world coordinates (MuJoCo's ``cam_xmat``); fovy in degrees; size = (width, height) pixels."""
    pos: np.ndarray
    xmat: np.ndarray
    fovy: float
    size: tuple[int, int]

    @property
    def focal(self) -> float:
        return self.size[1] / (2.0 * np.tan(np.deg2rad(self.fovy) / 2.0))

    def to_json(self) -> dict:
        return {"pos": np.asarray(self.pos).tolist(), "xmat": np.asarray(self.xmat).tolist(), "fovy": self.fovy,
                "size": list(self.size), "focal_px": self.focal}


def project(points_world: np.ndarray, cam: Pinhole) -> tuple[np.ndarray, np.ndarray]:
    """Project world points through ``cam``.

    Args:
        points_world: Shape: (T, K, 3) (or (K, 3)).
    Returns:
        ``(uv, depth)``: pixel coordinates (OpenCV convention, see the module docstring), shape (T, K, 2),
        and depth along the viewing axis in metres (negative behind the camera), shape (T, K).
    """
    p = np.asarray(points_world, float)
    pos = np.asarray(cam.pos, float)
    R = np.asarray(cam.xmat, float).reshape(*pos.shape[:-1], 3, 3)
    if pos.ndim == 2:  # per-frame camera
        rel = p - pos[:, None, :]
        local = np.einsum("tkj,tji->tki", rel, R)
    else:
        local = (p - pos) @ R
    depth = -local[..., 2]
    safe = np.where(np.abs(depth) < 1e-9, 1e-9, depth)
    W, H = cam.size
    f = cam.focal
    uv = np.stack([W / 2 - 0.5 + f * local[..., 0] / safe, H / 2 - 0.5 - f * local[..., 1] / safe], axis=-1)
    return uv, depth


def visible(uv: np.ndarray, depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """In front of the camera and inside the image. Shape: like ``depth``, bool"""
    W, H = size
    return (depth > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] < W - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < H - 0.5)


def camera_of(model: mujoco.MjModel, data: mujoco.MjData, name: str, size: tuple[int, int]) -> Pinhole:
    """The current pose of the model's camera ``name`` (after ``mj_camlight``) as a :class:`Pinhole`."""
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if i < 0:
        raise KeyError(f"no camera {name!r}")
    return Pinhole(data.cam_xpos[i].copy(), data.cam_xmat[i].reshape(3, 3).copy(), float(model.cam_fovy[i]), size)


# ---- side camera -------------------------------------------------------------------------------------
def side_camera_track(path: np.ndarray, cfg: SideCameraConfig, side: int = 1) -> tuple[np.ndarray, np.ndarray, str]:
    """Positions and (constant) axes of the side camera for a root path.

    ``fixed`` when the path fits at a distance of at most ``cfg.max_fixed_distance``; otherwise
    ``track``: the camera keeps ``cfg.distance`` from the root's smoothed position (moving average over
    ``cfg.smooth_s``), always on the same side and with the same orientation, like a dolly beside a walker.

    Args:
        path: root positions, shape (T, 2) or (T, 3) (xy used; z, when given, sets the look-at height).
        side: +1 or -1, which side of the main direction of travel.
    Returns:
        ``(pos (T, 3), xyaxes (6,), mode)``: world positions per frame (all equal when fixed), the camera's
        x and y axes in world (MuJoCo's ``xyaxes``), and ``"fixed"`` or ``"track"``.
    """
    path = np.atleast_2d(np.asarray(path, float))
    xy = path[:, :2]
    mean = xy.mean(axis=0)
    look_z = float(path[:, 2].mean()) if path.shape[1] > 2 else 0.9
    c = xy - mean
    main = np.array([1.0, 0.0])
    if len(xy) > 1 and np.abs(c).max() > 1e-3:
        main = np.linalg.svd(c, full_matrices=False)[2][0]
    perp = np.array([-main[1], main[0]]) * (1 if side >= 0 else -1)
    along, across = c @ main, c @ perp
    half_w = np.arctan(np.tan(np.deg2rad(cfg.fovy) / 2) * cfg.aspect)
    dist = max(cfg.distance, (np.abs(along).max() + cfg.margin) / np.tan(half_w)) + max(0.0, float(across.max()))
    if dist <= cfg.max_fixed_distance:
        mode, centre, d = "fixed", np.broadcast_to(mean, xy.shape), dist
    else:
        k = max(1, int(round(cfg.smooth_s * cfg.fps)))
        pad = np.pad(xy, ((k // 2, k - 1 - k // 2), (0, 0)), mode="edge")
        kern = np.ones(k) / k
        centre = np.stack([np.convolve(pad[:, i], kern, mode="valid") for i in range(2)], axis=1)
        mode, d = "track", cfg.distance
    pos = np.concatenate([centre + perp * d, np.full((len(xy), 1), cfg.height)], axis=1)
    fwd = np.array([-perp[0] * d, -perp[1] * d, look_z - cfg.height])
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return pos, np.concatenate([x, np.cross(x, fwd)]), mode


# ---- keypoints -------------------------------------------------------------------------------------------
def keypoint_sources(model: mujoco.MjModel, body_by_role: dict[str, str]) -> list[tuple[str, list[int]]]:
    """Resolve :data:`KEYPOINT_SOURCES` on ``model``: per keypoint ``("body" | "site", ids)``."""
    out = []
    for name in KEYPOINT_NAMES:
        src = KEYPOINT_SOURCES[name]
        if src[0].startswith("site:"):
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, src[0][5:])
            if i < 0:
                raise KeyError(f"keypoint {name}: no site {src[0][5:]!r}")
            out.append(("site", [i]))
            continue
        ids = []
        for role in src:
            if role == "neck":
                necks = sorted((r for r in body_by_role if r.startswith("neck")), key=lambda r: r.split(":")[-1])
                if not necks:
                    raise KeyError(f"keypoint {name}: the humanoid has no neck body")
                role = necks[0]
            ids.append(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_by_role[role]))
        out.append(("body", ids))
    return out


def keypoints_world(data: mujoco.MjData, sources: list[tuple[str, list[int]]]) -> np.ndarray:
    """World positions of the keypoints after ``mj_kinematics``. Shape: (K, 3)"""
    return np.array([(data.site_xpos if kind == "site" else data.xpos)[ids].mean(axis=0) for kind, ids in sources])


# ---- in-the-wild augmentations ------------------------------------------------------------------------
@dataclass(frozen=True)
class AugmentConfig:
    """Camera effects of the wild family (applied at render time, seeded)."""
    jitter_deg: float = 2.0                       # RMS mounting wobble per axis (smooth over time)
    jitter_hz: tuple[float, float] = (0.3, 2.5)   # frequency range of the wobble's sinusoids
    blur_exposure: float = 0.5                    # exposure time as a fraction of the frame interval
    blur_max_px: int = 9                          # longest motion-blur streak
    noise_sigma: tuple[float, float] = (2.0, 6.0)  # Gaussian pixel noise std range (8-bit levels)
    gain: tuple[float, float] = (0.75, 1.25)      # exposure gain range
    white_balance: float = 0.08                   # per-channel gain +- this
    gamma: tuple[float, float] = (0.8, 1.1)
    flicker: float = 0.05                         # slow exposure drift amplitude (fraction)


def jitter_quats(rng: np.random.Generator, T: int, fps: float, cfg: AugmentConfig) -> np.ndarray:
    """Smooth small rotations (sums of 3 sinusoids per axis, RMS ``jitter_deg``), w-first. Shape: (T, 4)"""
    t = np.arange(T) / fps
    ang = np.zeros((T, 3))
    for a in range(3):
        f = rng.uniform(*cfg.jitter_hz, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        ang[:, a] = np.sin(2 * np.pi * f[None] * t[:, None] + ph[None]).sum(axis=1) * np.sqrt(2 / 3)
    rv = np.deg2rad(cfg.jitter_deg) * ang
    th = np.linalg.norm(rv, axis=1, keepdims=True)
    axis = rv / np.maximum(th, 1e-12)
    return np.concatenate([np.cos(th / 2), axis * np.sin(th / 2)], axis=1)


@dataclass
class Augmenter:
    """Per-take camera effects; call :meth:`apply` frame by frame (frame-to-frame state: exposure drift)."""
    rng: np.random.Generator
    cfg: AugmentConfig
    fps: float

    def __post_init__(self):
        c, r = self.cfg, self.rng
        self.sigma = r.uniform(*c.noise_sigma)
        self.gain = r.uniform(*c.gain) * (1 + r.uniform(-c.white_balance, c.white_balance, 3))
        self.gamma = r.uniform(*c.gamma)
        self.flick_f, self.flick_ph = r.uniform(0.05, 0.3), r.uniform(0, 2 * np.pi)

    def apply(self, img: np.ndarray, t: int, rot_prev: np.ndarray | None, rot: np.ndarray, focal: float) -> np.ndarray:
        """Motion blur from the camera's rotation since the previous frame, exposure/colour shift, noise.

        Args:
            img: Shape: (H, W, 3) uint8. rot_prev, rot: camera ``xmat`` (3, 3) at t-1 and t.
        Returns:
            Shape: (H, W, 3) uint8
        """
        import cv2

        out = img
        if rot_prev is not None:
            rel = rot_prev.T @ rot  # rotation in the camera frame
            rv = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]) / 2
            # yaw (about camera y) streaks horizontally, pitch (about x) vertically
            d = focal * self.cfg.blur_exposure * np.array([rv[1], rv[0]])
            length = float(np.linalg.norm(d))
            if length >= 1.0:
                n = int(min(self.cfg.blur_max_px, round(length))) | 1
                k = np.zeros((n, n), np.float32)
                c = n // 2
                u = d / length
                for s in np.linspace(-c, c, 2 * n):
                    k[int(round(c + s * u[1])), int(round(c + s * u[0]))] = 1
                out = cv2.filter2D(out, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)
        drift = 1 + self.cfg.flicker * np.sin(2 * np.pi * self.flick_f * t / self.fps + self.flick_ph)
        levels = np.arange(256, dtype=np.float32)[:, None] / 255.0  # per-channel exposure + gamma as a table
        lut = np.clip(255.0 * np.clip(levels * (self.gain * drift)[None], 0, 1) ** self.gamma + 0.5, 0, 255)
        out = cv2.LUT(np.ascontiguousarray(out), lut.astype(np.uint8).reshape(1, 256, 3))
        noise = self.rng.standard_normal(out.shape, dtype=np.float32) * self.sigma
        return np.clip(out + noise + 0.5, 0, 255).astype(np.uint8)
