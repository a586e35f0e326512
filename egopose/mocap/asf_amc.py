"""Acclaim ASF/AMC reader (the format of the CMU Graphics Lab motion capture database).

Kinematics, the Acclaim convention written for column vectors (the spec's row-vector form is
``v · C⁻¹ M C B`` per bone, chained child to root):

* ``C`` (a bone's ``axis ax ay az ORDER``, the root's ``orientation``/``axis``) is the bone's local frame
  in the world at rest: rotations about the fixed world axes, applied in ``ORDER`` (``XYZ``:
  ``C = Rz(az)·Ry(ay)·Rx(ax)``).
* ``M`` (the AMC values) is the motion in that local frame: one rotation per ``dof`` token about the
  local axes, applied in the order listed (CMU ``rx ry rz``: ``M = Rz·Ry·Rx``); the root's rotations
  come in the order of its ``order`` line, its translations are added to its ``position``.
* The world rotation of bone ``j`` away from rest is ``D_j = D_parent · C_j · M_j · C_j⁻¹``; the bone
  starts where its parent ends and ends at ``start_j + D_j · (direction_j · length_j)``.

A :class:`Motion` joint is the *start* of a bone (``lfemur`` sits at the hip); its orientation is
``D_j · C_j`` (the bone's local frame), so ``rest_quat = C_j`` and ``delta_rotations() = D_j``.
Every problem is one :class:`~egopose.errors.InputError` naming the file and the line or frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egopose.errors import InputError
from egopose.geometry import euler_to_quat, quat_conj, quat_mul, quat_rotate
from egopose.mocap.motion import Motion

CMU_FPS = 120.0
_SECTIONS = ("version", "name", "units", "documentation", "root", "bonedata", "hierarchy", "skin")
_BONE_KEYS = ("id", "name", "direction", "length", "axis", "dof", "limits", "bodymass", "cofmass")
_ROOT_TOKENS = ("tx", "ty", "tz", "rx", "ry", "rz")


@dataclass
class AsfSkeleton:
    """A parsed ASF file, in its own units.

    Attributes:
        names: bone names, ``"root"`` first, parents before children (length J).
        parents: parent index per bone, -1 for the root. Shape: (J,)
        bones: bone vector ``direction · length`` in the world at rest (the root's is zero). Shape: (J, 3)
        axes: the local frame ``C`` of each bone (w-first quaternion). Shape: (J, 4)
        dofs: per bone its ``dof`` tokens (lower case); for the root its ``order`` tokens.
        position: the root's preset position. Shape: (3,)
        length: the ``:units`` length (CMU: 0.45; metres per unit = 0.0254 / length).
        angle: ``"deg"`` or ``"rad"``, the unit of ``axis``/``orientation`` and, by default, of the AMC.
    """

    path: str
    names: list[str]
    parents: np.ndarray
    bones: np.ndarray
    axes: np.ndarray
    dofs: list[list[str]]
    position: np.ndarray
    length: float = 1.0
    angle: str = "deg"


def _floats(path, tokens, ln, what, frame=None) -> list[float]:
    try:
        vals = [float(t) for t in tokens]
    except ValueError:
        raise InputError(path, f"{what}: expected numbers, got {' '.join(tokens)!r}", line=ln, frame=frame) from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError(path, f"{what}: non-finite value in {' '.join(tokens)!r}", line=ln, frame=frame)
    return vals


def _fixed_axes_quat(angles: np.ndarray, axes: str) -> np.ndarray:
    """Rotations about fixed axes applied in the order of ``axes`` (``"XYZ"``: ``Rz·Ry·Rx``), angles in
    radians. Shapes: angles (..., len(axes)) -> (..., 4)."""
    angles = np.asarray(angles, dtype=float)
    if not axes:
        return np.broadcast_to([1.0, 0.0, 0.0, 0.0], angles.shape[:-1] + (4,)).copy()
    return euler_to_quat(angles[..., ::-1], axes[::-1].upper())


def _read_lines(path: Path, what: str) -> list[str]:
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        raise InputError(path, f"is a folder, not an {what} file")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as e:
        raise InputError(path, f"not a text file (undecodable byte at offset {e.start})") from None
    if not text.strip():
        raise InputError(path, "file is empty")
    return text.splitlines()


def _axis_order(path, tok: str, ln: int) -> str:
    if sorted(tok.upper()) != ["X", "Y", "Z"]:
        raise InputError(path, f"rotation order must be a permutation of XYZ, got {tok!r}", line=ln)
    return tok.upper()


def read_asf(path: str | Path) -> AsfSkeleton:
    """Parse an ASF skeleton file, strictly."""
    path = Path(path)
    lines = _read_lines(path, "ASF")
    units = {"length": 1.0, "angle": "deg"}
    root = {"order": ["tx", "ty", "tz", "rx", "ry", "rz"], "axis": "XYZ", "position": [0.0] * 3,
            "orientation": [0.0] * 3}
    bones: dict[str, dict] = {}
    parent_of: dict[str, str] = {}
    children: dict[str, list[str]] = {"root": []}
    section, bone, in_limits, hier_open, seen_root = None, None, False, False, False
    for ln, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0]
        tok = line.replace(",", " ").replace("(", " ").replace(")", " ").split()
        if not tok:
            continue
        if tok[0].startswith(":"):
            key = tok[0][1:].lower()
            if key not in _SECTIONS:
                raise InputError(path, f"unknown section {tok[0]!r}", line=ln)
            if bone is not None:
                raise InputError(path, f"{tok[0]} inside a bone block (missing 'end')", line=ln)
            section, in_limits = key, False
            seen_root |= key == "root"
            continue
        kw = tok[0].lower()
        if section in ("documentation", "skin"):
            continue
        if section == "units":
            if kw not in ("mass", "length", "angle") or len(tok) != 2 or (
                    kw == "angle" and tok[1].lower() not in ("deg", "rad")):
                raise InputError(path, f"bad units line {line.strip()!r} (mass N, length N or angle deg|rad)", line=ln)
            units[kw] = tok[1].lower() if kw == "angle" else _floats(path, tok[1:], ln, kw)[0]
            if kw != "angle" and units[kw] <= 0:
                raise InputError(path, f"{kw} must be positive, got {tok[1]}", line=ln)
        elif section == "root":
            if kw == "order":
                order = [t.lower() for t in tok[1:]]
                if any(t not in _ROOT_TOKENS for t in order) or len(set(order)) != len(order):
                    raise InputError(path, f"bad root order {' '.join(tok[1:])!r} (tokens TX TY TZ RX RY RZ)", line=ln)
                root["order"] = order
            elif kw == "axis" and len(tok) == 2:
                root["axis"] = _axis_order(path, tok[1], ln)
            elif kw in ("position", "orientation") and len(tok) == 4:
                root[kw] = _floats(path, tok[1:], ln, kw)
            else:
                raise InputError(path, f"unknown keyword {tok[0]!r} in :root (or wrong value count)", line=ln)
        elif section == "bonedata":
            if kw == "begin":
                if bone is not None:
                    raise InputError(path, "'begin' inside a bone block (missing 'end')", line=ln)
                bone = {"line": ln, "direction": [0.0] * 3, "length": 0.0, "axis": [0.0] * 3, "order": "XYZ",
                        "dof": []}
            elif bone is None:
                raise InputError(path, f"{tok[0]!r} outside a begin/end bone block", line=ln)
            elif kw == "end":
                if "name" not in bone:
                    raise InputError(path, "bone block without a name", line=ln)
                bones[bone["name"]] = bone
                children[bone["name"]] = []
                bone, in_limits = None, False
            elif raw.lstrip().startswith("(") and in_limits:
                continue  # a further "(lo hi)" line of the limits
            elif kw not in _BONE_KEYS:
                raise InputError(path, f"unknown keyword {tok[0]!r} in a bone block", line=ln)
            else:
                in_limits = kw == "limits"
                if kw == "name":
                    if len(tok) != 2 or tok[1] == "root" or tok[1] in bones:
                        raise InputError(path, f"bad or repeated bone name {' '.join(tok[1:])!r}", line=ln)
                    bone["name"] = tok[1]
                elif kw in ("direction", "length"):
                    v, need = _floats(path, tok[1:], ln, kw), 3 if kw == "direction" else 1
                    if len(v) != need or min(v) < 0 and kw == "length":
                        raise InputError(path, f"{kw} needs {need} number(s){' >= 0' * (need == 1)}", line=ln)
                    bone[kw] = v if need == 3 else v[0]
                elif kw == "axis":
                    if len(tok) != 5:
                        raise InputError(path, "axis needs 3 angles and a rotation order, e.g. 'axis 0 0 20 XYZ'", line=ln)
                    bone["axis"], bone["order"] = _floats(path, tok[1:4], ln, "axis"), _axis_order(path, tok[4], ln)
                elif kw == "dof":
                    dof = [t.lower() for t in tok[1:]]
                    bad = [t for t in dof if t not in ("rx", "ry", "rz")]
                    if bad or len(set(dof)) != len(dof):
                        raise InputError(path, f"unsupported or repeated dof {' '.join(tok[1:])!r} (only rx ry rz)", line=ln)
                    bone["dof"] = dof
        elif section == "hierarchy":
            if kw in ("begin", "end"):
                hier_open = kw == "begin"
            elif not hier_open:
                raise InputError(path, f"{tok[0]!r} outside the hierarchy's begin/end", line=ln)
            else:
                for name in tok:
                    if name != "root" and name not in bones:
                        raise InputError(path, f"hierarchy names bone {name!r}, which :bonedata does not define", line=ln)
                for child in tok[1:]:
                    if child == "root" or child in parent_of:
                        raise InputError(path, f"bone {child!r} is given a second parent", line=ln)
                    parent_of[child] = tok[0]
                    children[tok[0]].append(child)
        else:
            raise InputError(path, f"unexpected text {line.strip()[:40]!r} outside any section", line=ln)
    if bone is not None:
        raise InputError(path, "file ends inside a bone block (missing 'end')", line=len(lines))
    if not seen_root:
        raise InputError(path, "no :root section", line=len(lines))

    names, parents = ["root"], [-1]
    stack = list(reversed(children["root"]))
    while stack:  # depth first, children in file order
        name = stack.pop()
        names.append(name)
        parents.append(names.index(parent_of[name]))
        stack += reversed(children[name])
    loose = [b for b in bones if b not in names]
    if loose:
        raise InputError(path, f"bone {loose[0]!r} is not connected to the root in :hierarchy",
                         line=bones[loose[0]]["line"])

    to_rad = math.pi / 180.0 if units["angle"] == "deg" else 1.0
    axes = [_fixed_axes_quat(np.array(root["orientation"]) * to_rad, root["axis"])]
    axes += [_fixed_axes_quat(np.array(bones[n]["axis"]) * to_rad, bones[n]["order"]) for n in names[1:]]
    unit = lambda d: np.asarray(d, dtype=float) / max(np.linalg.norm(d), 1e-300)  # noqa: E731
    vecs = [np.zeros(3)] + [unit(bones[n]["direction"]) * bones[n]["length"] for n in names[1:]]
    dofs = [root["order"]] + [bones[n]["dof"] for n in names[1:]]
    return AsfSkeleton(str(path), names, np.array(parents), np.array(vecs), np.array(axes), dofs,
                       np.array(root["position"]), float(units["length"]), units["angle"])


def read_amc(path: str | Path, skel: AsfSkeleton) -> tuple[list[np.ndarray], str]:
    """Parse an AMC motion file against ``skel``, strictly (every bone with dofs in every frame).

    Returns:
        ``(values, angle)``: per bone of ``skel.names`` its values in dof order, Shape (T, len(dofs[j]));
        and the angle unit of the file (``:DEGREES``/``:RADIANS``, else the ASF's).
    """
    path = Path(path)
    lines = _read_lines(path, "AMC")
    index = {n: j for j, n in enumerate(skel.names)}
    needed = [n for j, n in enumerate(skel.names) if skel.dofs[j]]
    angle = skel.angle
    frames: list[dict[int, list[float]]] = []
    number = None
    for ln, raw in enumerate(lines, 1):
        tok = raw.split("#", 1)[0].split()
        if not tok:
            continue
        f = len(frames) - 1
        if tok[0].startswith(":"):
            key = tok[0].upper()
            if frames or key not in (":FULLY-SPECIFIED", ":DEGREES", ":RADIANS"):
                raise InputError(path, f"unexpected header keyword {tok[0]!r}", line=ln)
            angle = {":DEGREES": "deg", ":RADIANS": "rad"}.get(key, angle)
        elif len(tok) == 1 and tok[0].isdigit():
            if frames:
                _check_complete(path, frames[-1], needed, index, f, number, ln, at_end=False)
            n = int(tok[0])
            if number is not None and n != number + 1:
                raise InputError(path, f"frame number {n} out of sequence (expected {number + 1})", line=ln,
                                 frame=f + 1)
            number = n
            frames.append({})
        elif not frames:
            raise InputError(path, f"{tok[0]!r} before the first frame number", line=ln)
        else:
            name = tok[0]
            if name not in index:
                raise InputError(path, f"bone {name!r} is not defined in {skel.path}", line=ln, frame=f)
            j = index[name]
            if j in frames[-1]:
                raise InputError(path, f"bone {name!r} appears twice in frame number {number}", line=ln, frame=f)
            dof = skel.dofs[j]
            if len(tok) - 1 != len(dof):
                raise InputError(path, f"bone {name!r} has {len(tok) - 1} values but its dof line in "
                                 f"{Path(skel.path).name} has {len(dof)} ({' '.join(dof) or 'none'})", line=ln, frame=f)
            frames[-1][j] = _floats(path, tok[1:], ln, f"bone {name!r}", frame=f)
    if not frames:
        raise InputError(path, "no frames", line=len(lines))
    _check_complete(path, frames[-1], needed, index, len(frames) - 1, number, len(lines), at_end=True)
    values = [np.array([fr.get(j, []) for fr in frames], dtype=float).reshape(len(frames), len(skel.dofs[j]))
              for j in range(len(skel.names))]
    return values, angle


def _check_complete(path, frame, needed, index, f, number, ln, at_end):
    missing = [n for n in needed if index[n] not in frame]
    if missing:
        what = f"file ends in the middle of frame number {number}" if at_end else f"frame number {number} is incomplete"
        raise InputError(path, f"{what}: no values for {', '.join(missing)}", line=ln, frame=f)


def skeleton_pose(skel: AsfSkeleton, root_trans: np.ndarray, motion_quat: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics (module docstring) from the root translation (T, 3) and every bone's motion
    rotation ``M`` (T, J, 4). Returns bone start positions (T, J, 3) and ``D`` (T, J, 4)."""
    T, J = motion_quat.shape[:2]
    C = np.broadcast_to(skel.axes, (T, J, 4))
    local = quat_mul(quat_mul(C, motion_quat), quat_conj(C))  # C · M · C⁻¹
    pos, D = np.zeros((T, J, 3)), np.zeros((T, J, 4))
    for j in range(J):
        p = skel.parents[j]
        if p < 0:
            pos[:, j], D[:, j] = skel.position + root_trans, local[:, j]
        else:
            pos[:, j] = pos[:, p] + quat_rotate(D[:, p], np.broadcast_to(skel.bones[p], (T, 3)))
            D[:, j] = quat_mul(D[:, p], local[:, j])
    return pos, D / np.linalg.norm(D, axis=-1, keepdims=True)


def amc_to_motion(skel: AsfSkeleton, values: list[np.ndarray], angle: str, fps: float, source: str,
                  subject: str = "") -> Motion:
    """The :class:`Motion` of parsed AMC ``values`` (see :func:`read_amc`), in ASF units, y up."""
    T, J = values[0].shape[0], len(skel.names)
    to_rad = math.pi / 180.0 if angle == "deg" else 1.0
    trans = np.zeros((T, 3))
    M = np.zeros((T, J, 4))
    for j, dof in enumerate(skel.dofs):
        rot = [k for k, t in enumerate(dof) if t.startswith("r")]
        for k, t in enumerate(dof):
            if t.startswith("t"):
                trans[:, "xyz".index(t[1])] = values[j][:, k]
        M[:, j] = _fixed_axes_quat(values[j][:, rot] * to_rad, "".join(dof[k][1] for k in rot))
    pos, D = skeleton_pose(skel, trans, M)
    rest_pos = skeleton_pose(skel, np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, J, 1)))[0][0]
    end_pos = rest_pos.copy()
    leaves = [j for j in range(J) if not np.any(skel.parents == j)]
    end_pos[leaves] += skel.bones[leaves]
    rot = quat_mul(D, np.broadcast_to(skel.axes, D.shape))  # the bones' local frames: D · C
    return Motion(source=source, names=list(skel.names), parents=skel.parents.copy(), rest_pos=rest_pos,
                  rest_quat=skel.axes.copy(), end_pos=end_pos, positions=pos, rotations=rot, fps=float(fps),
                  subject=subject, meta={"unit_m": 0.0254 / skel.length, "up": "y"})


