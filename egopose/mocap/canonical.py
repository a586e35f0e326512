"""Put any source motion into the canonical world: metres, z up, the rest pose facing +x (left = +y)."""

from __future__ import annotations

import numpy as np

from egopose.errors import InputError
from egopose.mocap.motion import Motion
from egopose.mocap.naming import Roles

#: Metres per file unit that rigs are commonly written in. ``cmu`` is the CMU ASF length unit
#: (``length 0.45`` in the files' ``:units``: 1 unit = 0.0254 / 0.45 m), kept by the common BVH conversions.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45, "dm": 0.1}
AXES = {"x": 0, "y": 1, "z": 2}


def rest_height(motion: Motion, up: np.ndarray) -> float:
    pts = np.concatenate([motion.rest_pos, motion.end_pos]) @ up
    return float(pts.max() - pts.min())


def guess_unit(height_raw: float, source: str) -> float:
    """The unit that makes the skeleton's rest height most plausible for an adult (about 1.7 m)."""
    best = min(UNITS.values(), key=lambda u: abs(np.log(height_raw * u / 1.7)))
    h = height_raw * best
    if not 0.9 <= h <= 2.6:
        raise InputError(source, f"cannot tell the length unit: the skeleton is {height_raw:.3g} file units tall, "
                         "which is no plausible human height in m, cm, mm or inches; set 'unit' "
                         "(metres per file unit) in a mapping file")
    return best


def _axis(spec: str) -> np.ndarray:
    sign = -1.0 if spec.startswith("-") else 1.0
    v = np.zeros(3)
    v[AXES[spec.lstrip("+-").lower()]] = sign
    return v


def canonical_frame(motion: Motion, roles: Roles, up: str | None = None) -> np.ndarray:
    """Rotation matrix (rows: forward, left, up) from the source's axes to the canonical ones."""
    if up is not None:
        up_v = _axis(up)
    else:
        v = motion.rest_pos[roles["head"]] - motion.rest_pos[roles["pelvis"]]
        k = int(np.argmax(np.abs(v)))
        up_v = np.zeros(3)
        up_v[k] = np.sign(v[k])
    left = motion.rest_pos[roles["thigh_l"]] - motion.rest_pos[roles["thigh_r"]]
    left = left - (left @ up_v) * up_v
    if np.linalg.norm(left) < 1e-9:
        raise InputError(motion.source, "left and right hips coincide in the rest pose; cannot find the facing")
    left /= np.linalg.norm(left)
    fwd = np.cross(left, up_v)
    return np.stack([fwd, left, up_v])


def canonicalize(motion: Motion, roles: Roles, unit: float | str | None = None, up: str | None = None) -> Motion:
    """Rotate and scale ``motion`` into the canonical world (see module docstring)."""
    rot = canonical_frame(motion, roles, up)
    if unit is None:
        scale = guess_unit(rest_height(motion, rot[2]), motion.source)
    elif isinstance(unit, str):
        if unit not in UNITS:
            raise InputError(motion.source, f"unknown unit {unit!r}; one of {', '.join(UNITS)} or a number")
        scale = UNITS[unit]
    else:
        scale = float(unit)
    out = motion.transformed(rot, scale)
    out.meta = {**motion.meta, "unit_m": scale, "axes": rot.tolist()}
    return out
