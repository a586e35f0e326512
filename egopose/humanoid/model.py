"""The humanoid as the rest of egopose sees it: a MuJoCo model with named accessors.

Nothing outside this module indexes ``qpos`` by hand: ask for ``root_pos_slice``, ``hinge_qpos_addr``,
``end_effector_sites`` and friends instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from egopose.errors import InputError

DEFAULT_MODEL = "humanoid_cmu.xml"
#: End effectors in the order the rewards (Eq. 4) use them.
END_EFFECTOR_ROLES = ("foot_l", "foot_r", "hand_l", "hand_r", "head")


def default_model_path() -> Path:
    """The shipped default humanoid's MJCF file (``egopose/humanoid/assets/humanoid_cmu.xml``)."""
    return Path(str(resources.files("egopose.humanoid") / "assets" / DEFAULT_MODEL))


@dataclass(frozen=True)
class Hinge:
    """One actuated hinge joint: its name and body, its addresses in ``qpos`` and ``qvel``, its axis in the
    body frame, and the PD gains and torque limit of its position actuator (0 when it has none)."""

    name: str
    body: str
    qpos_addr: int
    dof_addr: int
    axis: np.ndarray
    kp: float
    kd: float
    torque_limit: float


class Humanoid:
    """A humanoid built by :mod:`egopose.humanoid.builder` (or any MJCF with the same metadata).

    Shapes: ``nq = 7 + H`` (free root: position, w-first quaternion; then H hinge angles),
    ``nv = 6 + H``.
    """

    def __init__(self, model: mujoco.MjModel, path: str = "<string>"):
        self.model = model
        self.path = path
        if model.njnt == 0 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise InputError(path, "humanoid must start with a free root joint")
        self._texts = {}
        for i in range(model.ntext):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TEXT, i)
            a, n = model.text_adr[i], model.text_size[i]
            self._texts[name] = bytes(model.text_data[a:a + n]).split(b"\0")[0].decode()
        self._roles = {k[5:]: v for k, v in self._texts.items() if k.startswith("role:")}
        if not self._roles:
            raise InputError(path, "not an egopose humanoid: no body roles in <custom> (build one with "
                             "'egopose humanoid build')")

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Humanoid":
        """Load an MJCF humanoid (default: :func:`default_model_path`); :class:`InputError` naming the file
        when it is missing, MuJoCo rejects it, or it is not an egopose humanoid."""
        path = default_model_path() if path is None else Path(path)
        if not path.exists():
            raise InputError(path, "humanoid model not found")
        try:
            model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as e:
            raise InputError(path, f"MuJoCo cannot load it: {e}") from None
        return cls(model, str(path))

    @classmethod
    def from_xml_string(cls, xml: str, path: str | Path) -> "Humanoid":
        """A humanoid from MJCF text (self-contained: no files it refers to), e.g. to check a model before it
        is written; ``path`` (where it will be) names it in errors and in :attr:`path`."""
        try:
            model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as e:
            raise InputError(path, f"MuJoCo cannot load it: {e}") from None
        return cls(model, str(path))

    # ---- sizes and slices -------------------------------------------------------------------
    @property
    def nq(self) -> int:
        """Size of ``qpos``: 7 (root position + w-first quaternion) + H hinge angles."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Size of ``qvel``: 6 (root linear + angular velocity) + H hinge velocities."""
        return self.model.nv

    @property
    def num_hinges(self) -> int:
        """H: the number of hinge joints (each has a PD actuator)."""
        return self.model.nq - 7

    #: root position (world, m) in ``qpos``
    root_pos_slice = slice(0, 3)
    #: root orientation (w-first quaternion) in ``qpos``
    root_quat_slice = slice(3, 7)
    #: root linear velocity (world, m/s) in ``qvel``
    root_linvel_slice = slice(0, 3)
    #: root angular velocity (body frame, rad/s) in ``qvel``
    root_angvel_slice = slice(3, 6)

    @property
    def hinge_qpos_slice(self) -> slice:
        """The hinge angles in ``qpos`` (H entries)."""
        return slice(7, self.model.nq)

    @property
    def hinge_dof_slice(self) -> slice:
        """The hinge velocities in ``qvel`` (H entries)."""
        return slice(6, self.model.nv)

    # ---- bodies ----------------------------------------------------------------------------------
    @cached_property
    def body_names(self) -> list[str]:
        """The humanoid's bodies in model order (the world body left out; the root first)."""
        return [self.model.body(i).name for i in range(1, self.model.nbody)]

    def body_id(self, name: str) -> int:
        """MuJoCo id of body ``name``; KeyError listing the bodies when there is none."""
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"no body {name!r}; bodies: {', '.join(self.body_names)}")
        return i

    def role(self, body: str) -> str:
        """The anatomical role of ``body`` (``pelvis``, ``thigh_l``, ``head``, ...; see :mod:`egopose.mocap.naming`)."""
        return self._roles[body]

    @cached_property
    def body_by_role(self) -> dict[str, str]:
        """Role -> body name (the inverse of :meth:`role`)."""
        return {r: b for b, r in self._roles.items()}

    @property
    def root_body(self) -> str:
        """The body of the free root joint (role ``pelvis``)."""
        return self.body_by_role["pelvis"]

    def parent(self, body: str) -> str | None:
        """Parent body of ``body``; ``None`` for the root."""
        p = self.model.body_parentid[self.body_id(body)]
        return None if p == 0 else self.model.body(p).name

    def rest_end(self, body: str) -> np.ndarray:
        """Far end of the body's bone in its own frame (rest pose). Shape: (3,)"""
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_NUMERIC, f"end:{body}")
        a, n = self.model.numeric_adr[i], self.model.numeric_size[i]
        return np.array(self.model.numeric_data[a:a + n])

    @cached_property
    def end_effectors(self) -> dict[str, int]:
        """Role -> body id for feet, hands and head (Eq. 4's end effectors)."""
        return {r: self.body_id(self.body_by_role[r]) for r in END_EFFECTOR_ROLES}

    @cached_property
    def head_camera(self) -> int:
        """MuJoCo id of the head-mounted camera ``egocentric`` (-1 if the model has none)."""
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "egocentric")

    @cached_property
    def head_camera_mount(self) -> int:
        """MuJoCo id of the site the head camera is mounted at (-1 if the model has none)."""
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "head_camera_mount")

    @cached_property
    def foot_geoms(self) -> list[int]:
        """Geom ids of the two feet's first geoms (their boxes): left, right."""
        return [int(self.model.body_geomadr[self.body_id(self.body_by_role[r])]) for r in ("foot_l", "foot_r")]

    @cached_property
    def body_geoms(self) -> np.ndarray:
        """Geom ids of the humanoid's own geoms (not the floor)."""
        return np.flatnonzero(self.model.geom_bodyid > 0)

    @property
    def total_mass(self) -> float:
        """Mass of the whole humanoid (kg)."""
        return float(self.model.body_subtreemass[1])

    @property
    def height(self) -> float:
        """Standing height of the rest pose (m), as the builder recorded it."""
        return float(self._texts["egopose:height"])

    # ---- hinges -----------------------------------------------------------------------------------
    @cached_property
    def hinges(self) -> list[Hinge]:
        """Every hinge joint in model order (the order of ``qpos[7:]``, actions and gains)."""
        m = self.model
        act = {m.actuator(i).name: i for i in range(m.nu)}
        out = []
        for j in range(1, m.njnt):
            name = m.joint(j).name
            a = act.get(name)
            kp = float(m.actuator_gainprm[a, 0]) if a is not None else 0.0
            kd = float(-m.actuator_biasprm[a, 2]) if a is not None else 0.0
            tl = float(m.actuator_forcerange[a, 1]) if a is not None else 0.0
            out.append(Hinge(name, m.body(m.jnt_bodyid[j]).name, int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j]),
                             m.jnt_axis[j].copy(), kp, kd, tl))
        return out

    @cached_property
    def data_ranges(self) -> np.ndarray:
        """Per hinge, the range (rad) that covers the training mocap's angles, stored beside the model file
        (:mod:`egopose.humanoid.ranges`); an :class:`InputError` naming that file when there is none or it
        belongs to another model. Shape: (H, 2)"""
        from egopose.humanoid.ranges import read_ranges

        return read_ranges(self.path, [h.name for h in self.hinges])

    @cached_property
    def leg_hinges(self) -> np.ndarray:
        """Which hinges move a leg (their body's role is a thigh, shin or foot); the rest move the trunk, neck,
        head and arms. Shape: (H,) bool"""
        legs = ("thigh", "shin", "foot")
        return np.array([self.role(h.body).split(":")[0].rsplit("_", 1)[0] in legs for h in self.hinges])

    def hinges_of(self, body: str) -> list[Hinge]:
        """The hinges of one body (3, or 1 at knees and elbows; none for the root)."""
        return [h for h in self.hinges if h.body == body]

    @cached_property
    def kp(self) -> np.ndarray:
        """Proportional PD gain per hinge (N·m/rad). Shape: (H,)"""
        return np.array([h.kp for h in self.hinges])

    @cached_property
    def kd(self) -> np.ndarray:
        """Derivative PD gain per hinge (N·m·s/rad). Shape: (H,)"""
        return np.array([h.kd for h in self.hinges])

    @cached_property
    def torque_limit(self) -> np.ndarray:
        """Actuator torque limit per hinge (N·m). Shape: (H,)"""
        return np.array([h.torque_limit for h in self.hinges])

    # ---- kinematics ------------------------------------------------------------------------------
    def make_data(self) -> mujoco.MjData:
        """A fresh ``MjData`` of this model."""
        return mujoco.MjData(self.model)

    def body_positions(self, qpos: np.ndarray, bodies: list[str] | None = None) -> np.ndarray:
        """World positions of ``bodies`` (default: all) for each pose. qpos: (T, nq) -> (T, B, 3)"""
        ids = [self.body_id(b) for b in (bodies or self.body_names)]
        d = self.make_data()
        out = np.empty((len(qpos), len(ids), 3))
        for t, q in enumerate(np.atleast_2d(qpos)):
            d.qpos[:] = q
            mujoco.mj_kinematics(self.model, d)
            out[t] = d.xpos[ids]
        return out

    def lowest_points(self, qpos: np.ndarray, geoms: np.ndarray | None = None) -> np.ndarray:
        """Lowest world z over ``geoms`` (default: all body geoms) per pose, geometry exact for
        spheres, capsules and boxes. qpos: (T, nq) -> (T,)"""
        return self.geom_bottoms(qpos, geoms).min(axis=1)

    def geom_bottoms(self, qpos: np.ndarray, geoms: np.ndarray | None = None) -> np.ndarray:
        """Lowest world z of each geom per pose. Shape: (T, G)"""
        m = self.model
        geoms = self.body_geoms if geoms is None else np.asarray(geoms)
        d = self.make_data()
        out = np.empty((len(qpos), len(geoms)))
        for t, q in enumerate(np.atleast_2d(qpos)):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            for k, g in enumerate(geoms):
                out[t, k] = _geom_bottom(m.geom_type[g], m.geom_size[g], d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3))
        return out

    def info(self) -> str:
        """A table of bodies, DoFs, gains and masses."""
        m = self.model
        rows = [f"humanoid {self.path}",
                f"bodies {m.nbody - 1}  DoF {m.nv} (root 6 + {self.num_hinges} hinges)  nq {m.nq}  "
                f"mass {self.total_mass:.1f} kg  height {self.height:.2f} m  timestep {m.opt.timestep:.6f} s",
                "",
                f"{'body':<16}{'role':<14}{'parent':<14}{'mass kg':>8}  {'DoF':>3}  {'kp':>6}  {'kd':>6}  {'tau max':>7}"]
        for b in self.body_names:
            hs = self.hinges_of(b)
            kp = f"{hs[0].kp:g}" if hs else "-"
            kd = f"{hs[0].kd:g}" if hs else "-"
            tl = f"{hs[0].torque_limit:g}" if hs else "-"
            dof = 6 if b == self.root_body else len(hs)
            rows.append(f"{b:<16}{self.role(b):<14}{(self.parent(b) or '-'):<14}{m.body_mass[self.body_id(b)]:>8.2f}"
                        f"  {dof:>3}  {kp:>6}  {kd:>6}  {tl:>7}")
        rows.append("")
        rows.append("end effectors: " + ", ".join(f"{r}={self.body_by_role[r]}" for r in END_EFFECTOR_ROLES)
                    + "; head camera: 'egocentric' on " + self.body_by_role["head"])
        return "\n".join(rows)


def _geom_bottom(gtype: int, size: np.ndarray, pos: np.ndarray, mat: np.ndarray) -> float:
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return pos[2] - size[0]
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return pos[2] - abs(mat[2, 2]) * size[1] - size[0]
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        return pos[2] - float(np.abs(mat[2, :]) @ size[:3])
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return pos[2] - abs(mat[2, 2]) * size[1] - size[0] * np.sqrt(max(0.0, 1 - mat[2, 2] ** 2))
    return pos[2] - float(np.max(size))
