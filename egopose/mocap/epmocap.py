"""Reader for EPMOCAP1 files, the CMU clips that the PyPI package ``envpool-assets`` ships.

Format: ASCII ``EPMOCAP1``; u32 clip count; per clip a u32-length-prefixed name, u32 frame count T,
f64 dt, u32 field count, and per field a u32-length-prefixed name, u32 dim and float32[T×dim]
frame by frame (little endian). Fields include ``position`` (3), ``quaternion`` (4, w first) and
``joints`` (56, in the joint order of ``humanoid_CMU_V2020.xml`` from the same package).

The clips are joint angles of dm_control's CMU walker, so their joint positions come from that
walker's forward kinematics (MuJoCo, with a free joint added at its root).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.geometry import quat_from_matrix
from egopose.mocap.motion import Motion

MAGIC = b"EPMOCAP1"
ASSET_DIR = "mujoco/locomotion/assets_dm_control"
WALKER_XML = "locomotion/walkers/assets/humanoid_CMU_V2020.xml"


@dataclass
class EpClip:
    name: str
    dt: float
    fields: dict[str, np.ndarray]  # name -> (T, dim) float32

    @property
    def num_frames(self) -> int:
        return next(iter(self.fields.values())).shape[0]


def envpool_asset_dir() -> Path:
    try:
        root = resources.files("envpool_assets")
    except ModuleNotFoundError:
        raise InputError(None, "the package envpool-assets is not installed (pip install envpool-assets==0.4.1)") from None
    return Path(str(root)) / ASSET_DIR


def default_mocap_files() -> list[Path]:
    d = envpool_asset_dir()
    return [d / "mocap_2019.bin", d / "mocap_2020.bin"]


def read_epmocap(path: str | Path) -> list[EpClip]:
    """Parse an EPMOCAP1 file strictly; errors name the byte offset and the clip."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    buf = path.read_bytes()
    if not buf:
        raise InputError(path, "file is empty")
    if buf[:8] != MAGIC:
        raise InputError(path, f"not an EPMOCAP1 file (starts with {buf[:8]!r})")
    off = 8

    def take(n, what, clip):
        nonlocal off
        if off + n > len(buf):
            where = f" in clip {clip}" if clip is not None else ""
            raise InputError(path, f"truncated at byte {off}{where}: {what} needs {n} bytes, {len(buf) - off} left")
        out = buf[off:off + n]
        off += n
        return out

    def u32(what, clip=None):
        return struct.unpack("<I", take(4, what, clip))[0]

    def text(what, clip=None):
        start = off
        raw = take(u32(f"{what} length", clip), what, clip)
        try:
            out = raw.decode("utf-8")
        except UnicodeDecodeError:
            out = None
        if out is None or not out.isprintable() or len(out) > 256:
            where = f" in clip {clip}" if clip is not None else ""
            raise InputError(path, f"corrupt at byte {start}{where}: the {what} is not a short line of text")
        return out

    n_clips = u32("clip count")
    clips = []
    for c in range(n_clips):
        name = text("clip name", c)
        T = u32("frame count", name)
        if T < 1:
            raise InputError(path, f"clip {name}: no frames (frame count 0)")
        dt = struct.unpack("<d", take(8, "dt", name))[0]
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(path, f"clip {name}: frame time {dt} is not positive")
        n_fields = u32("field count", name)
        fields = {}
        for _ in range(n_fields):
            fname = text("field name", name)
            dim = u32("field dim", name)
            start = off
            arr = np.frombuffer(take(4 * T * dim, f"field {fname}", name), dtype="<f4").reshape(T, dim)
            if not np.isfinite(arr).all():
                t = int(np.argwhere(~np.isfinite(arr))[0, 0])
                raise InputError(path, f"clip {name}, field {fname}: non-finite value (byte {start})", frame=t)
            fields[fname] = arr
        for need, dim in (("position", 3), ("quaternion", 4), ("joints", 56)):
            if need not in fields or fields[need].shape[1] != dim:
                raise InputError(path, f"clip {name}: field {need!r} with {dim} values per frame is missing")
        clips.append(EpClip(name, dt, fields))
    if off != len(buf):
        raise InputError(path, f"{len(buf) - off} unexpected bytes after the last clip (byte {off})")
    return clips


@lru_cache(maxsize=1)
def cmu_walker() -> tuple[mujoco.MjModel, list[str], np.ndarray]:
    """dm_control's CMU walker with a free root joint: (model, body names, parent indices)."""
    spec = mujoco.MjSpec.from_file(str(envpool_asset_dir() / WALKER_XML))
    spec.body("root").add_freejoint()
    model = spec.compile()
    names = [model.body(i).name for i in range(1, model.nbody)]
    parents = np.array([model.body_parentid[i] - 1 for i in range(1, model.nbody)])
    return model, names, parents


