"""Find which joint of a rig plays which anatomical role.

Rigs name their joints differently (CMU BVH ``LeftUpLeg``/``LeftLeg``, CMU ASF ``lfemur``/``ltibia``,
Mixamo ``mixamorig:LeftUpLeg``, Blender ``thigh.L``/``shin.L``, SMPL ``L_Hip``/``L_Knee``, the 131-series
CMU conversion ``LeftHip``/``LeftKnee``). Names are used only for a few unambiguous anchors — the
knees, the elbows and the head — and for telling left from right; everything else follows from the
tree structure: the thigh is the knee's parent, the foot its child, the spine is the path from the
pelvis to the joint the arms hang from, and so on. A rig with no joint named head (Rigify's
``spine.006``) has its head at the top of the chain that continues above the arms; a rig without hand
joints gets hands at its forearms' ends (:func:`leaf_forearms`, which the loader turns into end joints).
A user mapping file can set any role by hand.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from egopose.errors import InputError

SIDES = ("l", "r")
LIMB_ROLES = ("thigh", "shin", "foot", "clavicle", "upperarm", "forearm", "hand")
#: Every role the retargeter can use. Chains (``spine``, ``neck``) are ordered from the pelvis upward.
ROLES = ("pelvis", "head", "spine", "neck") + tuple(f"{r}_{s}" for r in LIMB_ROLES for s in SIDES)
REQUIRED = ("pelvis", "head") + tuple(f"{r}_{s}" for r in ("thigh", "shin", "foot", "upperarm", "forearm", "hand")
                                      for s in SIDES)

_SHIN = re.compile(r"(knee|shin|tibia|calf|lowerleg|lower_leg|leg_lower|leg\.lower|crus|(?<!up)(?<!upper)(?<!_)leg)$")
_FOREARM = re.compile(r"(forearm|fore_arm|elbow|radius|lowerarm|lower_arm|arm_lower|arm\.lower|ulna)$")
_HEAD = re.compile(r"^head$")


def normalize(name: str) -> str:
    """Lower-case, namespace (``mixamorig:``) removed, side markers removed."""
    n = name.split(":")[-1].split("|")[-1]
    n = re.sub(r"([._\- ]?(left|right)[._\- ]?)", "", n, flags=re.I)
    n = re.sub(r"(^[lr](?=[_.\- ]))|((?<=[_.\- ])[lr]$)", "", n, flags=re.I)
    n = re.sub(r"[._\- ]+$|^[._\- ]+", "", n)
    n = n.lower()
    # CMU ASF style: a leading l/r before a lower-case bone word (lfemur, rtibia, lradius, rclavicle ...)
    m = re.match(r"^[lr](femur|tibia|foot|toes|hipjoint|radius|humerus|clavicle|wrist|hand|fingers|thumb)$", n)
    if m:
        n = m.group(1)
    return n


def side_of(name: str) -> str | None:
    """``"l"``, ``"r"`` or ``None`` from a joint name's side marker."""
    n = name.split(":")[-1].split("|")[-1]
    if re.search(r"left", n, re.I):
        return "l"
    if re.search(r"right", n, re.I):
        return "r"
    if re.search(r"(^|[_.\- ])[lL]([_.\- ]|$)", n) or re.match(r"^L(?=[A-Z_])", n):
        return "l"
    if re.search(r"(^|[_.\- ])[rR]([_.\- ]|$)", n) or re.match(r"^R(?=[A-Z_])", n):
        return "r"
    if re.match(r"^l(femur|tibia|foot|toes|hipjoint|radius|humerus|clavicle|wrist|hand|fingers|thumb)", n):
        return "l"
    if re.match(r"^r(femur|tibia|foot|toes|hipjoint|radius|humerus|clavicle|wrist|hand|fingers|thumb)", n):
        return "r"
    return None


@dataclass
class Roles:
    """Joint indices by role. ``spine`` and ``neck`` are chains from the pelvis upward."""

    index: dict[str, int] = field(default_factory=dict)
    spine: list[int] = field(default_factory=list)
    neck: list[int] = field(default_factory=list)
    hip_links: list[int] = field(default_factory=list)

    def get(self, role: str) -> int | None:
        return self.index.get(role)

    def __getitem__(self, role: str) -> int:
        return self.index[role]

    def role_of(self) -> dict[int, str]:
        out = {j: r for r, j in self.index.items()}
        for k, j in enumerate(self.spine):
            out[j] = f"spine:{k}/{len(self.spine)}"
        for k, j in enumerate(self.neck):
            out[j] = f"neck:{k}/{len(self.neck)}"
        return out


