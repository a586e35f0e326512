"""One step of estimation under physics (paper Sec. 3.3), shared by offline estimation and streaming.

Offline (:func:`egopose.infer.estimate.simulate_estimate`) has F's whole output ẑ_{1:T}, φ_{1:T} at once;
streaming (:mod:`egopose.stream`) gets one (ẑ_k, φ_k) at a time. Both drive one :class:`EstimationStepper`
frame by frame, so they share every line of the per-step logic. With the humanoid at frame t and F's output
for frame t + 1 known:

1. :meth:`EstimationStepper.check` — the value V(s_t) of s_t = (z_t, ẑ_{t+1}, φ_{t+1}) enters the fail-safe;
   on a reset the humanoid takes F's estimate ẑ_t of this frame, keeping its horizontal position and
   heading. A simulation that blew up (non-finite state) is always reset, from the previous frame's position
   and heading, and counted (its value is NaN and does not enter V̄). The first frame is never checked.
2. :meth:`EstimationStepper.advance` — the policy's mean action a_t on s_t (times ``action_scale``; through
   the env's action filter for a policy trained with one), PD targets = ẑ_{t+1}'s joint angles + a_t (+ the
   velocity lead of ẑ_{t+1}'s hinge velocities for a policy trained with
   ``velocity_target``, of ẑ_t's for one trained with ``velocity_target_step``; a residual-force policy's last 6
   outputs push the root: ``force_bw``), 15 physics
   substeps: the humanoid is at frame t + 1.

The observation is z_t ⊕ ẑ_{t+1} ⊕ φ_{t+1} (the estimation env's guide layout, :mod:`egopose.rl.estimation`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.geometry import heading_angle
from egopose.infer.failsafe import FailSafe
from egopose.sim.env import ImitationBatch, inference_env_config
from egopose.sim.features import pose_from_state
from egopose.sim.reference import reference_features


class EstimationStepper:
    """One simulated humanoid under the estimation policy and the fail-safe, advanced one frame at a time.

    ``model``: an :class:`~egopose.infer.estimate.EstimationModel` with a policy. ``head_z_min``: the
    fall threshold's lowest head height (m; ``fallen`` = head below it minus the env's margin); ``None`` keeps a
    running minimum of the head height of the F estimates passed to :meth:`check` (streaming, where the
    whole take is not known). ``policy``: another implementation of the model's policy (``act``, ``value``,
    ``obs_dim``, ``path``; e.g. :class:`~egopose.stream.onnx.OnnxPolicy`)."""

    def __init__(self, model, mode: str = "value", kappa: float = 0.6, action_scale: float = 1.0, lift: bool = True,
                 head_z_min: float | None = None, policy=None):
        self.h, self.layout = model.humanoid, model.layout
        self.policy = model.policy if policy is None else policy
        if self.policy is None:
            raise InputError(model.path / "policy", "missing: this model has no estimation policy")
        self.mode, self.kappa, self.action_scale, self.lift = mode, kappa, float(action_scale), lift
        self.failsafe = FailSafe(mode, kappa)
        self.head_z_min = np.inf if head_z_min is None else float(head_z_min)
        self._running_min = head_z_min is None and mode == "fallen"
        self._fk = None
        self._ref = None
        self.env = None
        self.frame = -1
        self.resets: list[int] = []
        self._prev_qpos = None
        self._z_now = None    # F's estimate of the current frame (the target velocity of a velocity_target_step policy)
        self.force_bw = 0.0   # the last step's residual root force in body weights (0 for a paper-mode policy)

    # ---- sizes ---------------------------------------------------------------------------------------------
    def _check_dims(self, phi: np.ndarray) -> None:
        n = self.layout.size * 2 + phi.shape[-1]
        if n != self.policy.obs_dim:
            raise InputError(self.policy.path, f"policy expects {self.policy.obs_dim} inputs, this model gives {n}")

    @property
    def qpos(self) -> np.ndarray:
        """The humanoid's current qpos (nq,)."""
        return self.env.qpos[0].copy()

    @property
    def qvel(self) -> np.ndarray:
        """The humanoid's current qvel (nv,)."""
        return self.env.qvel[0].copy()

    # ---- the steps -----------------------------------------------------------------------------------------
    def start(self, z0: np.ndarray, phi0: np.ndarray, xy=(0.0, 0.0), heading: float = 0.0) -> np.ndarray:
        """Place the humanoid in F's estimate z0 (S,) of frame 0 at ``xy``, ``heading`` (raised out of the floor
        with ``lift``). Returns frame 0's qpos (nq,)."""
        self._check_dims(np.asarray(phi0))
        q0, v0 = pose_from_state(np.asarray(z0, float), self.layout, np.asarray(xy, float), np.asarray(heading, float))
        self._note_head(z0, q0)
        frame0 = self.start_state(q0, v0, self.lift)
        self._z_now = np.asarray(z0, float)
        return frame0

    def start_state(self, qpos: np.ndarray, qvel: np.ndarray, lift: bool = False) -> np.ndarray:
        """Place the humanoid in (qpos (nq,), qvel (nv,)) as frame 0 (a forecast continuing an estimate).
        Returns the qpos (nq,) it is in."""
        # the env needs a reference; inference computes no reward, only the fall threshold (head_z_min) is used
        self._ref = reference_features(self.h, "estimate", np.asarray(qpos, float)[None], np.asarray(qvel, float)[None])
        self.env = ImitationBatch(self.h, [self._ref], 1, inference_env_config(getattr(self.policy, "env", None)))
        self.env.reset_to(0, qpos, qvel, lift=lift)
        self.frame = 0
        self._z_now = None
        self._prev_qpos = self.qpos
        return self._prev_qpos

    def observation(self, z_next: np.ndarray, phi_next: np.ndarray) -> np.ndarray:
        """s_t = z_t ⊕ ẑ_{t+1} ⊕ φ_{t+1}. Shape: (1, S + S + C)"""
        return np.concatenate([self.env.observe(), np.asarray(z_next, float)[None],
                               np.asarray(phi_next, np.float32).astype(float)[None]], axis=1)

    def check(self, z_now: np.ndarray, z_next: np.ndarray, phi_next: np.ndarray) -> tuple[float, bool]:
        """Step 1 for the current frame t ≥ 1: its value (NaN if the state is not finite) and whether the humanoid
        was reset (to ``z_now`` = ẑ_t). ``z_next``, ``phi_next``: F's output for frame t + 1 (at the last frame
        of a take, frame t's own)."""
        t = self.frame
        self._note_head(z_now)
        self._z_now = np.asarray(z_now, float)
        finite = np.isfinite(self.env.qpos).all() and np.isfinite(self.env.qvel).all()
        value = float(self.policy.value(self.observation(z_next, phi_next))[0]) if finite else float("nan")
        if finite:
            fallen = bool(self.env.xpos[0, self.env.kc.head_id, 2] < self.head_z_min - self.env.cfg.fall_margin)
            reset = self.failsafe.should_reset(value, fallen)
            src = self.env.qpos[0]
        else:
            self.failsafe.resets += 1
            reset, src = True, self._prev_qpos
        if reset:
            q, v = pose_from_state(np.asarray(z_now, float), self.layout, src[:2].copy(), heading_angle(src[3:7]))
            self.env.reset_to(0, q, v, lift=self.lift)
            self.resets.append(t)
        self._prev_qpos = self.qpos
        return value, reset

    def advance(self, z_next: np.ndarray, phi_next: np.ndarray) -> np.ndarray:
        """Step 2: the policy's correction on s_t, PD targets ẑ_{t+1} joints + correction, physics to frame t + 1.
        Returns the applied correction (H,)."""
        if self.action_scale == 0:
            act = np.zeros((1, self.env.action_dim))
        else:
            act = self.action_scale * self.policy.act(self.observation(z_next, phi_next))
        if self.env.cfg.actuation == "torque":  # the action is the torques (a control baseline without PD)
            self.env.simulate(act)
            self.frame += 1
            return act[0]
        wrench = None
        if self.env.cfg.residual_force > 0:  # residual force control: the last 6 outputs are the root wrench
            wrench = self.env.residual_wrench(act)
            self.force_bw = float(self.env.residual_force_bw(act)[0])
            act = act[:, :self.h.num_hinges]
        act = self.env.filter_action(act)  # the trained action filter, if any (a reset restarts it)
        z_next = np.asarray(z_next, float)
        lead = self.env.velocity_lead(self._target_velocity(z_next))
        self.env.simulate((z_next[self.layout.hinge_pos] + lead)[None] + act, wrench, lead[None])
        self.frame += 1
        return act[0]

    def _target_velocity(self, z_next: np.ndarray) -> np.ndarray:
        """The hinge velocities the PD law steers to (used only by a ``velocity_target`` policy): ẑ_{t+1}'s, or, for
        a ``velocity_target_step`` policy, ẑ_t's (the velocity onward from frame t, as in training) — the
        humanoid's own where no estimate of frame t was given (a start from a state). Shape: (H,)"""
        if not self.env.cfg.velocity_target_step:
            return z_next[self.layout.hinge_vel]
        if self._z_now is None:
            return self.env.qvel[0, self.h.hinge_dof_slice].copy()
        return self._z_now[self.layout.hinge_vel]

    def _note_head(self, z: np.ndarray, q: np.ndarray | None = None) -> None:
        """Streaming's fall threshold: the lowest head height of F's estimates so far (only the ``fallen`` mode
        reads it)."""
        if not self._running_min:
            return
        if q is None:
            q, _ = pose_from_state(np.asarray(z, float), self.layout, np.zeros(2), np.asarray(0.0))
        if self._fk is None:
            self._fk = mujoco.MjData(self.h.model)
        self._fk.qpos[:] = q
        mujoco.mj_kinematics(self.h.model, self._fk)
        self.head_z_min = min(self.head_z_min, float(self._fk.xpos[self.h.end_effectors["head"], 2]))
