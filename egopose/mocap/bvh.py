"""BVH reader (any channel order, any joint set, any frame rate) and writer.

Every problem with a file is reported as one :class:`~egopose.errors.InputError` naming the file and
the line (hierarchy) or frame (motion) where it happened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egopose.errors import InputError
from egopose.geometry import euler_to_quat, quat_conj, quat_from_matrix, quat_mul, quat_to_euler
from egopose.mocap.motion import Motion, forward_kinematics

#: z-up (MuJoCo, the canonical world) to y-up (BVH viewers), facing kept: (x, y, z) -> (x, z, -y)
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_ROT = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass
class BvhFile:
    """A parsed BVH file in its own units and axes.

    Attributes:
        names: joint names (parents first). parents: Shape (J,). offsets: Shape (J, 3).
        channels: channel names per joint. end_sites: leaf joint index -> end-site offset.
        frame_time: seconds per frame. values: channel values, joint after joint. Shape: (T, C)
    """

    path: str
    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[list[str]]
    end_sites: dict[int, np.ndarray]
    frame_time: float
    values: np.ndarray

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)


def _floats(path, tokens, line_no, what):
    try:
        vals = [float(t) for t in tokens]
    except ValueError:
        raise InputError(path, f"{what}: expected numbers, got {' '.join(tokens)!r}", line=line_no) from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError(path, f"{what}: non-finite value in {' '.join(tokens)!r}", line=line_no)
    return vals


def bvh_joint_names(path: str | Path) -> set[str]:
    """The ROOT/JOINT names of a BVH file's hierarchy, read without parsing its motion (to choose a mapping
    file before the strict :func:`read_bvh`); an unreadable file gives the empty set (``read_bvh`` then
    reports what is wrong)."""
    names = set()
    try:
        with open(path, encoding="utf-8", errors="strict") as f:
            for line in f:
                tok = line.split()
                if tok and tok[0] == "MOTION":
                    break
                if len(tok) >= 2 and tok[0] in ("ROOT", "JOINT"):
                    names.add(" ".join(tok[1:]))
    except (OSError, UnicodeDecodeError):
        return set()
    return names


def read_bvh(path: str | Path) -> BvhFile:
    """Parse a BVH file, strictly."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        raise InputError(path, "is a folder, not a BVH file")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as e:
        raise InputError(path, f"not a text file (undecodable byte at offset {e.start})") from None
    lines = text.splitlines()
    if not text.strip():
        raise InputError(path, "file is empty")

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    end_sites: dict[int, np.ndarray] = {}
    stack: list[int] = []  # joint index per open brace; -2 marks an End Site block
    pending: int | None = None  # joint (or -2) declared, waiting for its "{"
    i = 0

    def next_content(i):
        while i < len(lines) and not lines[i].strip():
            i += 1
        return i

    i = next_content(0)
    if i >= len(lines) or lines[i].split()[0].upper() != "HIERARCHY":
        raise InputError(path, "not a BVH file: expected 'HIERARCHY' first", line=i + 1)
    i += 1
    while True:
        i = next_content(i)
        if i >= len(lines):
            raise InputError(path, "file ends inside the hierarchy (no MOTION section)", line=len(lines))
        tok = lines[i].split()
        kw = tok[0]
        ln = i + 1
        if kw in ("ROOT", "JOINT"):
            if (kw == "ROOT") != (not stack):
                raise InputError(path, f"'{kw}' in the wrong place", line=ln)
            if kw == "ROOT" and names:
                raise InputError(path, "more than one ROOT (only single-skeleton files are supported)", line=ln)
            if len(tok) < 2:
                raise InputError(path, f"'{kw}' without a name", line=ln)
            name = " ".join(tok[1:])
            if name in names:
                raise InputError(path, f"joint name {name!r} appears twice", line=ln)
            if stack and stack[-1] == -2:
                raise InputError(path, "JOINT inside an End Site", line=ln)
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            pending = len(names) - 1
        elif kw == "End" and len(tok) >= 2 and tok[1] == "Site":
            if not stack or stack[-1] < 0:
                raise InputError(path, "End Site outside a joint", line=ln)
            pending = -2
        elif kw == "{":
            if pending is None:
                raise InputError(path, "'{' without a joint", line=ln)
            stack.append(pending)
            pending = None
        elif kw == "}":
            if not stack:
                raise InputError(path, "unbalanced '}'", line=ln)
            stack.pop()
        elif kw == "OFFSET":
            if not stack:
                raise InputError(path, "OFFSET outside a joint", line=ln)
            if len(tok) != 4:
                raise InputError(path, f"OFFSET needs 3 numbers, got {len(tok) - 1}", line=ln)
            vals = _floats(path, tok[1:], ln, "OFFSET")
            if stack[-1] == -2:
                end_sites[stack[-2]] = np.array(vals)
            else:
                offsets[stack[-1]] = vals
        elif kw == "CHANNELS":
            if not stack or stack[-1] < 0:
                raise InputError(path, "CHANNELS outside a joint", line=ln)
            try:
                n = int(tok[1])
            except (IndexError, ValueError):
                raise InputError(path, "CHANNELS needs a count", line=ln) from None
            chans = tok[2:]
            if n != len(chans):
                raise InputError(path, f"CHANNELS says {n} but lists {len(chans)}", line=ln)
            for c in chans:
                if c not in _ROT and c not in _POS:
                    raise InputError(path, f"unknown channel {c!r}", line=ln)
            if len(set(chans)) != len(chans):
                raise InputError(path, f"repeated channel in {' '.join(chans)}", line=ln)
            channels[stack[-1]] = chans
        elif kw == "MOTION":
            if stack or pending is not None:
                raise InputError(path, "MOTION before the hierarchy is closed (missing '}')", line=ln)
            if not names:
                raise InputError(path, "hierarchy has no joints", line=ln)
            i += 1
            break
        else:
            raise InputError(path, f"unknown keyword {kw!r} in the hierarchy", line=ln)
        i += 1

    # --- MOTION header
    def header(i, key):
        i = next_content(i)
        if i >= len(lines):
            raise InputError(path, f"file ends before '{key}'", line=len(lines))
        line = lines[i].strip()
        if not line.startswith(key):
            raise InputError(path, f"expected '{key}', got {line[:40]!r}", line=i + 1)
        return i, line[len(key):].strip()

    i, frames_s = header(i, "Frames:")
    try:
        n_frames = int(frames_s)
    except ValueError:
        raise InputError(path, f"bad frame count {frames_s!r}", line=i + 1) from None
    if n_frames < 1:
        raise InputError(path, "no frames (Frames: 0)", line=i + 1)
    i, ft_s = header(i + 1, "Frame Time:")
    try:
        frame_time = float(ft_s)
    except ValueError:
        raise InputError(path, f"bad frame time {ft_s!r}", line=i + 1) from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise InputError(path, f"frame time must be positive, got {ft_s}", line=i + 1)

    n_ch = sum(len(c) for c in channels)
    values = np.empty((n_frames, n_ch))
    chan_names = [f"{names[j]}.{c}" for j in range(len(names)) for c in channels[j]]
    first_motion_line = i + 1
    f = 0
    for k in range(first_motion_line, len(lines)):
        tok = lines[k].split()
        if not tok:
            continue
        if f >= n_frames:
            raise InputError(path, f"more frame lines than the {n_frames} declared", line=k + 1, frame=f)
        if len(tok) != n_ch:
            what = "truncated" if k == len(lines) - 1 and len(tok) < n_ch else "wrong number of values"
            raise InputError(path, f"{what}: {len(tok)} channel values, the hierarchy declares {n_ch}",
                             line=k + 1, frame=f)
        try:
            row = np.array(tok, dtype=float)
        except ValueError:
            bad = next(t for t in tok if not _is_float(t))
            raise InputError(path, f"not a number: {bad!r}", line=k + 1, frame=f) from None
        finite = np.isfinite(row)
        if not finite.all():
            c = int(np.flatnonzero(~finite)[0])
            raise InputError(path, f"non-finite value {tok[c]!r} in channel {chan_names[c]}", line=k + 1, frame=f)
        values[f] = row
        f += 1
    if f < n_frames:
        raise InputError(path, f"truncated: {f} frames present, {n_frames} declared", line=len(lines), frame=f)
    return BvhFile(str(path), names, np.array(parents), np.array(offsets, dtype=float), channels, end_sites,
                   frame_time, values)


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def bvh_local_transforms(bvh: BvhFile) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame local translation (T, J, 3) and rotation (T, J, 4) of every joint."""
    T, J = bvh.values.shape[0], len(bvh.names)
    trans = np.broadcast_to(bvh.offsets, (T, J, 3)).copy()
    quat = np.zeros((T, J, 4))
    quat[..., 0] = 1.0
    col = 0
    for j, chans in enumerate(bvh.channels):
        block = bvh.values[:, col:col + len(chans)]
        col += len(chans)
        rot_cols = [k for k, c in enumerate(chans) if c in _ROT]
        for k, c in enumerate(chans):
            if c in _POS:
                trans[:, j, _POS[c]] = block[:, k]
        if rot_cols:
            order = "".join(_ROT[chans[k]] for k in rot_cols)
            angles = np.deg2rad(block[:, rot_cols])
            if len(order) < 3:  # pad to three distinct axes with zero angles
                missing = [a for a in "XYZ" if a not in order]
                angles = np.concatenate([angles, np.zeros((T, 3 - len(order)))], axis=1)
                order = order + "".join(missing[: 3 - len(order)])
            quat[:, j] = euler_to_quat(angles, order)
    return trans, quat


def bvh_to_motion(bvh: BvhFile) -> Motion:
    """Forward kinematics of a BVH file, in the file's own units and axes (rest orientations identity)."""
    J = len(bvh.names)
    trans, quat = bvh_local_transforms(bvh)
    pos, rot = forward_kinematics(bvh.parents, trans, quat)
    rest_trans = bvh.offsets[None].copy()
    rest_pos, _ = forward_kinematics(bvh.parents, rest_trans, np.tile([1.0, 0, 0, 0], (1, J, 1)))
    rest_pos = rest_pos[0]
    end_pos = rest_pos.copy()
    for j, off in bvh.end_sites.items():
        end_pos[j] = rest_pos[j] + off
    return Motion(source=bvh.path, names=list(bvh.names), parents=bvh.parents.copy(), rest_pos=rest_pos,
                  rest_quat=np.tile([1.0, 0, 0, 0], (J, 1)), end_pos=end_pos, positions=pos, rotations=rot,
                  fps=1.0 / bvh.frame_time)