def _anchors(pattern: re.Pattern, names: list[str], parents: np.ndarray) -> list[int]:
    """Joints whose normalised name matches ``pattern``, keeping the proximal-most match of each chain
    (twist helpers below a knee or an elbow match too)."""
    cands = [j for j, n in enumerate(names) if pattern.search(normalize(n))]

    def below_another(j):
        a = parents[j]
        while a >= 0:
            if a in cands:
                return True
            a = parents[a]
        return False

    return [j for j in cands if not below_another(j)]


def leaf_forearms(names: list[str], parents: np.ndarray, mapping: dict | None = None) -> list[int]:
    """Forearms with no joint below them (rigs without hand joints), one per side: their bones' ends are
    where the hands go. Sides whose hand a mapping file sets are left alone."""
    parents = np.asarray(parents)
    joints = (mapping or {}).get("joints", {})
    by_role = {role: names.index(src) for src, role in joints.items() if src in names}
    out = []
    for s in SIDES:
        if f"hand_{s}" in by_role:
            continue
        j = by_role.get(f"forearm_{s}")
        if j is None:
            j = next((c for c in _anchors(_FOREARM, names, parents) if side_of(names[c]) == s), None)
        if j is not None and not (parents == j).any():
            out.append(j)
    return out


def load_mapping(path: str | Path | None) -> dict:
    """Read a mapping file: JSON or YAML with keys ``joints`` ({source joint: role}), optional ``unit``
    (metres per file unit) and ``up`` (``x``/``y``/``z``, optionally signed)."""
    if path is None:
        return {}
    path = Path(path)
    if not path.exists():
        raise InputError(path, "mapping file not found")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as e:  # noqa: BLE001 - report any parse error as bad input
        raise InputError(path, f"cannot parse mapping file: {e}") from None
    if not isinstance(data, dict):
        raise InputError(path, "mapping file must hold a mapping with a 'joints' key")
    joints = data.get("joints", {})
    if not isinstance(joints, dict):
        raise InputError(path, "'joints' must map source joint names to roles")
    for src, role in joints.items():
        base = str(role).split(":")[0]
        if base not in ROLES and role not in ("ignore",):
            raise InputError(path, f"unknown role {role!r} for joint {src!r}; roles: {', '.join(ROLES)}, ignore")
    return data