def find_asf(amc: Path) -> Path:
    """The skeleton of ``amc``: ``<stem>.asf`` or ``<subject>.asf`` (``16.asf`` for ``16_22.amc``) in
    the same folder, else the folder's only ``.asf``."""
    folder = amc.parent
    asfs = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".asf" and p.is_file())
    for stem in (amc.stem, amc.stem.split("_")[0]):
        for p in asfs:
            if p.stem == stem:
                return p
    if len(asfs) == 1:
        return asfs[0]
    if not asfs:
        raise InputError(amc, f"no .asf skeleton file next to it in {folder}; pass the ASF explicitly")
    raise InputError(amc, f"cannot tell which skeleton it uses: {', '.join(p.name for p in asfs)} are in "
                     f"{folder} and none is named {amc.stem.split('_')[0]}.asf; pass the ASF explicitly")


def load_amc_motion(path: str | Path, asf: str | Path | None = None, fps: float = CMU_FPS) -> Motion:
    """Read an AMC file and its ASF skeleton (found by :func:`find_asf` when not given) into a
    :class:`Motion` in file units (``meta["unit_m"]`` metres per unit, ``meta["up"] = "y"``)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError(None, f"fps must be a positive number, got {fps!r}")
    skel = read_asf(Path(asf) if asf is not None else find_asf(path))
    values, angle = read_amc(path, skel)
    subject = path.stem.split("_")[0] if "_" in path.stem else ""
    return amc_to_motion(skel, values, angle, fps, str(path), subject)
