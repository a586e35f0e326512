"""How close PD control alone can hold the hinges on a reference: the floor under any tracker of this scheme.

    .venv/bin/python scripts/pd_servo_floor.py --held-out runs/data/embedded-level:16 runs/data/paper-scale-v6:131 \
        [--episodes-per-take 6] [--steps 60]

No policy: every step's PD targets are the tracking env's with a zero action (the next reference pose, and PD
towards the step's velocity, ``--velocity-target-step``), and the root is *held on the reference* (a hand of god: after
every physics substep the free joint's position and orientation are set to the reference's, interpolated within the
step, and its velocity to the step's), so nothing falls and no balance is needed. What is left is the servo's own
error: the joints' inertia and coupling, gravity, the feet's contacts with the floor (``contact`` off: none) and the
PD target held constant over the 15 substeps of a policy step (``interpolate``: moved linearly from the previous
step's target instead, as ``EnvConfig.pd_interpolate`` does). Gains are scaled from the builder's (kp, kd and, where
said, the torque limits). Per row: hinge E_pose (L2 over the hinge angles against the frame the step ends on, mean
over steps, rad, on the starts of ``scripts/eval_tracker.py``'s episodes) and the hinges with the largest share of
the squared error.

A trained tracker must also balance the unactuated root, so it cannot do better than its row here without learning
a feed-forward correction of the servo's error.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses

import mujoco
import numpy as np

#: (label, kp/kd scale, torque-limit scale, floor contact, interpolated targets)
ROWS = [("builder gains", 1.0, 1.0, True, False),
        ("builder gains, no floor contact", 1.0, 1.0, False, False),
        ("gains x 0.5 (torque limits x 0.5)", 0.5, 0.5, True, False),
        ("gains x 2 (torque limits x 2)", 2.0, 2.0, True, False),
        ("gains x 2 (torque limits as built)", 2.0, 1.0, True, False),
        ("builder gains, targets interpolated in the step", 1.0, 1.0, True, True),
        ("builder gains, interpolated, no floor contact", 1.0, 1.0, False, True)]


def scaled_model(m: mujoco.MjModel, gain: float, torque: float, contact: bool) -> mujoco.MjModel:
    """A copy of the env's model with kp and kd scaled by ``gain``, the torque limits by ``torque``, and (``contact``
    off) contacts disabled."""
    m = copy.deepcopy(m)
    m.actuator_gainprm[:, 0] *= gain
    m.actuator_biasprm[:, 1:3] *= gain
    m.actuator_forcerange *= torque
    if not contact:
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return m


def hold_root(d: mujoco.MjData, q0: np.ndarray, q1: np.ndarray, v: np.ndarray, a: float) -> None:
    """Set the free joint to the reference's root a fraction ``a`` of the way from frame pose q0 (nq,) to q1 (nq,)
    (position linear, orientation normalised linear), its velocity to v (nv,)'s root part."""
    d.qpos[:3] = (1 - a) * q0[:3] + a * q1[:3]
    quat = (1 - a) * q0[3:7] + a * q1[3:7]
    d.qpos[3:7] = quat / np.linalg.norm(quat)
    d.qvel[:6] = v[:6]


def servo_errors(env, m: mujoco.MjModel, interpolate: bool, episodes: int, steps: int) -> np.ndarray:
    """Hinge errors (steps, H) of the no-policy controller with the root held, ``episodes`` starts per take;
    ``interpolate``: the targets moved within the step as ``EnvConfig.pd_interpolate`` moves them."""
    from egopose.sim.env import interpolated_target

    H = env.h.num_hinges
    d = mujoco.MjData(m)
    out = []
    for k, ref in enumerate(env.refs):
        n = min(steps, ref.num_frames - 2)  # the starts and lengths of scripts/eval_tracker.py's episodes
        for s in np.linspace(0, max(ref.num_frames - n - 2, 0), episodes).round().astype(int):
            env.reset_env(0, take=k, start=int(s))
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:] = ref.qpos[s], ref.qvel[s]
            mujoco.mj_forward(m, d)
            prev = None  # the last step's pose targets (the first step holds its own, as the env does)
            for _ in range(n):
                f = int(env.frame()[0]) + 1
                lead = env.target_lead()[0]
                pose = env.pd_targets(np.zeros((1, H)))[0] - lead
                prev = pose if prev is None or not interpolate else prev
                for j in range(env.cfg.substeps):
                    a = (j + 1) / env.cfg.substeps
                    d.ctrl[:] = interpolated_target(prev, pose, lead, a)
                    mujoco.mj_step(m, d)
                    hold_root(d, ref.qpos[f - 1], ref.qpos[f], ref.qvel[f - 1], a)
                prev = pose
                env.t += 1
                out.append(d.qpos[7:] - ref.qpos[f, 7:])
    return np.asarray(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--held-out", nargs="+", required=True, metavar="DATASET:SUBJECT")
    ap.add_argument("--episodes-per-take", type=int, default=6)
    ap.add_argument("--steps", type=int, default=60, help="policy steps per episode")
    ap.add_argument("--top", type=int, default=4, help="hinges listed per row")
    ap.add_argument("--rows", type=int, nargs="+", metavar="I", help="only these rows of the table (0-based)")
    args = ap.parse_args()
    from egopose.humanoid.model import Humanoid
    from egopose.rl.tracking import TRACKING_ENV, held_out_references
    from egopose.sim.env import ImitationBatch

    h = Humanoid.load()
    refs = held_out_references([tuple(x.rsplit(":", 1)) for x in args.held_out], h)
    cfg = dataclasses.replace(TRACKING_ENV, velocity_target=True, velocity_target_step=True)
    env = ImitationBatch(h, refs, 1, cfg)
    names = [x.name for x in h.hinges]
    print(f"Held-out: {', '.join(args.held_out)} ({len(refs)} takes); {args.episodes_per_take} starts per take, "
          f"{args.steps} steps each; root held on the reference; PD towards the step's velocity.\n")
    print("| PD alone, root held | hinge E_pose (rad) | hinges with the most squared error (share, RMS rad) |\n"
          "| --- | --- | --- |")
    for label, gain, torque, contact, interp in [ROWS[i] for i in (args.rows or range(len(ROWS)))]:
        e = servo_errors(env, scaled_model(env.m, gain, torque, contact), interp, args.episodes_per_take, args.steps)
        ms = (e ** 2).mean(axis=0)
        top = ", ".join(f"{names[i]} {ms[i] / ms.sum():.2f}, {np.sqrt(ms[i]):.3f}" for i in np.argsort(-ms)[:args.top])
        print(f"| {label} | {np.linalg.norm(e, axis=1).mean():.3f} | {top} |", flush=True)


if __name__ == "__main__":
    main()
