"""Retarget a canonical source motion onto a humanoid: reference trajectory ``qpos[T, nq]`` at 30 Hz.

Method (docs/mocap.md): every humanoid body copies the world-frame rotation its source joint makes
away from the rest pose, corrected by the fixed rotation that lines up the two rest-pose bones
(``G_t = D_s · B``, so the target bone points where the source bone points). Local rotations
``L = G_parent⁻¹ · G`` are then split into the body's hinge angles (an intrinsic Euler decomposition for
three hinges, the swing-twist angle for one). The root translates like the source pelvis, scaled
by the ratio of leg lengths, and the take is lifted so that its lowest geom point touches the floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from egopose.geometry import (center_turns, continuous_euler, euler_to_quat, quat_between, quat_conj, quat_continuous, quat_from_axis_angle,
                              quat_from_matrix, quat_mul, quat_rotate, twist_angle)
from egopose.humanoid.model import Humanoid
from egopose.mocap.motion import Motion
from egopose.mocap.naming import SIDES, Roles

FPS = 30.0


@dataclass
class Reference:
    """A reference trajectory on the humanoid.

    Attributes:
        qpos: Shape (T, nq). qvel: Shape (T, nv), ``qvel[t]`` moves ``qpos[t]`` to ``qpos[t+1]`` in 1/fps s
            (the last frame repeats the one before).
        source_pos: the source joints matched to each humanoid body, root-relative, scaled to the
            humanoid. Shape (T, B, 3) — kept for checking the retargeting.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    fps: float
    source: str
    subject: str = ""
    source_pos: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return self.qpos.shape[0]


def _chain_index(role: str, n_src: int) -> int:
    k, n = role.split(":")[1].split("/")
    k, n = int(k), int(n)
    if n <= 1 or n_src <= 1:
        return 0
    return int(round(k * (n_src - 1) / (n - 1)))


def source_joint_for(role: str, roles: Roles) -> int:
    """The source joint that drives the humanoid body with ``role``."""
    if role.startswith("spine:"):
        return roles.spine[_chain_index(role, len(roles.spine))]
    if role.startswith("neck:"):
        if not roles.neck:
            return roles.spine[-1]
        return roles.neck[_chain_index(role, len(roles.neck))]
    if role.startswith("clavicle_") and roles.get(role) is None:
        return roles.spine[-1]  # a rig without shoulder joints: the clavicle turns with the chest
    return roles[role]


