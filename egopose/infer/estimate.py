"""Ego-pose estimation at inference (paper Sec. 3.3): video -> ψ -> F -> policy under physics + fail-safe.

1. ψ_{1:T} from the video's optical flow (:mod:`egopose.features`), F gives ẑ_{1:T} and φ_{1:T}.
2. The humanoid starts in F's estimate of frame 1 (no ground truth at test time).
3. Each step the policy sees z_t, ẑ_{t+1}, φ_{t+1} and sets PD targets; physics runs the substeps the
   policy was trained with (15: 450 Hz).
4. Fail-safe (:class:`~egopose.infer.failsafe.FailSafe`): on a reset the humanoid takes F's estimate of
   that frame, keeping its current horizontal position and heading; N_reset counts them. A simulation
   that blows up (non-finite state) is always reset and counted too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from egopose.errors import InputError
from egopose.geometry import quat_mul
from egopose.rl.checkpoint import InferencePolicy, load_policy
from egopose.sim.features import StateLayout, pose_from_state

#: at take borders the BiLSTM context of the paper is padded with 10 frames; shorter videos still get an
#: estimate for every frame, with a warning that they have less context than training had
CONTEXT_PAD = 10


@dataclass
class EstimationModel:
    """A loaded ``MODEL/`` folder (:mod:`egopose.models.estimator`)."""

    path: Path
    encoder: object
    regressor: object
    policy: InferencePolicy | None
    humanoid: object
    meta: dict = field(default_factory=dict)

    @classmethod
    def load(cls, directory: str | Path, require_policy: bool = True) -> "EstimationModel":
        from egopose.features.cnn import load_encoder
        from egopose.humanoid.model import Humanoid
        from egopose.models.estimator import read_model_meta
        from egopose.models.regressor import load_regressor

        d = Path(directory)
        if not d.is_dir():
            raise InputError(d, "missing: no estimation model folder here")
        policy = None
        if (d / "policy").is_dir():
            policy = load_policy(d / "policy")
        elif require_policy:
            raise InputError(d / "policy", "missing: train it with 'egopose train estimator --out DIR'")
        meta = read_model_meta(d)
        encoder = None
        if not (d / "encoder").is_dir() and meta.get("encoder"):  # named by a path and its sha256 (a shipped
            from egopose.features.cnn import recorded_encoder  # baseline reads the shipped estimator's encoder)

            encoder = recorded_encoder(d, meta["encoder"], meta.get("encoder_sha256"), d / "model.json")
        encoder = encoder or load_encoder(d / "encoder")
        regressor = load_regressor(d / "regressor")
        if regressor.net.cfg.feature_dim != encoder.config.feature_dim:
            raise InputError(d / "regressor", f"reads {regressor.net.cfg.feature_dim} features, the model's encoder "
                             f"gives {encoder.config.feature_dim}")
        return cls(d, encoder, regressor, policy, Humanoid.load(), meta)

    @property
    def layout(self) -> StateLayout:
        return StateLayout(self.humanoid.num_hinges)

    def psi(self, frames: np.ndarray, path=None, progress: bool = False) -> np.ndarray:
        """ψ (T, 128) of egocentric frames (T, H, W, 3) uint8 (T ≥ 2); ``progress``: a bar over the flow."""
        from egopose.features.cache import frames_psi
        from egopose.features.flow import check_frames

        check_frames(frames, path)
        return frames_psi(frames, [self.encoder], path, progress)[0]


@dataclass
class Estimate:
    """Result of :func:`estimate`. T frames at 30 fps.

    qpos (T, nq): the simulated humanoid; qpos_regressor (T, nq): PoseReg (F's states, root integrated);
    z_regressor (T, S): F's states; values (T,): V(s_t) (NaN at frame 0); resets: frames where the
    fail-safe reset the humanoid; mode: the fail-safe mode; actions (T − 1, H): the correction applied
    to F's next joint angles at each step (the policy's mean times the correction scale); force_bw (T − 1,):
    a residual-force policy's root force at each step in body weights (``None`` for a paper-mode policy)."""

    qpos: np.ndarray
    qpos_regressor: np.ndarray
    z_regressor: np.ndarray
    values: np.ndarray
    resets: list[int]
    mode: str
    actions: np.ndarray
    warnings: list[str] = field(default_factory=list)
    force_bw: np.ndarray | None = None

    @property
    def num_resets(self) -> int:
        return len(self.resets)


