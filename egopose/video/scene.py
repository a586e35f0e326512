"""Procedurally generated, seeded scenes around the humanoid, composed with ``mujoco.MjSpec``.

:func:`make_scene` loads the humanoid's MJCF into a spec, adds textures, materials, static geoms, lights
and the side camera to its world body, and compiles. Same ``(family, seed, path)`` => identical model.
The humanoid's bodies, joints, sites and cameras keep their ids (only world geoms are added), so a
take's ``qpos`` drives the scene model directly.

Families:

* ``lab`` (indoor, the MoCap set): a floor of wood planks, tiles, carpet or a MuJoCo checker in random
  colours; a room (walls of bricks, panels or plaster, a ceiling) enclosing the take's path, the side
  camera and a margin; tables, shelves, crates and pillars; one directional light and 0-2 spot lights.
* ``wild`` (outdoor, the in-the-wild test set): grass, earth or gravel ground; no walls; trees (trunk +
  canopy), rocks, poles and bushes; a gradient sky box, a sun from a random direction,
  more ambient light.

Objects keep ``clearance`` (1.5 m) between their footprint and every point of the root path, and stay out
of the side camera's view of the path. Everything is cheap to render: no shadows, no reflections, no
multisampling; geoms are visual only (no contacts).
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.video import textures
from egopose.video.camera import EGO_CAMERA, SIDE_CAMERA, SideCameraConfig, side_camera_track

FAMILIES = ("lab", "wild")


@dataclass(frozen=True)
class SceneConfig:
    clearance: float = 1.5            # m between any object and the root path
    band: float = 5.0                 # objects stand within clearance + band of the path (so they are seen)
    tex_size: int = 256               # texture resolution (pixels, power of two)
    room_margin: float = 3.0          # lab: walls this far beyond the path and the side camera
    room_height: float = 3.0
    lab_objects: tuple[int, int] = (10, 18)
    wild_objects: tuple[int, int] = (14, 26)
    objects_per_metre: float = 0.6    # more objects along long paths (capped at max_objects)
    max_objects: int = 60
    side: SideCameraConfig = field(default_factory=SideCameraConfig)


def derive_seed(seed: int, *keys: str) -> int:
    """A stable per-take seed from a base seed and names (CRC32, not Python's salted hash)."""
    return int(np.random.SeedSequence([int(seed)] + [zlib.crc32(k.encode()) for k in keys]).generate_state(1)[0])


def _path_array(path_xy) -> np.ndarray:
    if path_xy is None:
        return np.zeros((1, 3)) + [0, 0, 0.9]
    p = np.atleast_2d(np.asarray(path_xy, float))
    if p.ndim != 2 or p.shape[1] not in (2, 3) or not np.isfinite(p).all() or len(p) == 0:
        raise InputError(None, f"path_xy must be finite with shape (T, 2) or (T, 3), got {p.shape}")
    return p if p.shape[1] == 3 else np.concatenate([p, np.full((len(p), 1), 0.9)], axis=1)


def _seg_dist(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 2) to each segment a-b (S, 2) each. Shape: (N, S)"""
    ab = b - a
    t = np.clip(((pts[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12)[None], 0, 1)
    return np.linalg.norm(pts[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1)


class _Builder:
    def __init__(self, spec: mujoco.MjSpec, rng: np.random.Generator, cfg: SceneConfig):
        self.spec, self.rng, self.cfg = spec, rng, cfg
        self.n_tex = 0
        self.objects: list[dict] = []

    def material(self, kind: str, repeat: float | tuple[float, float] = 1.0, uniform: bool = True) -> str:
        """A material with a fresh procedural texture of ``kind`` (or ``checker``); returns its name."""
        self.n_tex += 1
        name = f"scene_{kind}_{self.n_tex}"
        n = self.cfg.tex_size
        if kind == "checker":
            c1 = self.rng.uniform(0.15, 0.9, 3)
            c2 = np.clip(c1 * self.rng.uniform(0.35, 0.6), 0, 1)
            self.spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D,
                                  builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=c1, rgb2=c2, width=n, height=n,
                                  mark=mujoco.mjtMark.mjMARK_RANDOM, random=0.02, markrgb=c1 * 0.7)
        else:
            img = textures.make_texture(kind, self.rng, n)
            t = self.spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=n, height=n, nchannel=3)
            t.data = img.tobytes()
        rep = (repeat, repeat) if np.isscalar(repeat) else repeat
        m = self.spec.add_material(name=name, reflectance=0, specular=0.1, shininess=0.1, texrepeat=rep,
                                   texuniform=uniform)
        m.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
        return name

    def geom(self, gtype, size, pos, material: str | None = None, rgba=None, yaw: float = 0.0, quat=None):
        q = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]) if quat is None else np.asarray(quat, float)
        g = self.spec.worldbody.add_geom(type=gtype, size=np.asarray(size, float), pos=np.asarray(pos, float),
                                         quat=q, contype=0, conaffinity=0, group=0)
        if material:
            g.material = material
        if rgba is not None:
            g.rgba = np.asarray(rgba, float)
        return g


# ---- placement -------------------------------------------------------------------------------------
def _place(b: _Builder, path: np.ndarray, cam: np.ndarray, radii: list[float], bounds=None) -> list[np.ndarray | None]:
    """Object centres (xy) for footprints of ``radii``: each at least clearance + radius from the path,
    off the side camera's lines of sight to the path (cam: (T, 3) per frame), inside ``bounds``
    (xmin, ymin, xmax, ymax), not overlapping; ``None`` for an object that found no place."""
    cfg, rng = b.cfg, b.rng
    P = np.unique(np.round(path[:, :2], 2), axis=0)  # every frame (1 cm grid): the clearance is exact
    step = max(1, len(path) // 200)
    view, cam_xy = path[::step, :2], cam[::step, :2]
    out, taken = [], []
    for r in radii:
        out.append(None)
        for _ in range(60):
            anchor = P[rng.integers(len(P))]
            ang = rng.uniform(0, 2 * np.pi)
            c = anchor + (cfg.clearance + r + rng.uniform(0.05, cfg.band)) * np.array([np.cos(ang), np.sin(ang)])
            if bounds is not None and not (bounds[0] + r < c[0] < bounds[2] - r
                                           and bounds[1] + r < c[1] < bounds[3] - r):
                continue
            if np.linalg.norm(P - c, axis=1).min() < cfg.clearance + r + 0.01:  # + the grid's rounding
                continue
            if _seg_dist(c[None], cam_xy, view).min() < r + 0.4:
                continue
            if any(np.linalg.norm(c - c2) < r + r2 + 0.2 for c2, r2 in taken):
                continue
            out[-1] = c
            taken.append((c, r))
            break
    return out


def _n_objects(b: _Builder, path: np.ndarray, lo_hi: tuple[int, int]) -> int:
    length = float(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum()) if len(path) > 1 else 0.0
    return int(min(b.cfg.max_objects, b.rng.integers(lo_hi[0], lo_hi[1] + 1) + b.cfg.objects_per_metre * length))


# ---- families ----------------------------------------------------------------------------------------
def _lab(b: _Builder, path: np.ndarray, cam: np.ndarray, floor) -> dict:
    rng, cfg, G = b.rng, b.cfg, mujoco.mjtGeom
    floor_kind = str(rng.choice(["wood", "tiles", "carpet", "checker"]))
    tile_m = rng.uniform(0.5, 1.2) if floor_kind == "checker" else rng.uniform(1.5, 3.0)  # metres per texture
    floor.material = b.material(floor_kind, repeat=1 / tile_m)
    pts = np.concatenate([path[:, :2], cam[:, :2]])
    lo, hi = pts.min(0) - cfg.room_margin, pts.max(0) + cfg.room_margin
    H, th = cfg.room_height, 0.1
    wall_kind = str(rng.choice(["bricks", "panels", "plaster"]))
    wall = b.material(wall_kind, repeat=1 / rng.uniform(1.5, 3.0))
    cx, cy = (lo + hi) / 2
    hx, hy = (hi - lo) / 2
    # a plane is drawn as a grid of quads (size[2] apart, capped at 200 x 200): a coarse grid is ~4 ms/frame
    # cheaper on a CPU rasteriser, and 1 m cells still light the spots well (lighting is per vertex)
    floor.pos, floor.size = [cx, cy, 0.0], [hx + 1.0, hy + 1.0, 1.0]
    for pos, size in (((cx, lo[1] - th, H / 2), (hx + 2 * th, th, H / 2)),
                      ((cx, hi[1] + th, H / 2), (hx + 2 * th, th, H / 2)),
                      ((lo[0] - th, cy, H / 2), (th, hy, H / 2)), ((hi[0] + th, cy, H / 2), (th, hy, H / 2))):
        b.geom(G.mjGEOM_BOX, size, pos, wall)
    b.geom(G.mjGEOM_BOX, (hx + 2 * th, hy + 2 * th, th), (cx, cy, H + th), b.material("plaster", repeat=0.5))
    kinds = rng.choice(["table", "shelf", "crate", "pillar"], size=_n_objects(b, path, cfg.lab_objects),
                       p=[0.3, 0.2, 0.35, 0.15])
    dims = {"table": lambda: (rng.uniform(0.5, 1.0), rng.uniform(0.35, 0.6), rng.uniform(0.35, 0.45)),
            "shelf": lambda: (rng.uniform(0.4, 0.9), rng.uniform(0.15, 0.25), rng.uniform(0.7, 1.1)),
            "crate": lambda: (rng.uniform(0.15, 0.45), rng.uniform(0.15, 0.45), rng.uniform(0.15, 0.45)),
            "pillar": lambda: (rng.uniform(0.12, 0.3), 0.0, H / 2)}
    sizes = [dims[k]() for k in kinds]
    radii = [float(np.hypot(s[0], s[1])) if k != "pillar" else s[0] for k, s in zip(kinds, sizes)]
    centres = _place(b, path, cam, radii, (lo[0], lo[1], hi[0], hi[1]))
    mats = [b.material(str(k), repeat=1.5) for k in rng.choice(["wood", "panels", "plaster", "tiles"], size=4)]
    for k, s, r, c in zip(kinds, sizes, radii, centres):
        if c is None:
            continue
        yaw, mat = rng.uniform(0, np.pi), mats[rng.integers(len(mats))]
        if k == "table":
            b.geom(G.mjGEOM_BOX, (s[0], s[1], 0.025), (*c, 2 * s[2]), mat, yaw=yaw)
            R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
            for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                leg = c + R @ (np.array([sx * (s[0] - 0.05), sy * (s[1] - 0.05)]))
                b.geom(G.mjGEOM_BOX, (0.025, 0.025, s[2]), (*leg, s[2]), mat, yaw=yaw)
        elif k == "pillar":
            b.geom(G.mjGEOM_CYLINDER, (s[0], H / 2), (*c, H / 2), mat)
        else:
            b.geom(G.mjGEOM_BOX, s, (*c, s[2]), mat, yaw=yaw)
        b.objects.append({"kind": str(k), "xy": [float(c[0]), float(c[1])], "radius": r})
    return {"floor": floor_kind, "walls": wall_kind, "room": [*map(float, lo), *map(float, hi)], "height": H}


def _wild(b: _Builder, path: np.ndarray, cam: np.ndarray, floor) -> dict:
    rng, cfg, G = b.rng, b.cfg, mujoco.mjtGeom
    ground = str(rng.choice(["grass", "grass", "earth", "gravel"]))
    floor.material = b.material(ground, repeat=1 / rng.uniform(2.0, 4.0))
    floor.size = [200.0, 200.0, 10.0]  # centred on the path; coarse render grid (see _lab)
    floor.pos = [*path[:, :2].mean(0), 0.0]
    sky = b.spec.add_texture(name="scene_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                             builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=64, height=64 * 6,
                             rgb1=np.clip([0.35, 0.55, 0.85] + rng.uniform(-0.1, 0.1, 3), 0, 1),
                             rgb2=np.clip([0.85, 0.88, 0.9] + rng.uniform(-0.08, 0.05, 3), 0, 1))
    kinds = rng.choice(["tree", "rock", "pole", "bush"], size=_n_objects(b, path, cfg.wild_objects),
                       p=[0.4, 0.25, 0.15, 0.2])
    dims = {"tree": lambda: (rng.uniform(0.08, 0.2), rng.uniform(1.5, 3.5), rng.uniform(0.7, 1.5)),
            "rock": lambda: (rng.uniform(0.2, 0.7), rng.uniform(0.2, 0.6), rng.uniform(0.1, 0.4)),
            "pole": lambda: (rng.uniform(0.03, 0.07), rng.uniform(1.5, 3.0), 0.0),
            "bush": lambda: (rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7), rng.uniform(0.25, 0.5))}
    sizes = [dims[k]() for k in kinds]
    radii = [s[2] if k == "tree" else (max(s[0], s[1]) if k in ("rock", "bush") else s[0])
             for k, s in zip(kinds, sizes)]
    centres = _place(b, path, cam, radii)
    mat = {k: b.material(k, repeat=2.0) for k in ("bark", "foliage", "rock")}
    pole_rgba = np.append(rng.uniform(0.3, 0.9, 3), 1)
    for k, s, r, c in zip(kinds, sizes, radii, centres):
        if c is None:
            continue
        if k == "tree":
            b.geom(G.mjGEOM_CYLINDER, (s[0], s[1] / 2), (*c, s[1] / 2), mat["bark"])
            b.geom(G.mjGEOM_ELLIPSOID, (s[2], s[2], s[2] * rng.uniform(0.8, 1.4)), (*c, s[1] + 0.6 * s[2]),
                   mat["foliage"])
        elif k == "rock":
            ax = rng.normal(size=3)
            ax /= np.linalg.norm(ax)
            a = rng.uniform(0, np.pi)
            b.geom(G.mjGEOM_ELLIPSOID, s, (*c, 0.3 * s[2]), mat["rock"], quat=[np.cos(a / 2), *(ax * np.sin(a / 2))])
        elif k == "pole":
            b.geom(G.mjGEOM_CYLINDER, (s[0], s[1] / 2), (*c, s[1] / 2), rgba=pole_rgba)
        else:
            b.geom(G.mjGEOM_ELLIPSOID, s, (*c, 0.6 * s[2]), mat["foliage"], yaw=rng.uniform(0, np.pi))
        b.objects.append({"kind": str(k), "xy": [float(c[0]), float(c[1])], "radius": float(r)})
    return {"floor": ground, "walls": None, "sky": sky.name}


def _lights(b: _Builder, family: str, info: dict, sun) -> list[dict]:
    rng, spec = b.rng, b.spec
    hl = spec.visual.headlight
    out = []
    if family == "lab":
        az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(35, 70))  # low enough to light the walls
        col = np.clip(rng.uniform(0.5, 0.8) * (1 + rng.uniform(-0.12, 0.12, 3)), 0, 1)
        hl.ambient, hl.diffuse, hl.specular = [rng.uniform(0.28, 0.4)] * 3, [rng.uniform(0.1, 0.2)] * 3, [0.0] * 3
        lo, hi = np.array(info["room"][:2]), np.array(info["room"][2:])
        for i in range(int(rng.integers(0, 3))):
            p = rng.uniform(lo, hi)
            lc = np.clip(rng.uniform(0.3, 0.6) * (1 + rng.uniform(-0.15, 0.15, 3)), 0, 1)
            spec.worldbody.add_light(name=f"scene_spot{i}", pos=[p[0], p[1], info["height"] - 0.1], dir=[0, 0, -1],
                                     diffuse=lc, specular=[0.0] * 3, cutoff=80, exponent=2, castshadow=False,
                                     type=mujoco.mjtLightType.mjLIGHT_SPOT)
            out.append({"type": "spot", "pos": [float(p[0]), float(p[1]), info["height"] - 0.1],
                        "diffuse": lc.tolist()})
    else:
        az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(30, 70))
        col = np.clip(rng.uniform(0.6, 0.9) * np.array([1.0, 0.95, 0.85]) * (1 + rng.uniform(-0.05, 0.05, 3)), 0, 1)
        hl.ambient, hl.diffuse, hl.specular = [rng.uniform(0.38, 0.5)] * 3, [rng.uniform(0.03, 0.08)] * 3, [0.0] * 3
    d = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    sun.dir, sun.diffuse, sun.specular, sun.castshadow = d, col, [0.0] * 3, False
    sun.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    return [{"type": "directional", "dir": d.tolist(), "diffuse": col.tolist()}] + out


def make_scene(humanoid_xml_path: str | Path, family: str, seed: int, path_xy: np.ndarray | None = None,
               config: SceneConfig | None = None) -> tuple[mujoco.MjModel, dict]:
    """Compose and compile a scene around the humanoid.

    Args:
        humanoid_xml_path: the humanoid MJCF (with a floor geom named ``floor``, a light, an
            ``egocentric`` camera).
        family: ``"lab"`` or ``"wild"``.
        seed: scene seed; the same arguments give an identical model.
        path_xy: the take's root path, shape (T, 2) or (T, 3) (z sets the side camera's look-at height);
            ``None``: a take standing at the origin.
    Returns:
        ``(model, info)``: the compiled model (with cameras ``egocentric`` and ``side``) and a JSON-able
        dict: family, seed, floor/wall/ground kinds, objects (kind, xy, footprint radius), lights, the side
        camera (mode ``fixed`` or ``track``, first position, axes), the room bounds (lab), ``min_clearance``
        (object footprint to path, m), and -- the one entry that is not JSON -- ``side_track``: the side
        camera's world position per frame, shape (T, 3) (set ``model.cam_pos`` of camera ``side`` to it).
    """
    if family not in FAMILIES:
        raise InputError(None, f"unknown scene family {family!r}; choose one of {', '.join(FAMILIES)}")
    cfg = config or SceneConfig()
    path = _path_array(path_xy)
    rng = np.random.default_rng(int(seed))
    try:
        spec = mujoco.MjSpec.from_file(str(humanoid_xml_path))
    except (ValueError, OSError) as e:
        raise InputError(humanoid_xml_path, f"MuJoCo cannot load it: {e}") from None
    floor = next((g for g in spec.geoms if g.name == "floor"), None)
    if floor is None:
        floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[50, 50, 0.1])
    if not any(c.name == EGO_CAMERA for c in spec.cameras):
        raise InputError(humanoid_xml_path, f"the humanoid has no {EGO_CAMERA!r} camera")
    sun = spec.lights[0] if len(spec.lights) else spec.worldbody.add_light(name="sun")
    side = int(rng.choice([-1, 1]))
    cam_track, xyaxes, cam_mode = side_camera_track(path, cfg.side, side)
    b = _Builder(spec, rng, cfg)
    info = (_lab if family == "lab" else _wild)(b, path, cam_track, floor)
    info["lights"] = _lights(b, family, info, sun)
    x, y = xyaxes[:3], xyaxes[3:]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([x, y, np.cross(x, y)], axis=1).ravel())
    spec.worldbody.add_camera(name=SIDE_CAMERA, pos=cam_track[0], quat=quat, fovy=cfg.side.fovy)
    q = spec.visual.quality
    q.shadowsize, q.offsamples = 0, 0
    try:
        model = spec.compile()
    except ValueError as e:  # a bug here, not the user's input
        raise RuntimeError(f"scene does not compile: {e}") from e
    model.vis.map.znear = 0.05 / model.stat.extent  # metres: near enough for hands before the face
    model.vis.map.zfar = 300.0 / model.stat.extent
    P = path[:, :2]
    clear = [float(np.linalg.norm(P - o["xy"], axis=1).min() - o["radius"]) for o in b.objects]
    info.update(family=family, seed=int(seed), objects=b.objects, min_clearance=min(clear) if clear else None,
                side_camera={"mode": cam_mode, "pos": cam_track[0].tolist(), "xyaxes": xyaxes.tolist(),
                             "fovy": cfg.side.fovy, "side": side},
                side_track=cam_track,
                config=asdict(cfg))
    return model, info