def _pelvis_frame(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rotation matrix with columns (forward, left, up) from a left vector and an approximate up."""
    up = up / np.linalg.norm(up)
    left = left - (left @ up) * up
    left /= np.linalg.norm(left)
    return np.stack([np.cross(left, up), left, up], axis=1)


def humanoid_rest_positions(h: Humanoid) -> dict[str, np.ndarray]:
    d = h.make_data()
    d.qpos[:] = h.model.qpos0
    mujoco.mj_kinematics(h.model, d)
    return {b: d.xpos[h.body_id(b)].copy() for b in h.body_names}


def _chain_child(h: Humanoid, body: str) -> str | None:
    """The child that continues the body's chain (thigh -> shin, spine -> next spine or neck, ...)."""
    kids = [b for b in h.body_names if h.parent(b) == body]
    if not kids:
        return None
    order = ("shin", "foot", "spine", "neck", "head", "upperarm", "forearm", "hand")
    for prefix in order:
        for k in kids:
            if h.role(k).startswith(prefix):
                return k
    return kids[0]


def retarget(motion: Motion, roles: Roles, humanoid: Humanoid, fps: float = FPS, level_feet: bool = False) -> Reference:
    """Retarget a canonical motion (z up, metres) onto ``humanoid`` at ``fps``. ``level_feet``: turn each foot by
    the constant rotation that puts its sole flat on the floor on average where it stands
    (:func:`level_stance_feet`; ``meta["foot_levelling_deg"]`` records the turn)."""
    h = humanoid
    m = motion.resampled(fps)
    T = m.num_frames
    rest_t = humanoid_rest_positions(h)
    bodies = h.body_names
    src_of = {b: source_joint_for(h.role(b), roles) for b in bodies}
    D = quat_continuous(m.delta_rotations())  # (T, J, 4)

    # fixed rest alignment B per body
    align, boneless = {}, []
    for b in bodies:
        role = h.role(b)
        s = src_of[b]
        if role == "pelvis":
            ft = _pelvis_frame(rest_t[h.body_by_role["thigh_l"]] - rest_t[h.body_by_role["thigh_r"]],
                               rest_t[h.body_by_role["head"]] - rest_t[b])
            fs = _pelvis_frame(m.rest_pos[roles["thigh_l"]] - m.rest_pos[roles["thigh_r"]],
                               m.rest_pos[roles["head"]] - m.rest_pos[s])
            align[b] = quat_from_matrix(fs @ ft.T)
            continue
        c = _chain_child(h, b)
        if c is None:
            dt = h.rest_end(b)
            ds = m.far_end(s) - m.rest_pos[s]
        else:
            dt = rest_t[c] - rest_t[b]
            ds = m.rest_pos[src_of[c]] - m.rest_pos[s]
        if np.linalg.norm(ds) < 1e-6 or np.linalg.norm(dt) < 1e-6:
            # no bone to line up (a rig whose hands or head end in a zero-length end site): the body keeps
            # its rest pose relative to its parent, i.e. takes the parent's alignment. (The identity would
            # copy the source's rotation away from *its* rest: where that rest is a stand-in frame with the
            # arms down and the humanoid's has them out, the hands stayed pointing sideways.)
            align[b] = align.get(h.parent(b), np.array([1.0, 0, 0, 0]))
            boneless.append(b)
        else:
            align[b] = quat_between(dt, ds)

    G = {b: quat_mul(D[:, src_of[b]], np.broadcast_to(align[b], (T, 4))) for b in bodies}
    copied = dict(G)
    # Aim every bone with a child at the source joint that child follows: exact when both rigs split a
    # chain the same way, and still right when they do not (three spine bones driving two).
    for b in bodies:
        c = _chain_child(h, b)
        if c is None or h.role(b) == "pelvis" or np.linalg.norm(m.rest_pos[src_of[c]] - m.rest_pos[src_of[b]]) < 1e-6:
            continue  # the source has no bone here (same joint, or a zero-length one)
        now = quat_rotate(G[b], np.broadcast_to(rest_t[c] - rest_t[b], (T, 3)))
        want = m.positions[:, src_of[c]] - m.positions[:, src_of[b]]
        G[b] = quat_mul(quat_between(now, want), G[b])
    # Limbs with a one-hinge joint (thigh -> knee, upper arm -> elbow): orient the upper bone by two
    # vectors, its direction and the plane of the limb, so that the hinge alone can bend the limb as the
    # source does. G alone would leave the source's bend about any other axis unreachable.
    for b in bodies:
        c = _chain_child(h, b)
        if c is None or len(h.hinges_of(c)) != 1:
            continue
        g = _chain_child(h, c)
        if g is None:
            continue
        G[b] = _two_vector_orientation(
            d_rest=rest_t[c] - rest_t[b], a_rest=h.hinges_of(c)[0].axis,
            upper=m.positions[:, src_of[c]] - m.positions[:, src_of[b]],
            lower=m.positions[:, src_of[g]] - m.positions[:, src_of[c]],
            fallback=G[b])

    # A body without a source bone of its own cannot be aimed: it turns with its parent's correction, so
    # that it keeps the source's rotation relative to the parent (a hand stays in line with its forearm
    # where the source's does).
    for b in boneless:
        p = h.parent(b)
        if p is not None and p in G and G[b] is copied[b]:  # (a body the passes above oriented keeps that)
            G[b] = quat_mul(quat_mul(G[p], quat_conj(copied[p])), G[b])

    qpos = np.zeros((T, h.nq))
    qpos[:, h.root_quat_slice] = quat_continuous(G[h.root_body])
    achieved = {h.root_body: qpos[:, h.root_quat_slice]}
    for b in bodies:  # parents come first: each local rotation is taken against what the parent reached
        hs = h.hinges_of(b)
        if not hs:
            continue
        L = quat_mul(quat_conj(achieved[h.parent(b)]), G[b])
        if len(hs) == 1:
            ang = center_turns(np.unwrap(twist_angle(L, hs[0].axis), axis=0)[:, None])
            L_got = quat_from_axis_angle(np.broadcast_to(hs[0].axis, (T, 3)), ang[:, 0])
        else:
            order = euler_order(hs)
            ang = center_turns(continuous_euler(L, order))
            L_got = euler_to_quat(ang, order)
        achieved[b] = quat_mul(achieved[h.parent(b)], L_got)
        for k, x in enumerate(hs):
            qpos[:, x.qpos_addr] = ang[:, k]

    # root translation: the source pelvis, scaled by the ratio of leg lengths
    def leg(pos, th, sh, ft):
        return np.linalg.norm(pos[sh] - pos[th]) + np.linalg.norm(pos[ft] - pos[sh])

    lt = np.mean([leg(rest_t, h.body_by_role[f"thigh_{s}"], h.body_by_role[f"shin_{s}"], h.body_by_role[f"foot_{s}"])
                  for s in SIDES])
    ls = np.mean([leg(m.rest_pos, roles[f"thigh_{s}"], roles[f"shin_{s}"], roles[f"foot_{s}"]) for s in SIDES])
    scale = lt / ls
    qpos[:, h.root_pos_slice] = scale * m.positions[:, roles["pelvis"]]
    qpos[:, 2] -= floor_offsets(h, qpos, fps)
    levelled = {}
    if level_feet:
        qpos, levelled = level_stance_feet(h, qpos, fps)

    qvel = finite_difference_qvel(h, qpos, fps)
    src_ids = [src_of[b] for b in bodies]
    src_rel = scale * (m.positions[:, src_ids] - m.positions[:, [roles["pelvis"]]])
    return Reference(qpos=qpos, qvel=qvel, fps=fps, source=m.source, subject=m.subject, source_pos=src_rel,
                     meta={"scale": float(scale), **m.meta, **({"foot_levelling_deg": levelled} if level_feet else {})})


def euler_order(hinges) -> str:
    """The intrinsic Euler order of a body's three hinges (their axes, in chain order: e.g. ``"YXZ"``)."""
    return "".join("XYZ"[int(np.argmax(np.abs(x.axis)))] for x in hinges)


def _two_vector_orientation(d_rest, a_rest, upper, lower, fallback, straight_deg: float = 15.0):
    """Per frame, the rotation taking the rest bone ``d_rest`` onto ``upper`` and the rest hinge axis
    ``a_rest`` onto the normal of the (upper, lower) plane. Where the limb is nearly straight the plane is
    ill-defined, and the normal blends into the one ``fallback`` implies. Shapes: (T, 3) / (T, 4)."""
    T = len(upper)
    u = upper / np.linalg.norm(upper, axis=-1, keepdims=True)
    n_fb = quat_rotate(fallback, np.broadcast_to(a_rest, (T, 3)))
    n_geo = np.cross(upper, lower)
    sin = np.linalg.norm(n_geo, axis=-1) / (np.linalg.norm(upper, axis=-1) * np.linalg.norm(lower, axis=-1) + 1e-12)
    n_geo = n_geo / (np.linalg.norm(n_geo, axis=-1, keepdims=True) + 1e-12)
    n_geo *= np.where(np.sum(n_geo * n_fb, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    lam = np.clip(sin / np.sin(np.deg2rad(straight_deg)), 0.0, 1.0)[:, None]
    n = lam * n_geo + (1 - lam) * n_fb
    n = n - np.sum(n * u, axis=-1, keepdims=True) * u
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    d = d_rest / np.linalg.norm(d_rest)
    a = a_rest - (a_rest @ d) * d
    a /= np.linalg.norm(a)
    rest = np.stack([d, a, np.cross(d, a)], axis=1)          # columns
    cur = np.stack([u, n, np.cross(u, n)], axis=2)           # (T, 3, 3) columns
    return quat_continuous(quat_from_matrix(cur @ rest.T))


#: A foot moving slower than this (horizontally, m/s) is taken to be standing on something.
STANCE_SPEED = 0.35
#: Window (s) of the running median that turns stance-foot heights into a slowly varying floor.
FLOOR_WINDOW_S = 1.0
#: Deepest a geom may reach below the floor after grounding (m); rigid box feet dip at toe-off.
MAX_PENETRATION = 0.015


def floor_offsets(h: Humanoid, qpos: np.ndarray, fps: float) -> np.ndarray:
    """Per-frame height to subtract from the root so that standing feet rest on z = 0. Shape: (T,)

    The simulator's ground is one flat plane, but mocap floors drift, subjects step onto props, and a
    retargeted leg is never exactly the subject's. So the floor is estimated from the feet: wherever a
    foot stands still its sole should touch z = 0; a running median over ``FLOOR_WINDOW_S`` keeps the
    correction slow (a jump keeps its flight), flight phases are bridged linearly, and no geom is
    let below ``-MAX_PENETRATION``.
    """
    T = len(qpos)
    foot_ids = [h.end_effectors["foot_l"], h.end_effectors["foot_r"]]
    soles = h.geom_bottoms(qpos, h.foot_geoms)                         # (T, 2)
    lowest = h.lowest_points(qpos)                                      # (T,)
    feet = h.body_positions(qpos, [h.model.body(i).name for i in foot_ids])  # (T, 2, 3)
    vel = np.zeros((T, 2))
    if T > 1:
        vel[1:-1] = np.linalg.norm(feet[2:, :, :2] - feet[:-2, :, :2], axis=-1) * fps / 2
        vel[0], vel[-1] = vel[1], vel[-2]
    stance = vel < STANCE_SPEED
    sample = np.where(stance, soles, np.inf).min(axis=1)
    has = np.isfinite(sample)
    if not has.any():
        return np.full(T, lowest.min())
    half = max(1, int(round(FLOOR_WINDOW_S * fps / 2)))
    idx = np.flatnonzero(has)
    med = np.array([np.median(sample[idx[(idx >= t - half) & (idx <= t + half)]]) if
                    ((idx >= t - half) & (idx <= t + half)).any() else np.nan for t in range(T)])
    ok = np.isfinite(med)
    offset = np.interp(np.arange(T), np.flatnonzero(ok), med[ok])
    return np.minimum(offset, lowest + MAX_PENETRATION)


#: A foot stands where it moves slower than STANCE_SPEED and its sole is within this of the body's lowest point (m).
STANCE_SOLE_MARGIN = 0.03
#: Fewest standing frames a foot needs before its sole is levelled (fewer: the foot is left as it is).
MIN_STANCE_FRAMES = 10


def stance_frames(h: Humanoid, qpos: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Where each foot stands: slower than ``STANCE_SPEED`` horizontally (central differences) with its sole
    within ``STANCE_SOLE_MARGIN`` of the body's lowest point. Shape: (T, 2) bool, left then right."""
    T = len(qpos)
    feet = h.body_positions(qpos, [h.body_by_role["foot_l"], h.body_by_role["foot_r"]])
    vel = np.zeros((T, 2))
    if T > 2:
        vel[1:-1] = np.linalg.norm(feet[2:, :, :2] - feet[:-2, :, :2], axis=-1) * fps / 2
        vel[0], vel[-1] = vel[1], vel[-2]
    soles = h.geom_bottoms(qpos, h.foot_geoms)
    return (vel < STANCE_SPEED) & (soles <= h.lowest_points(qpos)[:, None] + STANCE_SOLE_MARGIN)


def sole_up_in_foot_frames(h: Humanoid, qpos: np.ndarray) -> np.ndarray:
    """The world's up direction in each foot's frame (the sole's normal at rest is the foot's +z: a flat sole
    sees (0, 0, 1)). Shape: (T, 2, 3), left then right."""
    ids = [h.body_id(h.body_by_role["foot_l"]), h.body_id(h.body_by_role["foot_r"])]
    d = h.make_data()
    out = np.empty((len(qpos), 2, 3))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(h.model, d)
        out[t] = d.xmat[ids].reshape(2, 3, 3)[:, 2, :]   # row z of R = world z in the body frame
    return out


def level_stance_feet(h: Humanoid, qpos: np.ndarray, fps: float = FPS) -> tuple[np.ndarray, dict[str, float]]:
    """Turn each foot by one constant rotation so that, on average over the frames it stands
    (:func:`stance_frames`), its sole lies flat on the floor; then ground the take again (:func:`floor_offsets`).

    Why: a source rig's foot bone (ankle to toe joint) rarely matches the humanoid's box foot, so copied
    rotations stand the retargeted foot on an edge or its toes — 18-27° off flat on average in stance over
    the CMU and Bandai takes, which a PD controller must fight at every step. The turn is the smallest rotation
    taking the mean world-up (seen from the foot in stance) to the foot's +z, applied in the foot's own frame,
    so the foot's motion relative to itself is unchanged. A foot with fewer than ``MIN_STANCE_FRAMES`` standing
    frames is left alone. Returns the new qpos (T, nq) and each foot's turn in degrees (body name -> deg)."""
    q = np.array(qpos, dtype=float, copy=True)
    stance = stance_frames(h, q, fps)
    up = sole_up_in_foot_frames(h, q)
    turned = {}
    z = np.array([0.0, 0.0, 1.0])
    for k, role in enumerate(("foot_l", "foot_r")):
        body = h.body_by_role[role]
        if stance[:, k].sum() < MIN_STANCE_FRAMES:
            continue
        u = up[stance[:, k], k].mean(axis=0)
        u /= np.linalg.norm(u)
        hs = h.hinges_of(body)
        order = euler_order(hs)
        addr = [x.qpos_addr for x in hs]
        c = quat_between(z, u)                      # the foot turned by c sees world up along its +z
        local = quat_mul(euler_to_quat(q[:, addr], order), np.broadcast_to(c, (len(q), 4)))
        q[:, addr] = center_turns(continuous_euler(local, order))
        turned[body] = float(np.degrees(np.arccos(np.clip(u @ z, -1.0, 1.0))))
    q[:, 2] -= floor_offsets(h, q, fps)
    return q, turned


def floor_contact(h: Humanoid, qpos: np.ndarray, fps: float = FPS, still: float = 0.2
                  ) -> tuple[np.ndarray, np.ndarray]:
    """How a take meets the floor: the sole heights at contact frames (a foot that is the lowest point of
    the body and moves slower than ``still`` m/s), and every frame's lowest point. Shapes: (C,), (T,)"""
    lowest = h.geom_bottoms(qpos).min(axis=1)
    soles = h.geom_bottoms(qpos, h.foot_geoms)
    feet = h.body_positions(qpos, [h.body_by_role["foot_l"], h.body_by_role["foot_r"]])
    speed = np.zeros(soles.shape)
    speed[1:] = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps
    contact = (speed < still) & (soles <= lowest[:, None] + 1e-9)
    return soles[contact], lowest


def finite_difference_qvel(h: Humanoid, qpos: np.ndarray, fps: float) -> np.ndarray:
    """Forward differences in MuJoCo's tangent space (root angular velocity in the body frame)."""
    T = len(qpos)
    qvel = np.zeros((T, h.nv))
    for t in range(T - 1):
        mujoco.mj_differentiatePos(h.model, qvel[t], 1.0 / fps, qpos[t], qpos[t + 1])
    if T > 1:
        qvel[-1] = qvel[-2]
    return qvel


def joint_position_error(h: Humanoid, ref: Reference) -> np.ndarray:
    """Per-frame, per-body distance (m) between the humanoid's body origins and the matched source
    joints, both relative to the root. Shape: (T, B)"""
    pos = h.body_positions(ref.qpos)
    rel = pos - pos[:, [h.body_names.index(h.root_body)]]
    return np.linalg.norm(rel - ref.source_pos, axis=-1)
