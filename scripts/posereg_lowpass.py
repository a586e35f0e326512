"""How much of F's pose error is frame-to-frame noise that smoothing over time (what physics does) could remove.

    .venv/bin/python scripts/posereg_lowpass.py [--model egopose/pretrained/estimator] [--sigmas 0 1 2 3 5]

PoseReg (F's states, the root's velocities integrated, as ``egopose eval``) with F's state sequence smoothed along
time by a Gaussian of σ frames (centred, offline: every protocol take is estimated whole) before integrating, on
every frame of the three protocols' test takes: E_pose, E_vel and A_accl (the paper's definitions, frame-weighted as
the tables). σ = 0 is PoseReg itself. A controller that follows F under physics is a low-pass of this kind; if
smoothing leaves E_pose where it is, the error F makes is a bias that lasts longer than the smoothing window, and
following F closer or smoother cannot beat F on E_pose. ``--by-part``: also the squared pose error of Ours (the
policy under physics, value fail-safe) and of PoseReg per body part (root tilt and the hinges by body, both sides
together), mean over the protocol's frames — where the physics adds to F's error and where it takes away.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="estimation model folder (default: the shipped one)")
    ap.add_argument("--data", help="dataset folder (default: the model's)")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0, 1, 2, 3, 5], metavar="FRAMES")
    ap.add_argument("--by-part", action="store_true", help="also Ours' and PoseReg's squared pose error by body part")
    args = ap.parse_args()
    from scipy.ndimage import gaussian_filter1d

    from egopose.data.dataset import Dataset
    from egopose.data.protocols import eval_set
    from egopose.eval import metrics as M
    from egopose.geometry import heading_angle
    from egopose.infer.estimate import EstimationModel
    from egopose.models.estimator import take_psi
    from egopose.models.regressor import integrate_states
    from egopose.pretrained import pretrained_dir

    model = EstimationModel.load(args.model or pretrained_dir("estimator"), require_policy=False)
    ds = Dataset(args.data or model.meta["dataset"])
    print(f"Model {args.model or pretrained_dir('estimator')}; E_pose / E_vel / A_accl of F's states smoothed over "
          "time by a Gaussian of σ frames (σ = 0: PoseReg).\n")
    print("| σ (frames) | " + " | ".join(("single-subject", "cross-subject", "wild")) + " |\n| --- | --- | --- | --- |")
    rows = {s: [] for s in args.sigmas}
    for protocol in ("single-subject", "cross-subject", "wild"):
        es = eval_set(ds, protocol, model.meta.get("held_out_subject"))
        acc = {s: [] for s in args.sigmas}
        for name in es.takes:
            gt = ds.take(name).qpos
            z, _ = model.regressor.predict(take_psi(ds, es.family, name, model.encoder))
            for s in args.sigmas:
                zs = z if s == 0 else gaussian_filter1d(z, s, axis=0, mode="nearest")
                q = integrate_states(zs, model.layout, ds.fps, start_xy=gt[0, :2],
                                     start_heading=float(heading_angle(gt[0, 3:7])))
                acc[s].append((len(gt), M.pose_error(q, gt), M.velocity_error(q, gt, ds.fps),
                               M.mean_acceleration(q, ds.fps)))
        for s in args.sigmas:
            a = np.asarray(acc[s])
            w = a[:, 0] / a[:, 0].sum()
            rows[s].append(" / ".join(f"{float(w @ a[:, k]):.3f}" for k in (1, 2, 3)))
    for s in args.sigmas:
        print(f"| {s:g} | " + " | ".join(rows[s]) + " |")
    if args.by_part:
        by_part(model, ds)


def by_part(model, ds) -> None:
    """Ours' and PoseReg's squared pose error (M.pose_angles: root roll, pitch, then the hinges) per body part."""
    from egopose.data.protocols import eval_set
    from egopose.eval import metrics as M
    from egopose.eval.experiments import evaluate_take

    names = ["root_roll", "root_pitch"] + [x.name for x in model.humanoid.hinges]
    bodies = [n.rsplit("_", 1)[0] if n[-2:] in ("_x", "_y", "_z") else n for n in names]
    sided = {b[1:] for b in bodies if b[:1] in "lr" and {"l" + b[1:], "r" + b[1:]} <= set(bodies)}
    part = ["root tilt" if b.startswith("root") else b[1:] if b[1:] in sided and b[:1] in "lr" else b for b in bodies]
    parts = list(dict.fromkeys(part))
    print("\nSquared pose error by body part (rad², summed over the part's angles, mean over frames), Ours / PoseReg:\n")
    print("| protocol | E_pose Ours / PoseReg | all | " + " | ".join(parts) + " |\n| --- | --- | --- | "
          + " | ".join("---" for _ in parts) + " |")
    for protocol in ("single-subject", "cross-subject", "wild"):
        es = eval_set(ds, protocol, model.meta.get("held_out_subject"))
        err = {"Ours": [], "PoseReg": []}
        for name in es.takes:
            r = evaluate_take(model, ds, name, es.family, methods=("Ours", "PoseReg"), keep_qpos=True)
            gt = M.pose_angles(ds.take(name).qpos)
            for m in err:
                err[m].append(M.pose_angles(r.qpos[m]) - gt)
        e = {m: np.concatenate(v) for m, v in err.items()}
        sq = {m: (x ** 2).mean(axis=0) for m, x in e.items()}
        cells = [f"{sum(sq['Ours'][i] for i in range(len(part)) if part[i] == p):.3f} / "
                 f"{sum(sq['PoseReg'][i] for i in range(len(part)) if part[i] == p):.3f}" for p in parts]
        ep = " / ".join(f"{np.linalg.norm(e[m], axis=1).mean():.3f}" for m in ("Ours", "PoseReg"))
        print(f"| {protocol} | {ep} | {sq['Ours'].sum():.3f} / {sq['PoseReg'].sum():.3f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
