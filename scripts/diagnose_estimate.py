"""Where an estimate's error and jerk come from, on one protocol's takes (the numbers in docs/estimation.md).

    .venv/bin/python scripts/diagnose_estimate.py --model egopose/pretrained/estimator [--protocol cross-subject]

For the policy and for PD control on F's pose (no policy), each with and without lifting F's states out of
the floor: E_pose, E_vel, A_accl and N_reset over all frames, and E_vel and A_accl on the frames more than 2
away from any fail-safe reset (what the controller does between resets); the policy's pose error by frames
since the last reset against PoseReg's on the same frames; the squared pose error split into F's, the
controller's departure from F and their cross term; the policy with its correction scaled
(``--action-scale``); the mean squared size of the correction it applies. Also how deep F's poses sit in
the floor (the deepest geom per frame) against the ground truth's.
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np

from egopose.data.dataset import Dataset
from egopose.data.protocols import eval_set
from egopose.eval import metrics as M
from egopose.eval.experiments import run_protocol
from egopose.geometry import heading_angle
from egopose.infer.estimate import EstimationModel, simulate_estimate
from egopose.models.estimator import take_psi
from egopose.models.regressor import integrate_states
from egopose.pretrained import pretrained_dir
from egopose.sim.env import floor_penetration
from egopose.sim.features import pose_from_state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(pretrained_dir("estimator")))
    ap.add_argument("--data", help="dataset folder (default: the model's)")
    ap.add_argument("--protocol", default="cross-subject", choices=["single-subject", "cross-subject", "wild"])
    ap.add_argument("--action-scale", default="0.25,0.5,0.75", metavar="S,S,...",
                    help="also score the policy with its correction multiplied by each of these (lift on)")
    a = ap.parse_args()
    model = EstimationModel.load(a.model)
    ds = Dataset(a.data or model.meta["dataset"])
    es = eval_set(ds, a.protocol, model.meta.get("held_out_subject"))
    m = model.humanoid.model
    d = mujoco.MjData(m)

    def depth(q):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        return floor_penetration(m, d)

    inputs, pen_f, pen_gt = [], [], []
    for take in es.takes:
        gt = ds.take(take).qpos
        z_hat, phi = model.regressor.predict(take_psi(ds, es.family, take, model.encoder))
        inputs.append((gt, z_hat, phi))
        q_f, _ = pose_from_state(z_hat, model.layout, np.zeros((len(z_hat), 2)), np.zeros(len(z_hat)))
        pen_f += [depth(q) for q in q_f]
        pen_gt += [depth(q) for q in gt]
    pct = (5, 25, 50, 75, 95)
    print(f"{a.protocol}: {len(es.takes)} takes, {sum(len(g) for g, _, _ in inputs)} frames")
    print(f"floor penetration (cm) at percentiles {pct}: F {np.round(np.percentile(pen_f, pct) * 100, 1)}, "
          f"ground truth {np.round(np.percentile(pen_gt, pct) * 100, 1)}")
    print("| controller | lift | E_pose | E_vel | A_accl | N_reset | E_vel away from resets | A_accl away | frames away "
          "| PoseReg on those frames: E_vel, A_accl |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    by_since = {}  # policy, lift on: frames since the last reset -> (policy's, PoseReg's) per-frame pose error
    act_sq = []  # policy, lift on: ‖a_t‖² of the applied corrections
    parts = {}  # controller (lift on) -> (p_est − p_F, p_F − p_gt) per frame, pose_angles rows
    for zero in (False, True):
        for lift in (True, False):
            n, ep, ev, aa, resets, ev_away, aa_away, pr_ev, pr_aa = 0, 0.0, [], [], 0, [], [], [], []
            for gt, z_hat, phi in inputs:
                pr = integrate_states(z_hat, model.layout, start_xy=gt[0, :2],
                                      start_heading=float(heading_angle(gt[0, 3:7])))
                est = simulate_estimate(model, z_hat, phi, "value", start_xy=gt[0, :2],
                                        start_heading=float(heading_angle(gt[0, 3:7])), action_scale=0.0 if zero else 1.0,
                                        lift=lift)
                ve, acc = M.velocity_error_per_frame(est.qpos, gt, ds.fps), M.acceleration_per_frame(est.qpos, ds.fps)
                pr_ve, pr_acc = M.velocity_error_per_frame(pr, gt, ds.fps), M.acceleration_per_frame(pr, ds.fps)
                near = np.zeros(len(gt), bool)
                for r in est.resets:
                    near[max(r - 2, 0):r + 3] = True
                n += len(gt)
                ep += M.pose_error(est.qpos, gt) * len(gt)
                ev.append(ve)
                aa.append(acc)
                resets += est.num_resets
                ev_away.append(ve[~near[1:]])
                aa_away.append(acc[~near[1:-1]])
                pr_ev.append(pr_ve[~near[1:]])
                pr_aa.append(pr_acc[~near[1:-1]])
                if lift:
                    d_est = M.pose_angles(est.qpos) - M.pose_angles(pr)
                    d_f = M.pose_angles(pr) - M.pose_angles(gt)
                    parts.setdefault(zero, []).append((d_est, d_f))
                if not zero and lift:
                    act_sq.append((est.actions ** 2).sum(1))
                    e_est, e_pr = M.pose_error_per_frame(est.qpos, gt), M.pose_error_per_frame(pr, gt)
                    for t, k in enumerate(_since_reset(len(gt), est.resets)):
                        by_since.setdefault(min(k, 10), []).append((e_est[t], e_pr[t]))
            c = np.concatenate
            print(f"| {'PD on F, no policy' if zero else 'policy'} | {'on' if lift else 'off'} | {ep / n:.3f} | "
                  f"{c(ev).mean():.3f} | {c(aa).mean():.3f} | {resets} | {c(ev_away).mean():.3f} | "
                  f"{c(aa_away).mean():.3f} | {len(c(aa_away))} | {c(pr_ev).mean():.3f}, {c(pr_aa).mean():.3f} |")

    print(f"\npolicy (lift on): mean ‖a_t‖² of the applied corrections {np.concatenate(act_sq).mean():.3f} rad² "
          f"over {len(np.concatenate(act_sq))} steps")
    print("\npolicy (lift on), E_pose by frames since the last reset (0: the reset frame, F's estimate itself):")
    print("| frames since reset | frames | policy | PoseReg | policy − PoseReg |")
    print("|---|---|---|---|---|")
    for k in sorted(by_since):
        e = np.array(by_since[k]).mean(0)
        print(f"| {k if k < 10 else '10+'} | {len(by_since[k])} | {e[0]:.3f} | {e[1]:.3f} | {e[0] - e[1]:+.3f} |")

    print("\nsquared pose error per frame, split: ‖est − gt‖² = ‖F − gt‖² + ‖est − F‖² + 2⟨est − F, F − gt⟩ (mean over "
          "frames, rad²; F = PoseReg; the estimate beats F only if 2⟨est − F, F − gt⟩ < −‖est − F‖²):")
    print("| controller (lift on) | ‖est − gt‖² | ‖F − gt‖² | ‖est − F‖² | 2⟨est − F, F − gt⟩ | correlation |")
    print("|---|---|---|---|---|---|")
    for zero, rows in parts.items():
        d_est = np.concatenate([r[0] for r in rows])
        d_f = np.concatenate([r[1] for r in rows])
        sq_dep, sq_f = (d_est ** 2).sum(1).mean(), (d_f ** 2).sum(1).mean()
        cross = 2 * (d_est * d_f).sum(1).mean()
        corr = cross / 2 / np.sqrt(sq_dep * sq_f)
        print(f"| {'PD on F, no policy' if zero else 'policy'} | {((d_est + d_f) ** 2).sum(1).mean():.3f} | "
              f"{sq_f:.3f} | {sq_dep:.3f} | {cross:+.3f} | {corr:+.3f} |")

    scales = [float(x) for x in a.action_scale.split(",") if x.strip()]
    if scales:
        modes = {f"scale {s:g}": ("value", s) for s in scales}
        table, _ = run_protocol(model, ds, a.protocol, methods=tuple(modes), modes=modes)
        print("\nthe policy's correction scaled (PD targets = F's next pose + scale × action; lift on; 0 = PD on F, "
              "1 = the method):")
        print("| scale | E_pose | E_vel | A_accl | N_reset |")
        print("|---|---|---|---|---|")
        for name, r in table.items():
            print(f"| {name.split()[1]} | {r['E_pose']:.3f} | {r['E_vel']:.3f} | {r['A_accl']:.3f} | "
                  f"{r['N_reset']:.0f} |")


def _since_reset(T: int, resets) -> np.ndarray:
    """Frames since the last reset (or since the start) for each of T frames. Shape: (T,)"""
    last, out, rs = 0, np.zeros(T, int), set(resets)
    for t in range(T):
        last = t if t in rs else last
        out[t] = t - last
    return out


if __name__ == "__main__":
    main()