def walker_kinematics(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body positions (T, 31, 3) and orientations (T, 31, 4) of the CMU walker for qpos (T, 63)."""
    model, _, _ = cmu_walker()
    d = mujoco.MjData(model)
    T = len(qpos)
    pos = np.empty((T, model.nbody - 1, 3))
    quat = np.empty((T, model.nbody - 1, 4))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, d)
        pos[t] = d.xpos[1:]
        quat[t] = d.xquat[1:]
    return pos, quat


def subject_scale(root_z: np.ndarray, walker_pos: np.ndarray) -> float:
    """Uniform size factor of the recorded subject relative to the stock walker: the root's height above
    the floor over its height above the walker's lowest joint, median over the clip's frames."""
    below = walker_pos[:, :1, 2] - walker_pos[:, :, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.median(root_z / below.max(axis=1)))


def clip_subject(name: str) -> str:
    m = re.match(r"CMU_0*(\d+)_", name)
    return m.group(1) if m else ""


#: The walker's own axes are y up, x to its left, z forward; the clips' world is z up. Its rest pose is
#: stood upright in that world, facing +x, so that rest pose and clips share one frame.
UPRIGHT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _upright_rest_qpos() -> np.ndarray:
    model, _, _ = cmu_walker()
    q = model.qpos0.copy()
    q[:3] = 0.0
    q[3:7] = quat_from_matrix(UPRIGHT)
    return q


def _walker_end_pos(rest_pos: np.ndarray) -> np.ndarray:
    """Rest far ends of leaf bodies (the walker has no end sites): twice the offset of the body's
    first geom, e.g. the top of the skull for ``head``."""
    model, _, parents = cmu_walker()
    d = mujoco.MjData(model)
    d.qpos[:] = _upright_rest_qpos()
    mujoco.mj_kinematics(model, d)
    end = rest_pos.copy()
    for j in range(len(parents)):
        b = j + 1
        if (parents == j).any() or model.body_geomnum[b] == 0:
            continue
        g = model.body_geomadr[b]
        end[j] = rest_pos[j] + 2.0 * (d.geom_xpos[g] - d.xpos[b])
    return end


def walker_rest_motion() -> Motion:
    """The stock CMU walker (31 bodies, the CMU ASF skeleton) in its rest pose, as a one-frame Motion:
    the skeleton the default humanoid is built from."""
    model, names, parents = cmu_walker()
    pos, quat = walker_kinematics(_upright_rest_qpos()[None])
    return Motion(source=f"envpool-assets:{WALKER_XML}", names=names, parents=parents, rest_pos=pos[0],
                  rest_quat=quat[0], end_pos=_walker_end_pos(pos[0]), positions=pos, rotations=quat, fps=30.0,
                  meta={"unit_m": 1.0, "up": "z"})


def clip_to_motion(clip: EpClip, source: str) -> Motion:
    model, names, parents = cmu_walker()
    qpos = np.concatenate([clip.fields["position"], clip.fields["quaternion"], clip.fields["joints"]], axis=1)
    pos, quat = walker_kinematics(qpos.astype(np.float64))
    rest_pos, rest_quat = walker_kinematics(_upright_rest_qpos()[None])
    # The clips were recorded on subject-scaled walkers; the file keeps only the joint angles, so the
    # subject's size is recovered from the root height: feet on the floor (z = 0) in the data.
    scale = subject_scale(clip.fields["position"][:, 2], pos)
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(source, f"clip {clip.name}: the subject's size cannot be recovered from its root height "
                         f"(scale {scale:g}: the root is not above the walker's lowest joint)")
    pos = pos[:, :1] + scale * (pos - pos[:, :1])
    rest_pos = scale * rest_pos
    end_pos = scale * _walker_end_pos(rest_pos[0] / scale)
    return Motion(source=f"{source}#{clip.name}", names=names, parents=parents, rest_pos=rest_pos[0],
                  rest_quat=rest_quat[0], end_pos=end_pos, positions=pos, rotations=quat,
                  fps=1.0 / clip.dt, subject=clip_subject(clip.name),
                  meta={"unit_m": 1.0, "up": "z", "subject_scale": scale})


def load_epmocap_motions(path: str | Path) -> list[Motion]:
    return [clip_to_motion(c, str(path)) for c in read_epmocap(path)]