def find_roles(names: list[str], parents: np.ndarray, rest_pos: np.ndarray, source: str = "",
               mapping: dict | None = None) -> Roles:
    """Assign anatomical roles to the joints of one rig (see module docstring).

    Raises:
        InputError: listing the roles that could not be placed, with the rig's joint names.
    """
    mapping = mapping or {}
    manual = {}
    for src, role in mapping.get("joints", {}).items():
        if src not in names:
            raise InputError(source, f"mapping names joint {src!r}, which this rig does not have")
        manual[role] = names.index(src)
    J = len(names)
    children = [[c for c in range(J) if parents[c] == j] for j in range(J)]
    norm = [normalize(n) for n in names]

    def depth(j):
        d = 0
        while parents[j] >= 0:
            j = parents[j]
            d += 1
        return d

    def ancestors(j):
        out = []
        while parents[j] >= 0:
            j = parents[j]
            out.append(j)
        return out

    def subtree(j):
        out = [j]
        for c in children[j]:
            out += subtree(c)
        return out

    def length(a, b):
        return float(np.linalg.norm(rest_pos[a] - rest_pos[b]))

    def main_child(j):
        cs = children[j]
        if not cs:
            return None
        return max(cs, key=lambda c: (len(subtree(c)), length(c, j)))

    def proximal(j):
        """The parent, skipping joints that sit at the same place (zero-length bones)."""
        p = parents[j]
        while p >= 0 and length(p, j) < 1e-6 and parents[p] >= 0 and len(children[p]) == 1:
            p = parents[p]
        return p

    roles = Roles()
    idx = roles.index
    for role, j in manual.items():
        if not role.startswith(("spine", "neck")) and role != "ignore":
            idx[role] = j

    def pair(pattern, role):
        if f"{role}_l" in idx and f"{role}_r" in idx:
            return
        for j in _anchors(pattern, names, parents):
            s = side_of(names[j])
            if s is not None and f"{role}_{s}" not in idx:
                idx[f"{role}_{s}"] = j

    pair(_SHIN, "shin")
    pair(_FOREARM, "forearm")
    if "head" not in idx:
        heads = [j for j in range(J) if _HEAD.search(norm[j])]
        if heads:
            idx["head"] = min(heads, key=depth)
    # each limb from its anchor: the bone above is the anchor's parent, the one below its main child
    for s in SIDES:
        for anchor, above, below in (("shin", "thigh", "foot"), ("forearm", "upperarm", "hand")):
            if f"{anchor}_{s}" in idx:
                k = idx[f"{anchor}_{s}"]
                idx.setdefault(f"{above}_{s}", proximal(k))
                c = main_child(k)
                if c is not None:
                    idx.setdefault(f"{below}_{s}", c)

    if "head" not in idx and all(f"thigh_{s}" in idx for s in SIDES):
        head = _top_of_trunk(idx, children, ancestors, subtree, length)
        if head is not None:
            idx["head"] = head
    if all(k in idx for k in ("thigh_l", "thigh_r", "head")):
        # pelvis: the deepest common ancestor of both thighs and the head
        common = set([idx["head"]] + ancestors(idx["head"]))
        for s in SIDES:
            common &= set([idx[f"thigh_{s}"]] + ancestors(idx[f"thigh_{s}"]))
        if common:
            idx.setdefault("pelvis", max(common, key=depth))
    if "pelvis" in idx and "head" in idx:
        path_up = [idx["head"]] + ancestors(idx["head"])
        path_up = path_up[: path_up.index(idx["pelvis"])][::-1] if idx["pelvis"] in path_up else []
        # path_up: joints from just above the pelvis to the head (inclusive)
        attach = []
        for s in SIDES:
            if f"upperarm_{s}" in idx:
                anc = ancestors(idx[f"upperarm_{s}"])
                on_path = [a for a in anc if a in path_up]
                if on_path:
                    attach.append(path_up.index(on_path[0]))
                    between = anc[: anc.index(on_path[0])]
                    long_enough = [a for a in between if length(a, main_child(a) or a) > 1e-6]
                    if long_enough:
                        idx.setdefault(f"clavicle_{s}", long_enough[0])
        top = max(attach) if attach else max(len(path_up) - 2, 0)
        manual_spine = sorted((r, j) for r, j in manual.items() if r.startswith("spine"))
        manual_neck = sorted((r, j) for r, j in manual.items() if r.startswith("neck"))
        roles.spine = [j for _, j in manual_spine] or path_up[: top + 1]
        roles.neck = [j for _, j in manual_neck] or [j for j in path_up[top + 1:] if j != idx["head"]]
        for s in SIDES:
            if f"thigh_{s}" in idx:
                t = idx[f"thigh_{s}"]
                roles.hip_links += [a for a in ancestors(t) if a != idx["pelvis"] and a in subtree(idx["pelvis"])
                                    and a not in path_up]

    missing = [r for r in REQUIRED if r not in idx]
    if not roles.spine and "pelvis" in idx:
        missing.append("spine")
    if missing:
        raise InputError(source, "cannot map this rig onto the humanoid: could not place "
                         + ", ".join(missing) + ". Joints in the file: " + ", ".join(names)
                         + ". Give the correspondence in a mapping file (--mapping FILE; see docs/mocap.md).")
    return roles


def _top_of_trunk(idx, children, ancestors, subtree, length) -> int | None:
    """The head of a rig with no joint named head: from the joint both legs hang from, follow the trunk
    (the child leading to both arms while there is one, then the longest chain that leads to no arm or
    leg) to its end. ``None`` when the trunk ends where the arms branch off (no joint above them)."""
    legs = [idx[f"thigh_{s}"] for s in SIDES]
    arms = [idx[f"upperarm_{s}"] for s in SIDES if f"upperarm_{s}" in idx]
    common = set([legs[0]] + ancestors(legs[0])) & set([legs[1]] + ancestors(legs[1]))
    if not common:
        return None
    j = max(common, key=lambda a: len(ancestors(a)))
    while True:
        cs = [c for c in children[j] if not any(g in subtree(c) for g in legs)]
        to_arms = [c for c in cs if arms and all(a in subtree(c) for a in arms)]
        if to_arms:
            j = to_arms[0]
            continue
        free = [c for c in cs if not any(a in subtree(c) for a in arms)]
        if not free:
            break
        j = max(free, key=lambda c: (len(subtree(c)), length(c, j)))
    if any(a in subtree(j) for a in arms) or j in legs or any(j in ancestors(g) for g in legs):
        return None
    return j