def simulate_estimate(model: EstimationModel, z_hat: np.ndarray, phi: np.ndarray, mode: str = "value",
                      kappa: float = 0.6, start_xy=(0.0, 0.0), start_heading: float = 0.0,
                      action_scale: float = 1.0, lift: bool = True, progress: bool = False) -> Estimate:
    """Steps 2–4 above from F's output z_hat (T, S), φ (T, C). ``action_scale``: the policy's correction
    is multiplied by it (1: the method; 0: PD targets are F's next pose itself, the ablation without the
    learned correction, where the value still drives the fail-safe; between: a diagnostic of how much of
    the correction carries over to new video).
    ``lift``: the start and every reset state (F's estimate) is raised until no geom is inside the floor
    (F's poses sink a few cm into it; off: placed as F says). ``progress``: a bar over the steps.

    The per-frame logic is :class:`~egopose.infer.stepper.EstimationStepper`'s, which streaming shares; the
    fall threshold (``mode="fallen"``) is PoseReg's lowest head height over the take."""
    from tqdm import tqdm

    from egopose.infer.stepper import EstimationStepper
    from egopose.models.regressor import integrate_states
    from egopose.sim.reference import reference_features

    if model.policy is None:
        raise InputError(model.path / "policy", "missing: this model has no estimation policy")
    h, lay = model.humanoid, model.layout
    T = len(z_hat)
    posereg = integrate_states(z_hat, lay, start_xy=start_xy, start_heading=start_heading)
    _, qvel_hat = pose_from_state(z_hat, lay, posereg[:, :2], np.zeros(T))
    head_z_min = reference_features(h, "estimate", posereg, qvel_hat).head_z_min
    st = EstimationStepper(model, mode, kappa, action_scale, lift, head_z_min=head_z_min)
    out = np.zeros((T, h.nq))
    out[0] = st.start(z_hat[0], phi[0], start_xy, start_heading)
    values = np.full(T, np.nan)
    actions = np.zeros((max(T - 1, 0), h.num_hinges))
    force = np.zeros(max(T - 1, 0))
    for t in tqdm(range(T - 1), desc="estimate", unit="frame", disable=not progress):
        actions[t] = st.advance(z_hat[t + 1], phi[t + 1])  # now at frame t + 1
        force[t] = st.force_bw
        k = min(t + 2, T - 1)
        values[t + 1], _ = st.check(z_hat[t + 1], z_hat[k], phi[k])
        out[t + 1] = st.qpos
    warnings = []
    if T < 2 * CONTEXT_PAD + 1:
        warnings.append(f"only {T} frames: less visual context than the {CONTEXT_PAD}-frame padding on both "
                        "sides that training used; the estimate is less reliable")
    rfc = st.env is not None and st.env.cfg.residual_force > 0
    return Estimate(out, posereg, z_hat, values, list(st.resets), mode, actions, warnings, force if rfc else None)


def estimate(model: EstimationModel, frames: np.ndarray | None = None, psi: np.ndarray | None = None,
             mode: str = "value", kappa: float = 0.6, path=None, progress: bool = False) -> Estimate:
    """Estimate the wearer's motion from egocentric frames (T, H, W, 3) uint8 or precomputed ψ (T, 128);
    ``progress``: bars over the optical flow and the simulation (stderr)."""
    if psi is None:
        psi = model.psi(frames, path, progress)
    z_hat, phi = model.regressor.predict(psi)
    return simulate_estimate(model, z_hat, phi, mode, kappa, progress=progress)


def joint_positions(humanoid, qpos: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """World positions of every body (joint centre) of the humanoid. (T, nq) -> (T, B, 3), body names."""
    names = humanoid.body_names
    return humanoid.body_positions(qpos, names), names


def write_estimate_bvh(path: str | Path, humanoid, qpos: np.ndarray, fps: float = 30.0) -> Path:
    """The estimate as a BVH file: one joint per humanoid body, centimetres, Y up, ZYX Euler channels.

    The file's rest pose is the humanoid's own (standing, facing +x) turned Y up, so a standing figure's
    rotations are near zero and viewers show it upright; forward kinematics of the file reproduces the
    simulated bodies' positions. Leaf bodies (feet, hands, head) end at their bones' far ends."""
    from egopose.geometry import quat_conj, quat_rotate
    from egopose.mocap.bvh import Z_UP_TO_Y_UP, write_bvh_world

    m = humanoid.model
    d = mujoco.MjData(m)
    bodies = list(range(1, m.nbody))
    parents = np.array([bodies.index(m.body_parentid[b]) if m.body_parentid[b] != 0 else -1 for b in bodies])

    def kinematics(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        return d.xpos[1:].copy(), d.xquat[1:].copy()

    rest_pos, rest_quat = kinematics(m.qpos0)
    T = len(qpos)
    xquat = np.empty((T, len(bodies), 4))
    xpos = np.empty((T, len(bodies), 3))
    for t in range(T):
        xpos[t], xquat[t] = kinematics(qpos[t])
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
    ends = {j: 100.0 * quat_rotate(rest_quat[j], humanoid.rest_end(names[j]))
            for j in range(len(bodies)) if j not in parents}
    write_bvh_world(path, names, parents, 100.0 * (rest_pos - rest_pos[0]), 100.0 * xpos[:, 0],
                    quat_mul(xquat, quat_conj(rest_quat)[None]), fps, end_sites=ends, axes=Z_UP_TO_Y_UP)
    return Path(path)


def save_estimate(path: str | Path, est: Estimate, humanoid, fps: float = 30.0, source: str = "",
                  extra: dict | None = None) -> Path:
    """``result.npz``: qpos (T, nq), joints (T, B, 3) world body positions (m), body_names, qpos_regressor,
    z_regressor, values, resets, actions (T − 1, H), fps, mode, source, for a residual-force policy force_bw
    (T − 1,), and the arrays of ``extra`` (streaming adds its forecasts) — written atomically."""
    from egopose.io import write_npz

    joints, names = joint_positions(humanoid, est.qpos)
    write_npz(path, qpos=est.qpos, joints=joints, body_names=np.array(names), qpos_regressor=est.qpos_regressor,
              z_regressor=est.z_regressor, values=est.values, resets=np.array(est.resets, dtype=np.int64),
              actions=est.actions, fps=np.array(fps), mode=np.array(est.mode), source=np.array(source),
              **({} if est.force_bw is None else {"force_bw": est.force_bw}),
              **{k: np.asarray(v) for k, v in (extra or {}).items()})
    return Path(path)
