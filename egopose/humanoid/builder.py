"""Build an MJCF humanoid from a skeleton, by the rules of the paper (Sec. 4.4) and the authors' model.

Rules (documented in docs/humanoid.md):

* one body per kept joint: pelvis (root, free joint), thigh/shin/foot per leg, the spine and neck chains,
  the head, clavicle/upper arm/forearm/hand per arm. Fingers, thumbs, toes and end sites are dropped
  (the foot box covers the toes, the hand capsule the fingers); links between the pelvis and the hips
  are fused into the pelvis; joints with zero-length bones (all children at the joint itself) are merged
  into their children, which is exact because their rotation only turns the children about that point.
* three hinges per joint (body x, y, z axes, the bone's own axis in the middle of the Euler order so
  that gimbal lock needs a 90° twist), one hinge at the knees and elbows (flexion axis ``forward × bone``).
* capsules sized from the bones, box feet; every geom size at least :data:`MIN_GEOM_SIZE` (a foot bone of
  no length still gets a box under the ankle); armature 0.01, no stiffness or damping. The MJCF is
  compiled before it is returned, so a skeleton MuJoCo cannot take is reported against its own file.
* PD gains kp ∈ [50, 500] by body group, kd = 0.1·kp, torque limit = kp · 1 rad; written as MuJoCo
  position actuators (kp, kv) with the force range as torque limit.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from egopose.errors import InputError
from egopose.mocap.motion import Motion
from egopose.mocap.naming import SIDES, Roles

#: kp per body group (N·m/rad). Legs and spine high, arms and head low (paper Sec. 4.4).
KP = {"thigh": 500.0, "shin": 500.0, "foot": 400.0, "spine": 500.0, "neck": 150.0, "head": 60.0,
      "clavicle": 150.0, "upperarm": 150.0, "forearm": 100.0, "hand": 50.0}
KD_RATIO = 0.1
TORQUE_PER_KP = 1.0  # torque limit = kp × 1 rad
ARMATURE = 0.01
#: Capsule radii (m) for a 1.7 m tall skeleton; scaled with the skeleton's height.
RADIUS = {"pelvis": 0.095, "thigh": 0.075, "shin": 0.052, "spine": 0.1, "neck": 0.05, "head": 0.1,
          "clavicle": 0.045, "upperarm": 0.045, "forearm": 0.037, "hand": 0.03}
FOOT_HALF_WIDTH = 0.045
TRUNK_HALF_WIDTH_LOW = 0.06   # half-length of the lateral trunk capsule of the lowest spine body
TRUNK_HALF_WIDTH_HIGH = 0.08  # ... and of the ones above it (the chest)
SOLE_BELOW_TOE = 0.025   # sole this far below the toe joint centre (m, at 1.7 m)
HEEL_BEHIND_ANKLE = 0.05
CAMERA_TILT_DEG = 0.0  # head camera pitch below the head's rest forward axis
KNEE_RANGE_DEG = (-10.0, 165.0)
ELBOW_RANGE_DEG = (-10.0, 165.0)
REF_HEIGHT = 1.7
#: Smallest half-size or radius of any geom (m): MuJoCo rejects geoms with a size that is not positive.
MIN_GEOM_SIZE = 0.005
END_EFFECTORS = ("foot_l", "foot_r", "hand_l", "hand_r", "head")


@dataclass
class BodySpec:
    name: str
    role: str          # e.g. "thigh_l", "spine:1/3", "pelvis"
    group: str         # gain / radius group: "thigh", "spine", ...
    parent: int        # index into the body list, -1 for the root
    pos: np.ndarray    # rest position (world)
    end: np.ndarray    # rest position of the far end of the bone (world)
    hinges: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (suffix, axis)


def _unit(v):
    return v / np.linalg.norm(v)


def _bone_axis_order(d: np.ndarray) -> str:
    k = int(np.argmax(np.abs(d)))
    rest = [a for a in range(3) if a != k]
    return "xyz"[rest[0]] + "xyz"[k] + "xyz"[rest[1]]


def plan_bodies(motion: Motion, roles: Roles) -> list[BodySpec]:
    """Choose the humanoid's bodies from a canonical (z-up, +x forward, metres) rest pose."""
    P = motion.rest_pos
    names = motion.names
    far_end = motion.far_end  # leaf-type roles end at the farthest rest point of their subtree

    bodies: list[BodySpec] = []
    by_joint: dict[int, int] = {}

    def add(j, role, group, parent_joint, end):
        parent = -1 if parent_joint is None else by_joint[parent_joint]
        bodies.append(BodySpec(names[j], role, group, parent, P[j].copy(), np.asarray(end, float).copy()))
        by_joint[j] = len(bodies) - 1

    pel = roles["pelvis"]
    add(pel, "pelvis", "pelvis", None, P[pel])
    for s in SIDES:
        add(roles[f"thigh_{s}"], f"thigh_{s}", "thigh", pel, P[roles[f"shin_{s}"]])
        add(roles[f"shin_{s}"], f"shin_{s}", "shin", roles[f"thigh_{s}"], P[roles[f"foot_{s}"]])
        add(roles[f"foot_{s}"], f"foot_{s}", "foot", roles[f"shin_{s}"], far_end(roles[f"foot_{s}"]))
    chain = [("spine", j, k, len(roles.spine)) for k, j in enumerate(roles.spine)] + \
            [("neck", j, k, len(roles.neck)) for k, j in enumerate(roles.neck)]
    up_chain = [j for _, j, _, _ in chain] + [roles["head"]]
    last_kept = pel
    for i, (group, j, k, n) in enumerate(chain):
        nxt = up_chain[i + 1]
        if np.linalg.norm(P[nxt] - P[j]) < 1e-3:
            continue  # zero-length bone: merged into its children
        add(j, f"{group}:{k}/{n}", group, last_kept, P[nxt])
        last_kept = j
    top_spine = last_kept
    head = roles["head"]
    add(head, "head", "head", top_spine, far_end(head))
    # arms hang from the last kept spine body below the neck
    arm_parent = max((by_joint[j] for j in roles.spine if j in by_joint), default=0)
    arm_parent_joint = next(j for j, b in by_joint.items() if b == arm_parent)
    for s in SIDES:
        prev = arm_parent_joint
        if roles.get(f"clavicle_{s}") is not None:
            add(roles[f"clavicle_{s}"], f"clavicle_{s}", "clavicle", prev, P[roles[f"upperarm_{s}"]])
            prev = roles[f"clavicle_{s}"]
        add(roles[f"upperarm_{s}"], f"upperarm_{s}", "upperarm", prev, P[roles[f"forearm_{s}"]])
        add(roles[f"forearm_{s}"], f"forearm_{s}", "forearm", roles[f"upperarm_{s}"], P[roles[f"hand_{s}"]])
        add(roles[f"hand_{s}"], f"hand_{s}", "hand", roles[f"forearm_{s}"], far_end(roles[f"hand_{s}"]))

    fwd = np.array([1.0, 0.0, 0.0])
    for b in bodies:
        if b.role == "pelvis":
            continue
        d = b.end - b.pos
        if np.linalg.norm(d) < 1e-6:
            d = np.array([0.0, 0.0, 1.0])
        if b.group in ("shin", "forearm"):
            axis = np.cross(fwd, d) if b.group == "shin" else np.cross(d, fwd)
            b.hinges = [("", _unit(axis))]
        else:
            b.hinges = [(a, np.eye(3)["xyz".index(a)]) for a in _bone_axis_order(d)]
    return bodies


