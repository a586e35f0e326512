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


#: Where the rest pose's head-over-pelvis axis and the motion's mean head-over-feet direction are more
#: than this far apart, the rest pose is not standing (some rigs are modelled lying along +x and only
#: their animated rotations stand them up) and the motion decides which way is up.
REST_DISAGREES_DEG = 45.0
#: A motion-derived up direction this close to a coordinate axis is snapped onto it (mocap worlds are
#: axis-aligned; the mean over a take leans with the subject's posture).
SNAP_DEG = 25.0


def _snap(v: np.ndarray, max_deg: float) -> np.ndarray:
    """The signed coordinate axis nearest the unit vector ``v`` if within ``max_deg``, else ``v``."""
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) >= np.cos(np.deg2rad(max_deg)):
        out = np.zeros(3)
        out[k] = np.sign(v[k])
        return out
    return v


def rest_up(motion: Motion, roles: Roles) -> np.ndarray:
    """The coordinate axis along the rest pose's pelvis-to-head bone chain (unit, signed). Shape: (3,)"""
    return _snap(_unit(motion.rest_pos[roles["head"]] - motion.rest_pos[roles["pelvis"]]), 90.0)


def motion_up(motion: Motion, roles: Roles) -> np.ndarray | None:
    """The mean direction from the feet to the head over the frames (unit), or ``None`` for a motion
    without frames or one whose head and feet coincide on average. Shape: (3,)"""
    if motion.num_frames == 0:
        return None
    pos = motion.positions
    feet = 0.5 * (pos[:, roles["foot_l"]] + pos[:, roles["foot_r"]])
    v = np.mean(pos[:, roles["head"]] - feet, axis=0)
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else None


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v


def canonical_frame(motion: Motion, roles: Roles, up: str | None = None) -> np.ndarray:
    """Rotation matrix (rows: forward, left, up) from the source's axes to the canonical ones.

    Up is, in order: ``up`` when given (a mapping file's ``up``); the rest pose's head-over-pelvis axis
    when the motion agrees with it; otherwise the motion's mean head-over-feet direction (snapped to an
    axis when close). Left is the rest pose's left hip minus right hip, made perpendicular to up; where
    the rest pose's hips line up with up (a rig lying on its side), the first frame's hips decide.
    """
    if up is not None:
        up_v = _axis(up)
    else:
        up_v = rest_up(motion, roles)
        moving = motion_up(motion, roles)
        if moving is not None and up_v @ moving < np.cos(np.deg2rad(REST_DISAGREES_DEG)):
            up_v = _snap(moving, SNAP_DEG)
    lefts = [motion.rest_pos[roles["thigh_l"]] - motion.rest_pos[roles["thigh_r"]]]
    if motion.num_frames:
        lefts.append(motion.positions[0, roles["thigh_l"]] - motion.positions[0, roles["thigh_r"]])
    for left in lefts:
        n0 = np.linalg.norm(left)
        left = left - (left @ up_v) * up_v
        if n0 > 1e-9 and np.linalg.norm(left) > 0.5 * n0:
            break
    else:
        raise InputError(motion.source, "the left and right hips line up with the up direction in the rest pose "
                         "and the first frame; cannot find the facing")
    left /= np.linalg.norm(left)
    fwd = np.cross(left, up_v)
    return np.stack([fwd, left, up_v])


def body_length(motion: Motion, roles: Roles) -> float:
    """The rest skeleton's extent along its own pelvis-to-head axis, in file units (whichever way the
    rest pose lies in the file's world)."""
    return rest_height(motion, rest_up(motion, roles))


def canonicalize(motion: Motion, roles: Roles, unit: float | str | None = None, up: str | None = None) -> Motion:
    """Rotate and scale ``motion`` into the canonical world (see module docstring)."""
    rot = canonical_frame(motion, roles, up)
    if unit is None:
        scale = guess_unit(body_length(motion, roles), motion.source)
    elif isinstance(unit, str):
        if unit not in UNITS:
            raise InputError(motion.source, f"unknown unit {unit!r}; one of {', '.join(UNITS)} or a number")
        scale = UNITS[unit]
    else:
        scale = float(unit)
    out = motion.transformed(rot, scale)
    out.meta = {**motion.meta, "unit_m": scale, "axes": rot.tolist()}
    return stand_rest_pose(out, roles)


def stand_rest_pose(motion: Motion, roles: Roles) -> Motion:
    """A canonical motion whose rest pose does not stand (its head-over-pelvis axis more than
    ``REST_DISAGREES_DEG`` from +z), with the rest pose replaced by its most upright frame (the largest
    head-over-feet height); otherwise unchanged.

    A rest pose is a reference for the animated rotations, not a pose anyone takes, and some rigs (the
    Bandai one) have every bone along +x in it: spine and legs point the same way, so no rotation can
    make it look like the humanoid's standing rest pose, and bone-to-bone alignment is ill-defined
    (opposite vectors). A frame of the motion is a human pose: taking frame k's global joint positions
    and rotations as the rest leaves the animation unchanged (the delta rotations become G_t · G_k⁻¹)
    and gives retargeting a standing reference. That frame is turned about the vertical (through its
    pelvis) so that its hips face +x like every canonical rest pose: the retargeting lines up the two rigs'
    rest bones by their directions, which cannot see a turn about a vertical bone, so a stand-in rest that
    faced elsewhere (the subject had turned by frame k) twisted the spine, thighs and feet about their own
    axes by that turn and bent knees backwards (docs/dataset.md, "Turned stand-in rest poses").
    """
    up = motion.rest_pos[roles["head"]] - motion.rest_pos[roles["pelvis"]]
    if _unit(up)[2] >= np.cos(np.deg2rad(REST_DISAGREES_DEG)) or motion.num_frames == 0:
        return motion
    from dataclasses import replace

    from egopose.geometry import quat_conj, quat_mul, quat_rotate

    pos = motion.positions
    feet = 0.5 * (pos[:, roles["foot_l"], 2] + pos[:, roles["foot_r"], 2])
    k = int(np.argmax(pos[:, roles["head"], 2] - feet))
    delta = quat_mul(motion.rotations[k], quat_conj(motion.rest_quat))       # (J, 4): rest -> frame k
    end = pos[k] + quat_rotate(delta, motion.end_pos - motion.rest_pos)
    turn = facing_turn(pos[k, roles["thigh_l"]] - pos[k, roles["thigh_r"]])   # frame k's hips -> facing +x
    pivot = pos[k, roles["pelvis"]]
    J = len(motion.names)
    rest_pos = pivot + quat_rotate(np.broadcast_to(turn, (J, 4)), pos[k] - pivot)
    end = pivot + quat_rotate(np.broadcast_to(turn, (J, 4)), end - pivot)
    rest_quat = quat_mul(np.broadcast_to(turn, (J, 4)), motion.rotations[k])
    return replace(motion, rest_pos=rest_pos, rest_quat=rest_quat, end_pos=end,
                   meta={**motion.meta, "rest_pose_from_frame": k})


def facing_turn(left: np.ndarray) -> np.ndarray:
    """The turn about +z (w-first quaternion) that takes the horizontal part of a left-hip-minus-right-hip
    vector ``left`` (3,) onto +y, i.e. makes the pose it belongs to face +x. Shape: (4,)"""
    from egopose.geometry import quat_from_axis_angle

    yaw = np.arctan2(left[1], left[0])               # +y is at pi/2
    return quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2 - yaw)