def write_bvh(path, names, parents, offsets, end_sites, root_pos, local_quat, fps, order="ZYX") -> None:
    """Write a BVH file (root: 6 channels, others: 3 rotation channels in ``order``), atomically.

    Args:
        offsets: Shape (J, 3). root_pos: Shape (T, 3). local_quat: Shape (T, J, 4).
    """
    from egopose.io import write_text

    chans = {"X": "Xrotation", "Y": "Yrotation", "Z": "Zrotation"}
    rot_ch = " ".join(chans[a] for a in order)
    children = {j: [c for c in range(len(names)) if parents[c] == j] for j in range(len(names))}
    out = ["HIERARCHY"]

    def emit(j, depth):
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {offsets[j][0]:.6f} {offsets[j][1]:.6f} {offsets[j][2]:.6f}")
        if parents[j] < 0:
            out.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot_ch}")
        else:
            out.append(f"{ind}\tCHANNELS 3 {rot_ch}")
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            e = end_sites.get(j, np.zeros(3))
            out.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}",
                        f"{ind}\t}}"])
        out.append(f"{ind}}}")

    emit(0, 0)
    T = root_pos.shape[0]
    eul = np.rad2deg(quat_to_euler(local_quat, order))  # (T, J, 3)
    out += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.9f}"]
    for t in range(T):
        row = [*root_pos[t]] + [v for j in range(len(names)) for v in eul[t, j]]
        out.append(" ".join(f"{v:.6f}" for v in row))
    write_text(path, "\n".join(out) + "\n")