def _f(v) -> str:
    return " ".join(f"{x:.6g}" for x in np.atleast_1d(v))


def build_mjcf(motion: Motion, roles: Roles, model_name: str = "egopose_humanoid", source_note: str = "") -> str:
    """MJCF text of the humanoid for a canonical rest pose (see module docstring)."""
    bodies = plan_bodies(motion, roles)
    pts = np.concatenate([motion.rest_pos, motion.end_pos])
    height = float(pts[:, 2].max() - pts[:, 2].min())
    k = height / REF_HEIGHT
    idx = {b.role: i for i, b in enumerate(bodies)}
    kids = {i: [c for c, b in enumerate(bodies) if b.parent == i] for i in range(-1, len(bodies))}
    sole_z = {s: bodies[idx[f"foot_{s}"]].end[2] - SOLE_BELOW_TOE * k for s in SIDES}
    floor_offset = min(sole_z.values())  # put the rest pose's soles on z = 0

    lines: list[str] = []
    w = lines.append

    def geoms(i, ind):
        b = bodies[i]
        rel_end = b.end - b.pos
        if b.role == "pelvis":
            a = bodies[idx["thigh_l"]].pos - b.pos
            c = bodies[idx["thigh_r"]].pos - b.pos
            r = max(RADIUS["pelvis"] * k, MIN_GEOM_SIZE)
            if np.linalg.norm(a - c) < 1e-6:  # hips at one point: a ball
                w(f'{ind}<geom name="{b.name}" type="sphere" pos="{_f(a)}" size="{r:.4g}"/>')
            else:
                w(f'{ind}<geom name="{b.name}" type="capsule" fromto="{_f(a)} {_f(c)}" size="{r:.4g}"/>')
            return
        if b.group == "foot":
            s = b.role[-1]
            x0 = -HEEL_BEHIND_ANKLE * k
            x1 = max(rel_end[0], x0 + 2 * MIN_GEOM_SIZE)  # the toe ahead of the heel
            z0 = sole_z[s] - b.pos[2]
            z1 = max(0.02 * k, z0 + 2 * MIN_GEOM_SIZE)   # the top above the sole
            half = np.array([(x1 - x0) / 2, max(FOOT_HALF_WIDTH * k, MIN_GEOM_SIZE), (z1 - z0) / 2])
            ctr = np.array([(x1 + x0) / 2, rel_end[1] / 2, (z1 + z0) / 2])
            w(f'{ind}<geom name="{b.name}" type="box" pos="{_f(ctr)}" size="{_f(half)}"/>')
            return
        r = max(RADIUS[b.group] * k, MIN_GEOM_SIZE)
        length = np.linalg.norm(rel_end)
        if length < 1e-6:
            w(f'{ind}<geom name="{b.name}" type="sphere" size="{r:.4g}"/>')
            return
        u = rel_end / length
        if b.group == "spine":  # the trunk: a capsule across the body at the middle of the bone
            hw = (TRUNK_HALF_WIDTH_LOW if b.role.startswith("spine:0") else TRUNK_HALF_WIDTH_HIGH) * k
            mid = 0.5 * rel_end
            w(f'{ind}<geom name="{b.name}" type="capsule" fromto="{_f(mid + [0, hw, 0])} {_f(mid - [0, hw, 0])}" '
              f'size="{r:.4g}"/>')
            return
        if b.group == "head":  # the skull: a sphere around the middle of the head bone
            w(f'{ind}<geom name="{b.name}" type="sphere" pos="{_f(0.5 * rel_end)}" size="{r:.4g}"/>')
            return
        else:
            trim = min(0.5 * r, 0.25 * length)
            a, c = u * trim, rel_end - u * trim
        w(f'{ind}<geom name="{b.name}" type="capsule" fromto="{_f(a)} {_f(c)}" size="{r:.4g}"/>')

    def emit(i, ind):
        b = bodies[i]
        pos = b.pos - (bodies[b.parent].pos if b.parent >= 0 else np.array([0.0, 0.0, floor_offset]))
        w(f'{ind}<body name="{b.name}" pos="{_f(pos)}">')
        if b.parent < 0:
            w(f'{ind}  <freejoint name="{b.name}"/>')
        for suffix, axis in b.hinges:
            jname = f"{b.name}_{suffix}" if suffix else b.name
            if b.group in ("shin", "forearm"):
                lo, hi = KNEE_RANGE_DEG if b.group == "shin" else ELBOW_RANGE_DEG
                rng = f' limited="true" range="{np.deg2rad(lo):.4f} {np.deg2rad(hi):.4f}"'
            else:
                rng = ' limited="false"'
            w(f'{ind}  <joint name="{jname}" type="hinge" axis="{_f(axis)}"{rng}/>')
        geoms(i, ind + "  ")
        if b.role == "head":
            L = np.linalg.norm(b.end - b.pos)
            r = max(RADIUS["head"] * k, MIN_GEOM_SIZE)
            mount = np.array([0.9 * r, 0.0, 0.55 * L])
            w(f'{ind}  <site name="head_camera_mount" pos="{_f(mount)}" size="0.01" rgba="1 0 0 0.5"/>')
            # looks along +x, image up = +z, level with the head: mocap heads are carried about 24° below
            # the rest pose (median over the embedded takes), so in motion the view looks ~24° down
            tilt = np.deg2rad(CAMERA_TILT_DEG)
            xa = np.array([0.0, -1.0, 0.0])
            ya = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
            w(f'{ind}  <camera name="egocentric" pos="{_f(mount)}" xyaxes="{_f(xa)} {_f(ya)}" fovy="100"/>')
        if b.role in END_EFFECTORS:
            w(f'{ind}  <site name="{b.role}_end" pos="{_f(b.end - b.pos)}" size="0.01" rgba="0 1 0 0.5"/>')
        for c in kids[i]:
            emit(c, ind + "  ")
        w(f"{ind}</body>")

    emit(0, "    ")
    body_xml = "\n".join(lines)

    act = []
    custom = []
    for b in bodies:
        custom.append(f'    <text name="role:{b.name}" data="{b.role}"/>')
        custom.append(f'    <numeric name="end:{b.name}" data="{_f(b.end - b.pos)}"/>')
        for suffix, _ in b.hinges:
            jname = f"{b.name}_{suffix}" if suffix else b.name
            kp = KP[b.group]
            tl = kp * TORQUE_PER_KP
            act.append(f'    <position name="{jname}" joint="{jname}" kp="{kp:g}" kv="{kp * KD_RATIO:g}" '
                       f'forcelimited="true" forcerange="{-tl:g} {tl:g}" ctrllimited="false"/>')
    note = f"\n  <!-- {source_note} -->" if source_note else ""
    xml = f"""<mujoco model={quoteattr(model_name)}>{note}
  <!-- Built by egopose.humanoid.builder: the rules are in docs/humanoid.md. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{1 / 450:.10f}" integrator="implicitfast"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <default>
    <joint armature="{ARMATURE}" damping="0" stiffness="0"/>
    <geom contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001" density="1000" rgba="0.8 0.6 0.4 1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" size="50 50 1" material="grid" contype="0" conaffinity="1"/>
{body_xml}
  </worldbody>
  <actuator>
{chr(10).join(act)}
  </actuator>
  <custom>
    <text name="egopose:height" data="{height:.4f}"/>
{chr(10).join(custom)}
  </custom>
</mujoco>
"""
    check_mjcf(xml, motion.source)
    return xml


def check_mjcf(xml: str, source: str) -> None:
    """Compile the MJCF text with MuJoCo (from the string: no file, so no temporary path in a message).

    Raises:
        InputError: naming ``source`` (the skeleton the humanoid was built from) with MuJoCo's reason.
    """
    import mujoco

    try:
        mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise InputError(source, f"the humanoid built from this skeleton is not a valid MuJoCo model: "
                         f"{str(e).strip()}") from None


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
