"""Variants of the humanoid's MuJoCo model that an env can step (options, all off by default): joint ranges
from the mocap, self-collision and torque motors in place of PD. Each returns a modified copy; the humanoid's own model is never touched.

Self-collision: the builder's body geoms have ``contype=1 conaffinity=0`` and the floor ``contype=0
conaffinity=1``, so a body geom meets the floor and nothing else. With self-collision every pair of body
geoms may collide, except

* a parent and its child (MuJoCo's ``filterparent``, on by default: they share the joint between them), and
* bodies whose geoms already overlap in the rest pose (``qpos0``), which the geometry cannot tell apart from
  a real collision: on the default humanoid the base of the neck and the two clavicles, which meet at the top
  of the chest (4.6–6.5 cm deep). Such a group (the bodies overlapping one another, taken as a whole) gets a
  bit of its own (:func:`collision_masks`).

MuJoCo's broad phase also filters by per-body masks (``body_contype``, ``body_conaffinity``: the OR of the
body's geoms), set at compile time; the copy recomputes them.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np


def with_joint_ranges(m: mujoco.MjModel, ranges: np.ndarray) -> mujoco.MjModel:
    """A copy of ``m`` with every hinge the builder left unlimited limited to its row of ``ranges`` (H, 2),
    in hinge order (``qpos[7:]``); hinges that already have a range (knees, elbows) keep it."""
    m = copy.deepcopy(m)
    hinges = np.arange(1, m.njnt)  # joint 0 is the free root
    if len(ranges) != len(hinges):
        raise ValueError(f"{len(ranges)} ranges for {len(hinges)} hinges")
    for j, (lo, hi) in zip(hinges, ranges):
        if not m.jnt_limited[j]:
            m.jnt_limited[j] = 1
            m.jnt_range[j] = (lo, hi)
    return m


def rest_overlap_groups(m: mujoco.MjModel) -> list[list[int]]:
    """Groups of bodies (ids, sorted) whose geoms overlap in the rest pose, parent–child pairs left out: the
    connected components of the "overlaps" relation, with all of a model's body geoms set to collide."""
    m = _all_collide(m)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    links: dict[int, set[int]] = {}
    for c in d.contact[:d.ncon]:
        a, b = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        if a and b and c.dist < 0:
            links.setdefault(a, set()).add(b)
            links.setdefault(b, set()).add(a)
    groups, seen = [], set()
    for start in sorted(links):
        if start in seen:
            continue
        group, todo = set(), [start]
        while todo:
            x = todo.pop()
            if x not in group:
                group.add(x)
                todo.extend(links[x] - group)
        seen |= group
        groups.append(sorted(group))
    return groups


def collision_masks(num_groups: int) -> tuple[tuple[int, int], list[tuple[int, int]], int]:
    """Bit masks ``(contype, conaffinity)`` that let everything collide but the bodies within one group.

    Two geoms collide when ``contype1 & conaffinity2`` or ``contype2 & conaffinity1`` is not 0. Bit 0 is
    everyone's; group k owns bit k + 1: its geoms have contype = that bit and conaffinity = bit 0 and every
    other group's bit, so they meet everything but themselves. Returns (other body geoms' masks, each
    group's masks, the bits the floor's conaffinity must add)."""
    if num_groups > 30:
        raise ValueError(f"at most 30 rest-pose overlap groups fit the 32-bit masks, got {num_groups}")
    bits = [1 << (k + 1) for k in range(num_groups)]
    every = sum(bits)
    return (1, 1 | every), [(b, 1 | (every & ~b)) for b in bits], every


def with_self_collision(m: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of ``m`` whose body geoms collide with each other as well as with the floor (module docstring)."""
    groups = rest_overlap_groups(m)
    m = copy.deepcopy(m)
    body_geom = m.geom_bodyid > 0
    other, per_group, floor_bits = collision_masks(len(groups))
    m.geom_contype[body_geom], m.geom_conaffinity[body_geom] = other
    for group, (ct, ca) in zip(groups, per_group):
        sel = np.isin(m.geom_bodyid, group)
        m.geom_contype[sel], m.geom_conaffinity[sel] = ct, ca
    m.geom_conaffinity[~body_geom] |= floor_bits
    _body_masks(m)
    return m


def self_penetration(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    """How deep (m, ≥ 0) the deepest contact between two of the humanoid's bodies is, from the contacts of
    the last ``mj_forward`` or ``mj_collision`` (0 when the model has no self-collision)."""
    depth = 0.0
    for c in d.contact[:d.ncon]:
        if m.geom_bodyid[c.geom1] > 0 and m.geom_bodyid[c.geom2] > 0:
            depth = max(depth, -float(c.dist))
    return depth


def _all_collide(m: mujoco.MjModel) -> mujoco.MjModel:
    m = copy.deepcopy(m)
    body_geom = m.geom_bodyid > 0
    m.geom_contype[body_geom] = 1
    m.geom_conaffinity[body_geom] = 1
    _body_masks(m)
    return m


def _body_masks(m: mujoco.MjModel) -> None:
    """Recompute the per-body masks of the broad phase from the geoms' (MuJoCo's compiler does the same)."""
    m.body_contype[:] = 0
    m.body_conaffinity[:] = 0
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        m.body_contype[b] |= m.geom_contype[g]
        m.body_conaffinity[b] |= m.geom_conaffinity[g]


def with_torque_actuators(m: mujoco.MjModel) -> mujoco.MjModel:
    """Every position actuator turned into a torque motor: ctrl ∈ [−1, 1] times the joint's torque limit (its
    force range), no PD stiffness. The action space of control-based baselines without PD (VGAIL).

    The PD's damping kd stays as passive joint damping (``dof_damping``): without it a policy's exploration
    noise (σ = 0.1 of the limit) drives the light distal bodies unstable within 0.1 s (measured: NaN
    accelerations in every env by the third policy step); MuJoCo integrates joint damping implicitly."""
    m = copy.deepcopy(m)
    dof = m.jnt_dofadr[m.actuator_trnid[:, 0]]
    m.dof_damping[dof] += -m.actuator_biasprm[:, 2]  # kv of each position actuator (biasprm = [0, −kp, −kv])
    limit = np.maximum(np.abs(m.actuator_forcerange).max(axis=1), 1e-9)
    m.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
    m.actuator_biastype[:] = mujoco.mjtBias.mjBIAS_NONE
    m.actuator_gainprm[:] = 0.0
    m.actuator_gainprm[:, 0] = 1.0
    m.actuator_biasprm[:] = 0.0
    m.actuator_gear[:] = 0.0
    m.actuator_gear[:, 0] = limit
    m.actuator_ctrllimited[:] = 1
    m.actuator_ctrlrange[:] = [-1.0, 1.0]
    m.actuator_forcerange[:] = np.stack([-limit, limit], axis=1)
    return m
