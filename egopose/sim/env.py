"""Imitation of reference motion under PD control: a batched environment and a Gymnasium wrapper.

Action: PD target angles for every hinge. The humanoid's MuJoCo ``position`` actuators apply Eq. 1,
``τ = kp (a − q) − kd q̇`` clipped to the torque limits; under the ``implicitfast`` integrator the
damping term is integrated implicitly (the stability that stable PD, Tan et al. 2011, buys by
predicting the next velocity). Policy at 30 Hz, physics at 450 Hz (15 substeps).

:class:`ImitationBatch` steps N humanoids in one process (MuJoCo in C, one call of 15 substeps each),
computes all rewards vectorised in NumPy and resets finished episodes automatically.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from egopose.humanoid.model import Humanoid
from egopose.sim import rewards as R
from egopose.geometry import heading_angle
from egopose.sim.features import (StateLayout, center_of_mass, de_heading, end_effector_vectors, local_body_quats,
                                  pose_from_state, state_vector)
from egopose.sim.reference import KinematicsCache, ReferenceFeatures, backward_root_velocities


def floor_penetration(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    """How deep (m, ≥ 0) the humanoid's deepest geom is inside the floor, from the contacts of the last
    ``mj_forward``: the floor is every geom of the world body."""
    depth = 0.0
    for c in d.contact[:d.ncon]:
        if m.geom_bodyid[c.geom1] == 0 or m.geom_bodyid[c.geom2] == 0:
            depth = max(depth, -float(c.dist))
    return depth


#: Residual force control's extra action entries: a force and a torque on the root, 3 each.
RFC_DIM = 6
#: The PD gains of the authors' released EgoPose code (kp by body group, N·m/rad; kd = 0.1 kp) and their
#: torque limits (N·m; groups they do not list keep kp × 1 rad), for the "authors" gains option.
AUTHORS_KP = {"thigh": 250.0, "shin": 250.0, "foot": 200.0, "spine": 500.0, "neck": 50.0, "head": 50.0,
              "clavicle": 200.0, "upperarm": 200.0, "forearm": 150.0, "hand": 50.0}
AUTHORS_TORQUE = {"thigh": 200.0, "shin": 150.0, "foot": 90.0}


#: Values of EnvConfig.joint_ranges: none (the builder's: knees and elbows only) or the mocap's (Humanoid.data_ranges).
JOINT_RANGES = ("none", "data")


#: Values of EnvConfig.actuation: PD control (the paper's) or joint torques (VGAIL's action space).
ACTUATIONS = ("pd", "torque")


def pd_model(h: Humanoid, gains: str = "builder", joint_ranges: str = "none",
             self_collision: bool = False, actuation: str = "pd") -> mujoco.MjModel:
    """The MuJoCo model an env steps: the humanoid's own (every option at its default), or a copy with the
    authors' PD gains and torque limits (``gains="authors"``), every unlimited hinge limited to the range of
    the training mocap's angles (``joint_ranges="data"``, :mod:`egopose.humanoid.ranges`), body geoms
    that collide with each other (``self_collision``, :mod:`egopose.sim.variants`) and torque motors in place of
    the PD actuators (``actuation="torque"``: ctrl ∈ [−1, 1] × the torque limit)."""
    if gains not in ("builder", "authors"):
        raise ValueError(f"gains must be 'builder' or 'authors', not {gains!r}")
    if joint_ranges not in JOINT_RANGES:
        raise ValueError(f"joint_ranges must be one of {', '.join(JOINT_RANGES)}, not {joint_ranges!r}")
    if actuation not in ACTUATIONS:
        raise ValueError(f"actuation must be one of {', '.join(ACTUATIONS)}, not {actuation!r}")
    if (gains, joint_ranges, bool(self_collision), actuation) == ("builder", "none", False, "pd"):
        return h.model
    from egopose.sim.variants import with_joint_ranges, with_self_collision, with_torque_actuators

    m = h.model
    if joint_ranges == "data":
        m = with_joint_ranges(m, h.data_ranges)
    if self_collision:
        m = with_self_collision(m)
    if gains == "authors":
        m = _with_authors_gains(m, h)
    if actuation == "torque":
        m = with_torque_actuators(m)
    return m


def _with_authors_gains(m: mujoco.MjModel, h: Humanoid) -> mujoco.MjModel:
    import copy

    m = copy.deepcopy(m)
    for a in range(m.nu):
        body = m.body(m.jnt_bodyid[m.actuator_trnid[a, 0]]).name
        group = h.role(body).split(":")[0].removesuffix("_l").removesuffix("_r")
        kp = AUTHORS_KP[group]
        tl = AUTHORS_TORQUE.get(group, kp)
        m.actuator_gainprm[a, 0] = kp
        m.actuator_biasprm[a, 1] = -kp
        m.actuator_biasprm[a, 2] = -0.1 * kp
        m.actuator_forcerange[a] = (-tl, tl)
    return m


@dataclass(frozen=True)
class EnvConfig:
    horizon: int = 200                    # policy steps per episode (paper: 200-frame fragments)
    substeps: int = 15                    # 450 Hz physics / 30 Hz policy
    weights: R.RewardWeights = field(default_factory=R.RewardWeights)
    decay: bool = False                   # Eq. 7 (forecasting)
    fall_margin: float = 0.1              # fall: head below the take's lowest head height minus this (m)
    obs_reference: bool = True            # append the next reference frame's z (tracking policy, no video)
    residual_action: bool = False         # a = reference pose + action (off: a = action)
    init_noise: float = 0.0               # std of noise on the initial hinge angles (rad)
    init_from_guide: float = 0.0          # probability that an episode starts in the guide's state estimate
    init_from_start: float = 0.0          # probability that an episode starts in a given start state (StartStates)
    lift_estimate: bool = True            # such a start is raised out of the floor (_set_state's lift)
    pose_half_angle: bool = False         # Eq. 3 on half the rotation angle (the authors' code); off: the paper's text
    pose_sharpness: float = 2.0           # k of Eq. 3's exp(−k Σ_j ‖q_j ⊖ q̂_j‖²) (the paper: 2; not in the paper otherwise)
    ee_sharpness: float = 20.0            # k of Eq. 4's exp(−k Σ_e ‖e − ê‖²) (the paper: 20; not in the paper otherwise)
    gains: str = "builder"                # PD gains and torque limits: the humanoid's ("builder") or "authors"
    joint_ranges: str = "none"            # hinge ranges: the builder's (knees, elbows) or also the mocap's ("data")
    self_collision: bool = False          # body geoms collide with each other, not only with the floor
    residual_force: float = 0.0           # RFC (not in the paper): root wrench per unit action, × body weight; 0 = off
    residual_force_weight: float = 0.1    # weight of the RFC penalty term exp(-‖u‖²) added to Eq. 2
    min_start: int = 0                    # episodes start at frame >= this (forecasting: the ψ context before it)
    velocity_target: bool = False         # PD with a target velocity (not in the paper): τ = kp(a − q) + kd(q̇* − q̇)
    velocity_target_step: bool = False    # q̇* = the velocity of the step into the target frame (the current frame's
                                          # forward difference); off: the target frame's own, onward from it, which
                                          # drives the humanoid a frame ahead (docs/sim.md, twenty-first session)
    actuation: str = "pd"                 # "pd" (the paper) or "torque": the action is each joint's torque / its limit
    reward: str = "paper"                 # Table 2's rows: Eq. 2 ("paper"), r_q + r_e, r_q alone, DeepMimic's
    action_filter: float = 0.0            # α of a low-pass on the policy's action (not in the paper; 0 = off):
                                          # a residual policy's correction, else the PD target itself
    action_filter_upper: float | None = None  # α of that low-pass on the trunk, neck, head and arm hinges instead
                                          # (None: action_filter's); the legs keep action_filter (not in the paper)
    pd_interpolate: bool = False          # the PD pose target moves linearly over the step's substeps from the last
                                          # step's to this one's, the velocity lead is this step's throughout (not
                                          # in the paper; off: the target is held for the whole step)

    def __post_init__(self):
        for name in ("horizon", "substeps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.min_start, int) or isinstance(self.min_start, bool) or self.min_start < 0:
            raise ValueError(f"min_start must be an integer >= 0, got {self.min_start!r}")
        for name in ("fall_margin", "init_noise", "init_from_guide", "init_from_start", "residual_force",
                     "residual_force_weight", "pose_sharpness", "ee_sharpness"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("init_from_guide", "init_from_start"):
            if getattr(self, name) > 1:
                raise ValueError(f"{name} is a probability, got {getattr(self, name)!r}")
        for name in ("decay", "obs_reference", "residual_action", "lift_estimate", "pose_half_angle", "self_collision",
                     "velocity_target", "velocity_target_step", "pd_interpolate"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.reward not in R.REWARDS:
            raise ValueError(f"reward must be one of {', '.join(R.REWARDS)}, not {self.reward!r}")
        if self.gains not in ("builder", "authors"):
            raise ValueError(f"gains must be 'builder' or 'authors', not {self.gains!r}")
        if self.joint_ranges not in JOINT_RANGES:
            raise ValueError(f"joint_ranges must be one of {', '.join(JOINT_RANGES)}, not {self.joint_ranges!r}")
        if not isinstance(self.weights, R.RewardWeights):
            raise ValueError(f"weights must be RewardWeights, got {type(self.weights).__name__}")
        if self.actuation not in ACTUATIONS:
            raise ValueError(f"actuation must be one of {', '.join(ACTUATIONS)}, not {self.actuation!r}")
        if self.actuation == "torque" and (self.residual_action or self.velocity_target or self.pd_interpolate):
            raise ValueError("torque actuation takes the torques themselves: no residual_action, no velocity_target, "
                             "no pd_interpolate")
        if not is_low_pass_alpha(self.action_filter):
            raise ValueError(f"action_filter is α of a low-pass in [0, 1), got {self.action_filter!r}")
        if self.action_filter_upper is not None and not is_low_pass_alpha(self.action_filter_upper):
            raise ValueError(f"action_filter_upper is α of a low-pass in [0, 1) or None, got "
                             f"{self.action_filter_upper!r}")
        if self.velocity_target_step and not self.velocity_target:
            raise ValueError("velocity_target_step chooses the target velocity of velocity_target, which is off")
        if self.velocity_target and not self.residual_action:
            raise ValueError("velocity_target needs residual_action (the target velocity is the reference's or "
                             "the guide's, the pose the action is added to)")

    @classmethod
    def from_dict(cls, d: dict) -> "EnvConfig":
        """The config of its ``dataclasses.asdict`` form (a checkpoint's ``config.json``): unknown keys and wrong
        values are a ``ValueError``; missing keys take the defaults."""
        import dataclasses

        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - fields)
        if unknown:
            raise ValueError(f"unknown env settings: {', '.join(unknown)}")
        d = dict(d)
        if "weights" in d:
            w = d["weights"]
            names = {f.name for f in dataclasses.fields(R.RewardWeights)}
            if not isinstance(w, dict) or set(w) - names or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in w.values()):
                raise ValueError(f"weights must map {', '.join(sorted(names))} to numbers, got {w!r}")
            d["weights"] = R.RewardWeights(**w)
        return cls(**d)


def inference_env_config(trained: EnvConfig | None = None) -> EnvConfig:
    """The env inference steps in (estimation, streaming, forecasting): the physics a policy was trained with
    (substeps, fall margin, PD gains, joint ranges, self-collision; ``None``: the defaults), one endless
    episode, no reference in the observation; the trained residual, velocity-target, action-filter and
    residual-force settings (inference computes its PD targets itself, adds :meth:`ImitationBatch.velocity_lead`,
    passes the policy's correction through :meth:`ImitationBatch.filter_action` and, for a residual-force policy,
    applies :meth:`ImitationBatch.residual_wrench` of its last 6 outputs; with ``pd_interpolate``
    :meth:`ImitationBatch.simulate` moves the targets within the step)."""
    t = trained or EnvConfig()
    return EnvConfig(horizon=1 << 30, obs_reference=False, substeps=t.substeps, fall_margin=t.fall_margin,
                     gains=t.gains, joint_ranges=t.joint_ranges, self_collision=t.self_collision,
                     residual_action=t.residual_action, velocity_target=t.velocity_target,
                     velocity_target_step=t.velocity_target_step, actuation=t.actuation,
                     action_filter=t.action_filter, action_filter_upper=t.action_filter_upper,
                     residual_force=t.residual_force, pd_interpolate=t.pd_interpolate)


def interpolated_target(prev: np.ndarray, pose: np.ndarray, lead: np.ndarray, fraction: float) -> np.ndarray:
    """The PD target (ctrl) a fraction (0, 1] of the way through a policy step that moves the pose target linearly
    from the last step's ``prev`` to this step's ``pose`` and adds this step's velocity lead ``lead``
    (``EnvConfig.pd_interpolate``; at 1: the step's target itself). Moving the lead too would steer to a velocity half
    a step old. Shapes: (H,)"""
    return prev + fraction * (pose - prev) + lead


def is_low_pass_alpha(value) -> bool:
    """Whether ``value`` is a valid α of :func:`low_pass_action`: a real number (not a bool) in [0, 1)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= value < 1


def low_pass_action(prev: np.ndarray, action: np.ndarray, alpha: float | np.ndarray, fresh: np.ndarray) -> np.ndarray:
    """A first-order low-pass on the policy's action — a residual policy's correction, or the PD target of an
    absolute one such as the forecaster (not in the paper; action filters of this kind are common in learned
    legged control): applied_t = α applied_{t−1} + (1 − α) a_t, and applied_t = a_t where
    ``fresh`` (the env's state was just set: an episode start or a fail-safe reset). Shapes: prev, action (N, H),
    alpha () or (H,) (one per hinge), fresh (N,) -> (N, H)"""
    out = alpha * np.asarray(prev, float) + (1.0 - alpha) * np.asarray(action, float)
    return np.where(np.asarray(fresh, bool)[:, None], action, out)


def action_filter_alpha(humanoid, cfg: EnvConfig) -> np.ndarray:
    """α of :func:`low_pass_action` per hinge: ``cfg.action_filter`` on the legs (:attr:`Humanoid.leg_hinges`),
    ``cfg.action_filter_upper`` (when set, else the same) on the trunk, neck, head and arms. Shape: (H,)"""
    upper = cfg.action_filter if cfg.action_filter_upper is None else cfg.action_filter_upper
    return np.where(humanoid.leg_hinges, float(cfg.action_filter), float(upper))


@dataclass
class Guide:
    """Per-frame inputs of one take that come from its video, not from the reference motion.

    ``obs`` (T, C) is appended to the observation (the estimation policy's visual context φ_t and the
    state regressor's estimate), ``base`` (T, H) is the pose that residual actions are added to. Row t
    is used when stepping from frame t − 1 to t (like the reference's next frame)."""

    obs: np.ndarray
    base: np.ndarray
    state: np.ndarray | None = None   # (T, S) a state estimate per frame (episodes may start there)


@dataclass(frozen=True)
class StartStates:
    """Simulated states of one take that episodes may start in instead of the reference state (forecasting: the
    estimator's state at the end of each window's context, as at test time). ``qpos`` (T, nq) and ``qvel``
    (T, nv), row t for an episode starting at frame t; NaN rows where there is none."""

    qpos: np.ndarray
    qvel: np.ndarray

    def frames(self) -> np.ndarray:
        """The frames that have a start state (sorted). Shape: (K,)"""
        return np.flatnonzero(np.isfinite(self.qpos).all(1) & np.isfinite(self.qvel).all(1))


def take_probabilities(lengths: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Probability that an episode starts in each take: ∝ its frames (lengths (K,)), times its weight (K,)
    when given (e.g. :func:`egopose.data.protocols.person_balance_weights`). Shape: (K,)"""
    p = np.asarray(lengths, dtype=float)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape != p.shape or not np.isfinite(w).all() or (w < 0).any() or not (w > 0).any():
            raise ValueError(f"take weights must be {p.size} finite numbers >= 0, not all 0")
        p = p * w
    return p / p.sum()


class ImitationBatch:
    """N environments imitating references. Shapes: actions (N, H), observations (N, obs_dim).

    Episodes start in a take drawn with :func:`take_probabilities` (``take_weights``: optional per-take factors).

    Observation: z_t, then the next reference frame's z (``cfg.obs_reference``), then the take's
    ``Guide.obs`` row for the next frame (when ``guides`` are given).

    ``start_states`` (one :class:`StartStates` per take): with probability ``cfg.init_from_start`` an episode
    starts in the one of them nearest its drawn start frame (same take; the horizon shortened where that frame
    leaves less), placed as it is (its own position and heading), raised out of the floor (``lift_estimate``)."""

    def __init__(self, humanoid: Humanoid, refs: list[ReferenceFeatures], num_envs: int, cfg: EnvConfig = EnvConfig(),
                 seed: int = 0, guides: list[Guide] | None = None, take_weights: np.ndarray | None = None,
                 start_states: list[StartStates] | None = None):
        self.h = humanoid
        self.m = pd_model(humanoid, cfg.gains, cfg.joint_ranges, cfg.self_collision, cfg.actuation)
        self.cfg = cfg
        self.refs = refs
        self.n = num_envs
        self.rng = np.random.default_rng(seed)
        self.kc = KinematicsCache(humanoid)
        self.layout = StateLayout(humanoid.num_hinges)
        self.data = [mujoco.MjData(self.m) for _ in range(num_envs)]
        self.dt = self.m.opt.timestep * cfg.substeps
        # kd / kp per actuator (= per hinge, in order): the position offset that adds kd·q̇* to the PD torque
        self.kd_over_kp = -self.m.actuator_biasprm[:, 2] / self.m.actuator_gainprm[:, 0]  # 0 for torque motors
        self._weight = float(np.sum(self.m.body_mass) * -self.m.opt.gravity[2])  # body weight (N)
        self.filter_alpha = action_filter_alpha(humanoid, cfg)  # (H,) α of the action filter per hinge
        self._filtering = bool(self.filter_alpha.any())
        lengths = np.array([r.num_frames for r in refs], dtype=float)
        self._take_p = take_probabilities(lengths, take_weights)
        # every take's reference tables end to end, so a batch looks its frames up with one index
        self._offset = np.concatenate([[0], np.cumsum(lengths[:-1])]).astype(int)
        self._ref = {a: np.concatenate([getattr(r, a) for r in refs]) for a in
                     ("qpos", "state", "local_quats", "ee", "root_height", "root_quat", "root_lin", "root_ang",
                      "ee_world", "com")}
        self.guides = guides
        if cfg.init_from_guide > 0 and guides is None:
            raise ValueError("init_from_guide > 0 needs guides (their state estimates are the starts)")
        if guides is not None:
            if len(guides) != len(refs) or any(len(g.obs) != r.num_frames or len(g.base) != r.num_frames
                                               for g, r in zip(guides, refs)):
                raise ValueError("one guide per reference, with one row per reference frame")
            if cfg.init_from_guide > 0 and any(g.state is None for g in guides):
                raise ValueError("init_from_guide > 0 needs a state estimate in every guide (Guide.state); "
                                 "some have none (a guides file from before egopose stored them: "
                                 "run 'egopose train regressor' again)")
            if cfg.velocity_target and any(g.state is None for g in guides):
                raise ValueError("velocity_target needs a state estimate in every guide (Guide.state: its hinge "
                                 "velocities are the target velocity); some have none")
            self._guide_obs = np.concatenate([g.obs for g in guides]).astype(float)
            self._guide_base = np.concatenate([g.base for g in guides]).astype(float)
            if cfg.velocity_target:
                self._guide_vel = np.concatenate([g.state[:, self.layout.hinge_vel] for g in guides]).astype(float)
        self.start_states = start_states
        self._start_frames: list[np.ndarray] = []
        if cfg.init_from_start > 0 and start_states is None:
            raise ValueError("init_from_start > 0 needs start_states")
        if start_states is not None:
            if len(start_states) != len(refs) or any(
                    st.qpos.shape != (r.num_frames, self.m.nq) or st.qvel.shape != (r.num_frames, self.m.nv)
                    for st, r in zip(start_states, refs)):
                raise ValueError(f"one StartStates per reference, qpos (T, {self.m.nq}) and qvel (T, {self.m.nv})")
            for st, r in zip(start_states, refs):
                f = st.frames()
                self._start_frames.append(f[(f >= min(cfg.min_start, r.num_frames - 3)) & (f <= r.num_frames - 3)])
            if cfg.init_from_start > 0 and not any(len(f) for f in self._start_frames):
                raise ValueError("init_from_start > 0 but no take has a start state at an allowed start frame")
        self._head_z_min = np.array([r.head_z_min for r in refs])
        self._last = np.array([r.num_frames - 1 for r in refs])
        self.take = np.zeros(num_envs, dtype=int)
        self.start = np.zeros(num_envs, dtype=int)
        self.t = np.zeros(num_envs, dtype=int)
        self.limit = np.zeros(num_envs, dtype=int)
        self.qpos = np.zeros((num_envs, self.m.nq))
        self.qvel = np.zeros((num_envs, self.m.nv))
        self.prev_qpos = np.zeros_like(self.qpos)
        self.applied = np.zeros((num_envs, self.h.num_hinges))  # the action applied last (action_filter's state)
        self._fresh = np.ones(num_envs, dtype=bool)              # no action applied since the state was set
        # the PD pose targets of the last step, lead excluded (pd_interpolate's start; NaN: none since the state was set)
        self.last_pose_targets = np.full((num_envs, self.m.nu), np.nan)
        self.xpos = np.zeros((num_envs, self.m.nbody, 3))
        self.xquat = np.zeros((num_envs, self.m.nbody, 4))
        self.xipos = np.zeros((num_envs, self.m.nbody, 3))  # bodies' centres of mass: read for DeepMimic's reward
        self._read_com = cfg.reward == "deepmimic"

    # ---- sizes --------------------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        """PD targets of every hinge, then (with residual force control) the root wrench's 6 numbers."""
        return self.h.num_hinges + (RFC_DIM if self.cfg.residual_force > 0 else 0)

    def residual_wrench(self, actions: np.ndarray) -> np.ndarray:
        """World-frame root wrench (force N, torque N·m) from the last 6 action entries, which are in the
        root's frame in units of body weight (torques: body weight × 1 m). Shape: (N, A) -> (N, 6)"""
        from egopose.geometry import quat_rotate

        u = actions[:, self.h.num_hinges:] * self.cfg.residual_force * self._weight
        q = self.qpos[:, 3:7]
        return np.concatenate([quat_rotate(q, u[:, :3]), quat_rotate(q, u[:, 3:])], axis=1)

    def residual_force_bw(self, actions: np.ndarray) -> np.ndarray:
        """Size of the residual root force of actions (N, A) in body weights. -> (N,)"""
        H = self.h.num_hinges
        return self.cfg.residual_force * np.linalg.norm(np.asarray(actions)[:, H:H + 3], axis=1)

    @property
    def obs_dim(self) -> int:
        extra = 0 if self.guides is None else self._guide_obs.shape[1]
        return self.layout.size * (2 if self.cfg.obs_reference else 1) + extra

    # ---- episode control ------------------------------------------------------------------------------
    def _steps_left(self, take: int, start: int) -> int:
        """Policy steps an episode starting at frame ``start`` of ``take`` may run: the horizon, or fewer where
        the take ends first."""
        return min(self.cfg.horizon, self.refs[take].num_frames - 2 - int(start))

    def _sample_start(self, i: int) -> None:
        k = int(self.rng.choice(len(self.refs), p=self._take_p))
        T = self.refs[k].num_frames
        horizon = min(self.cfg.horizon, T - 2)
        self.take[i] = k
        if self.cfg.min_start == 0:
            self.start[i] = int(self.rng.integers(0, T - horizon - 1)) if T - horizon - 1 > 0 else 0
            self.limit[i] = horizon
        else:  # forecasting: frames before min_start are the context; a take too short for the horizon gets less
            lo = min(self.cfg.min_start, T - 3)
            self.start[i] = int(self.rng.integers(lo, T - horizon - 1)) if T - horizon - 1 > lo else lo
            self.limit[i] = self._steps_left(k, self.start[i])
        self.t[i] = 0

    def _set_state(self, i: int, qpos: np.ndarray, qvel: np.ndarray, lift: bool = False) -> None:
        """Put env i in state (qpos, qvel). ``lift``: raise the root until no geom is inside the floor (for
        estimated states; a pose a few cm inside the floor meets a large contact impulse)."""
        d = self.data[i]
        self._fresh[i] = True
        self.last_pose_targets[i] = np.nan
        mujoco.mj_resetData(self.m, d)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(self.m, d)
        if lift:
            depth = floor_penetration(self.m, d)
            if depth > 0:
                d.qpos[2] += depth
                mujoco.mj_forward(self.m, d)
        self._read(i)
        self.prev_qpos[i] = self.qpos[i]

    def reset_to(self, i: int, qpos: np.ndarray, qvel: np.ndarray, lift: bool = False) -> None:
        """Put env i in the state (qpos (nq,), qvel (nv,)) without touching its episode counters (inference's
        starts and fail-safe resets). ``lift``: raise the root until no geom is inside the floor."""
        self._set_state(i, qpos, qvel, lift=lift)

    def _read(self, i: int) -> None:
        d = self.data[i]
        self.qpos[i] = d.qpos
        self.qvel[i] = d.qvel
        self.xpos[i] = d.xpos
        self.xquat[i] = d.xquat
        if self._read_com:
            self.xipos[i] = d.xipos

    def reset_env(self, i: int, take: int | None = None, start: int | None = None) -> None:
        self._sample_start(i)
        if take is not None:
            self.take[i] = take
            self.start[i] = start or 0
            self.limit[i] = self._steps_left(take, self.start[i])
        ref = self.refs[self.take[i]]
        if (self.cfg.init_from_start > 0 and take is None and len(self._start_frames[self.take[i]])
                and self.rng.random() < self.cfg.init_from_start):
            f = self._start_frames[self.take[i]]
            s0 = int(f[np.argmin(np.abs(f - self.start[i]))])
            self.start[i] = s0
            self.limit[i] = self._steps_left(self.take[i], s0)
            st = self.start_states[self.take[i]]
            self._set_state(i, st.qpos[s0].copy(), st.qvel[s0].copy(), lift=self.cfg.lift_estimate)
            return
        s0 = self.start[i]
        q, v = ref.qpos[s0].copy(), ref.qvel[s0]
        g = None if self.guides is None else self.guides[self.take[i]]
        estimated = False
        if self.cfg.init_from_guide > 0 and g is not None and self.rng.random() < self.cfg.init_from_guide:
            # the estimate's pose, placed at the ground truth's position and heading
            q, v = pose_from_state(g.state[s0], self.layout, q[:2], heading_angle(q[3:7]))
            estimated = self.cfg.lift_estimate
        if self.cfg.init_noise > 0:
            q[7:] += self.rng.normal(0.0, self.cfg.init_noise, q.size - 7)
        self._set_state(i, q, v, lift=estimated)

    def reset(self) -> np.ndarray:
        for i in range(self.n):
            self.reset_env(i)
        return self.observe()

    # ---- observation, reward ---------------------------------------------------------------------------
    def frame(self) -> np.ndarray:
        """Reference frame index each env is compared against now. Shape: (N,)"""
        return self.start + self.t

    def _rows(self, frames: np.ndarray) -> np.ndarray:
        """Row of each env's take and frame in the concatenated reference tables. Shape: (N,)"""
        return self._offset[self.take] + np.minimum(frames, self._last[self.take])

    def observe(self) -> np.ndarray:
        parts = [state_vector(self.qpos, self.qvel)]
        if self.cfg.obs_reference:
            parts.append(self.next_reference_state())
        if self.guides is not None:
            parts.append(self._guide_obs[self._rows(self.frame() + 1)])
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)

    def next_reference_state(self) -> np.ndarray:
        """z of each env's reference at the frame this step's action aims at (the current frame + 1; the
        observation's reference half when ``obs_reference``). Shape: (N, S)"""
        return self._ref["state"][self._rows(self.frame() + 1)]

    def reward_terms(self) -> dict[str, np.ndarray]:
        """Every term of the config's reward for each env at its current frame: Eq. 2's four (also for its
        partial variants, whose weights drop terms), or DeepMimic's four (:data:`~egopose.sim.rewards.
        DEEPMIMIC_TERMS`). Each: (N,)"""
        rows = self._rows(self.frame())
        g = lambda attr: self._ref[attr][rows]  # noqa: E731
        lq = local_body_quats(self.xquat, self.kc.parent)
        if self.cfg.reward == "deepmimic":
            ref_q = g("qpos")
            quats = np.concatenate([self.qpos[:, None, 3:7], lq], axis=1)
            ref_quats = np.concatenate([ref_q[:, None, 3:7], g("local_quats")], axis=1)
            hv = self.layout.hinge_vel
            return {
                "dm_pose": R.deepmimic_pose_reward(quats, ref_quats),
                "dm_velocity": R.deepmimic_velocity_reward(self.qvel[:, 6:], g("state")[:, hv]),
                "dm_end_effector": R.deepmimic_end_effector_reward(self.xpos[:, self.kc.ee_ids], g("ee_world")),
                "dm_com": R.deepmimic_com_reward(center_of_mass(self.xipos, self.m.body_mass), g("com")),
            }
        ee = end_effector_vectors(self.xpos, self.kc.root_id, self.kc.ee_ids, self.qpos[:, 3:7])
        lin, ang = backward_root_velocities(self.qpos, self.prev_qpos, self.dt)
        return {
            "pose": R.pose_reward(lq, g("local_quats"), self.cfg.pose_half_angle, self.cfg.pose_sharpness),
            "end_effector": R.end_effector_reward(ee, g("ee"), self.cfg.ee_sharpness),
            "root_pose": R.root_pose_reward(self.qpos[:, 2], g("root_height"), de_heading(self.qpos[:, 3:7]),
                                            g("root_quat")),
            "root_velocity": R.root_velocity_reward(lin, g("root_lin"), ang, g("root_ang")),
        }

    def total_reward(self, terms: dict[str, np.ndarray]) -> np.ndarray:
        """The config's reward from :meth:`reward_terms`: Eq. 2 with ``cfg.weights`` ("paper"), Eq. 2 with only
        the kept terms, their weights renormalised (Table 2's partial rewards), or DeepMimic's. (N,)"""
        if self.cfg.reward == "deepmimic":
            return R.deepmimic_total_reward(terms)
        w = self.cfg.weights if self.cfg.reward == "paper" else R.partial_weights(self.cfg.weights, self.cfg.reward)
        return R.total_reward(terms, w)

    def fallen(self) -> np.ndarray:
        return self.xpos[:, self.kc.head_id, 2] < self._head_z_min[self.take] - self.cfg.fall_margin

    # ---- stepping -----------------------------------------------------------------------------------
    def velocity_lead(self, target_velocity: np.ndarray) -> np.ndarray:
        """The ctrl offset that turns MuJoCo's position actuator, τ = kp(ctrl − q) − kd q̇, into PD control with a
        target velocity, τ = kp(a − q) + kd(q̇* − q̇): ctrl = a + (kd/kp)·q̇* (exact, the same torque limits;
        zero unless ``cfg.velocity_target``). Without a target velocity the damping pulls every moving joint
        towards rest, so the joint trails a moving target by about (kd/kp)·q̇ (0.1 s × q̇ here). Shapes:
        (..., H) -> (..., H)"""
        v = np.asarray(target_velocity, dtype=float)
        return self.kd_over_kp * v if self.cfg.velocity_target else np.zeros_like(v)

    def filter_action(self, actions: np.ndarray) -> np.ndarray:
        """The action each env applies (N, H) — a residual policy's correction, else its PD target — for the policy's
        actions (N, H): with a filter (:attr:`filter_alpha` not all 0), :func:`low_pass_action` of the last applied
        one (an env whose state was just set applies the action itself), and :attr:`applied` is updated; without
        one, the actions themselves."""
        if not self._filtering:
            return actions
        a = low_pass_action(self.applied, actions, self.filter_alpha, self._fresh)
        self.applied[:] = a
        self._fresh[:] = False
        return a

    def pd_targets(self, actions: np.ndarray, lead: np.ndarray | None = None) -> np.ndarray:
        """PD targets (N, H): the action, or (``residual_action``) the next reference frame's pose — the guide's
        estimate when there are guides — plus the action, plus :meth:`target_lead` (``lead``: that, already
        looked up for this step)."""
        if not self.cfg.residual_action:
            return actions
        rows = self._rows(self.frame() + 1)
        base = self._ref["qpos"][rows, 7:] if self.guides is None else self._guide_base[rows]
        return base + (self.target_lead() if lead is None else lead) + actions

    def target_lead(self) -> np.ndarray:
        """The part of this step's PD targets that is the velocity lead (N, H): :meth:`velocity_lead` of the next
        reference frame's hinge velocities (the guide's estimate when there are guides; ``cfg.velocity_target_step``:
        of the current frame's, i.e. the step's own velocity: the velocities are forward differences, so a frame's
        row holds the velocity onward from it); zeros without ``cfg.velocity_target`` or ``residual_action``."""
        if not (self.cfg.velocity_target and self.cfg.residual_action):
            return np.zeros((self.n, self.h.num_hinges))
        vrows = self._rows(self.frame() if self.cfg.velocity_target_step else self.frame() + 1)
        vel = self._ref["state"][vrows][:, self.layout.hinge_vel] if self.guides is None else self._guide_vel[vrows]
        return self.velocity_lead(vel)

    def simulate(self, targets: np.ndarray, wrench: np.ndarray | None = None, lead: np.ndarray | None = None) -> None:
        """Advance every env by one policy step with PD targets (N, H) and, optionally, an external
        world-frame wrench (N, 6) on the root body (residual force control). The targets are held for the step's
        substeps, or (``cfg.pd_interpolate``) their pose part (targets − ``lead``, the velocity lead among them (N,
        H); none: zeros) is moved there: at substep k of K the ctrl is :func:`interpolated_target` of the last
        step's pose targets, these and the lead (an env whose state was just set holds its targets)."""
        self.prev_qpos[:] = self.qpos
        root = self.kc.root_id
        K = self.cfg.substeps
        for i, d in enumerate(self.data):
            if wrench is not None:
                d.xfrc_applied[root] = wrench[i]
            if self.cfg.pd_interpolate:
                li = np.zeros(self.m.nu) if lead is None else lead[i]
                pose = targets[i] - li
                prev = self.last_pose_targets[i]
                prev = pose if np.isnan(prev).any() else prev
                for k in range(1, K + 1):
                    d.ctrl[:] = interpolated_target(prev, pose, li, k / K)
                    mujoco.mj_step(self.m, d)
                self.last_pose_targets[i] = pose
            else:
                d.ctrl[:] = targets[i]
                mujoco.mj_step(self.m, d, nstep=K)
            mujoco.mj_kinematics(self.m, d)
            self._read(i)
        self.t += 1

    def apply(self, actions: np.ndarray) -> None:
        """Advance every env by one policy step of actions (N, A) — :meth:`filter_action`, :meth:`pd_targets` with
        this step's :meth:`target_lead`, and the root wrench of residual force control — without rewards, fall
        checks or resets (:meth:`step` adds those; a forecast rolls out with this alone)."""
        actions = np.asarray(actions, dtype=float)
        lead = self.target_lead()
        targets = self.pd_targets(self.filter_action(actions[:, :self.h.num_hinges]), lead)
        self.simulate(targets, self.residual_wrench(actions) if self.cfg.residual_force > 0 else None, lead)

    def step_reward(self, terms: dict, actions: np.ndarray) -> np.ndarray:
        """The reward of the step just simulated (N,): :meth:`total_reward` of its ``terms``, plus (residual force
        control) the weighted penalty on the wrench of ``actions`` (N, A) — its term and size are added to ``terms``
        — times Eq. 7's decay when ``cfg.decay``."""
        reward = self.total_reward(terms)
        if self.cfg.residual_force > 0:
            actions = np.asarray(actions, dtype=float)
            terms["residual_force"] = R.residual_force_reward(actions[:, self.h.num_hinges:])
            terms["force_bw"] = self.residual_force_bw(actions)
            reward = reward + self.cfg.residual_force_weight * terms["residual_force"]
        if self.cfg.decay:
            reward = reward * R.decay_factor(self.t - 1, self.cfg.horizon)
        return reward

    def step(self, actions: np.ndarray):
        """Returns ``(obs, reward, terminated, truncated, info)``; finished envs are reset, and
        ``info["final_obs"]`` holds their last observation (for bootstrapping truncated episodes)."""
        actions = np.asarray(actions, dtype=float)
        self.apply(actions)
        terms = self.reward_terms()
        reward = self.step_reward(terms, actions)
        unstable = ~np.isfinite(self.qpos).all(axis=1) | ~np.isfinite(self.qvel).all(axis=1)
        terminated = self.fallen() | unstable
        reward = np.where(unstable, 0.0, reward)
        truncated = (self.t >= self.limit) & ~terminated
        obs = self.observe()
        done = terminated | truncated
        info = {"terms": terms, "final_obs": obs.copy(), "done_len": np.where(done, self.t, 0)}
        for i in np.flatnonzero(done):
            self.reset_env(int(i))
        if done.any():
            obs = self.observe()
        return obs, reward, terminated, truncated, info