def write_bvh_world(path, names, parents, rest_pos, root_pos, rotations, fps, end_sites=None,
                    axes: np.ndarray | None = None, order="ZYX") -> None:
    """Write world-space motion as a BVH file whose rest pose is ``rest_pos``, atomically.

    The rest pose's joint frames are the world's axes, so each joint's channels are its rotation away
    from the rest pose, relative to its parent's: a figure in its rest pose has all-zero rotations, and
    a file whose ``rest_pos`` stands up along +y loads upright. Forward kinematics of the file gives
    ``rest_pos[j] - rest_pos[p]`` rotated by the parent's ``rotations`` from the parent's position.

    Args:
        rest_pos: joint positions of the rest pose. Shape: (J, 3)
        root_pos: the root joint's position per frame. Shape: (T, 3)
        rotations: each joint's world rotation away from its rest orientation. Shape: (T, J, 4)
        end_sites: leaf joint -> end-site offset in the rest pose (default: zero offsets).
        axes: a rotation matrix from the inputs' axes to the file's (e.g. :data:`Z_UP_TO_Y_UP`); the
            inputs are rotated by it (default: written as given).
    """
    parents = np.asarray(parents)
    rest_pos = np.asarray(rest_pos, float)
    root_pos = np.asarray(root_pos, float)
    rotations = np.asarray(rotations, float)
    ends = {j: np.asarray(e, float) for j, e in (end_sites or {}).items()}
    if axes is not None:
        a = np.asarray(axes, float)
        qa = np.broadcast_to(quat_from_matrix(a), rotations.shape)
        rest_pos, root_pos = rest_pos @ a.T, root_pos @ a.T
        rotations = quat_mul(quat_mul(qa, rotations), quat_conj(qa))
        ends = {j: a @ e for j, e in ends.items()}
    local = rotations.copy()
    offsets = np.zeros_like(rest_pos)
    for j, p in enumerate(parents):
        if p >= 0:
            local[:, j] = quat_mul(quat_conj(rotations[:, p]), rotations[:, j])
            offsets[j] = rest_pos[j] - rest_pos[p]
    write_bvh(path, names, parents, offsets, ends, root_pos, local, fps, order)
