#!/usr/bin/env python
"""Where a forecast's pose error goes: E_pose per forecast frame, and its square split by body part.

Runs the forecasting protocol of ``egopose eval --task forecast`` (every 1 s window of a protocol's test takes, the
estimator's start states; :func:`egopose.eval.forecasting.evaluate_take`) and prints, per method,

* the mean over windows of ‖p_t − p̂_t‖ at forecast frames 1, 2, 3, 5, 10, 20, 30, 60 and 90 (frame 1 is the first
  forecast frame; the metrics' E_pose at a horizon is the mean of these up to it), and
* the mean over windows of Σ (p_t − p̂_t)² over the angles of each body part — root tilt (roll, pitch), legs (thigh,
  shin, foot), trunk and head (spine, neck, head), arms (clavicle, upper arm, forearm, hand) — at frames 1, 10, 30
  and 90. The parts add up to the square of the per-frame error's mean only approximately (a mean of squares);
* where A_accl comes from: the mean over windows and hinges of |v̇| (the second finite difference of the hinge
  angles, rad/s², centred on forecast frame t) at frames 2, 3, 4, 6, 10, 20 and 29 of the first 1 s, and its mean
  over that second per body part (hinges only, as A_accl); the ground truth's own ("truth") beside them. A_accl of
  the first 1 s is the mean over those 28 frames and all hinges.

    .venv/bin/python scripts/forecast_error_groups.py [--protocol cross-subject] [--forecaster-model DIR ...]

or on validation people instead of a protocol (their lab video rendered; as ``scripts/forecast_validation.py``):

    .venv/bin/python scripts/forecast_error_groups.py --data runs/data/fvalB --subjects bandai --all-parts \
        --start truth --every 4 --methods ours hold --forecaster-model DIR
"""

from __future__ import annotations

import argparse

import numpy as np

FRAMES = (1, 2, 3, 5, 10, 20, 30, 60, 90)
PART_FRAMES = (1, 10, 30, 90)
ACCEL_FRAMES = (2, 3, 4, 6, 10, 20, 29)
PARTS = {"root tilt": ("root",), "legs": ("thigh", "shin", "foot"), "trunk+head": ("spine", "neck", "head"),
         "arms": ("clavicle", "upperarm", "forearm", "hand")}


def part_of_angles(humanoid) -> list[str]:
    """The body part of each column of :func:`egopose.eval.metrics.pose_angles` (root roll, pitch, then hinges)."""
    def part(role: str) -> str:
        group = role.split("_")[0].split(":")[0]
        for name, groups in PARTS.items():
            if group in groups:
                return name
        raise ValueError(f"no body part for the role {role!r}")

    return ["root tilt", "root tilt"] + [part(humanoid.role(h.body)) for h in humanoid.hinges]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--protocol", default="cross-subject")
    ap.add_argument("--methods", nargs="+", help="ours erd aclstm hold (default: the shipped ones)")
    ap.add_argument("--forecaster-model", nargs="+", default=[], metavar="DIR",
                    help="trained model folders instead of the shipped ones of their method")
    ap.add_argument("--data", help="a dataset of validation people instead of the protocol's (with --subjects)")
    ap.add_argument("--subjects", nargs="+", help="with --data: whose single-subject test parts (or --all-parts)")
    ap.add_argument("--all-parts", action="store_true", help="with --data: every take of --subjects")
    ap.add_argument("--every", type=int, default=1, help="with --data: every K-th take only (default 1: all)")
    ap.add_argument("--start", choices=["estimate", "truth"], default="estimate",
                    help="start state: the estimator's (the protocols') or the ground truth")
    args = ap.parse_args()
    if (args.data is None) != (args.subjects is None):
        ap.error("--data and --subjects go together")

    from egopose.data.protocols import eval_set
    from egopose.eval import metrics as M
    from egopose.eval.forecasting import SHORT, ForecastEvalConfig, evaluate_take  # SHORT: the first 1 s
    from egopose.infer.estimate import EstimationModel
    from egopose.pipelines.common import default_model_dir, open_dataset
    from egopose.pipelines.forecast import forecaster_dirs, load_forecasters

    forecasters = load_forecasters(args.methods, forecaster_dirs(args.forecaster_model))
    est = EstimationModel.load(default_model_dir())
    if args.data is None:
        ds = open_dataset(None, progress=False)
        es = eval_set(ds, args.protocol, est.meta.get("held_out_subject"))
        takes, family, where = es.takes, es.family, args.protocol
    else:
        from egopose.data.dataset import Dataset
        from forecast_validation import validation_takes

        ds = Dataset(args.data)
        takes, family = validation_takes(ds, args.subjects, args.all_parts)[::args.every], "lab"
        where = f"{ds.path}, subjects {' '.join(args.subjects)}, {len(takes)} takes"
    parts = np.array(part_of_angles(est.humanoid))
    hinge_parts = parts[2:]
    err, sq, acc, n = {}, {}, {}, 0
    for take in takes:
        gt = ds.take(take).qpos
        for r in evaluate_take(forecasters, ds, take, family, est, ForecastEvalConfig(start=args.start),
                               keep_qpos=True):
            s = int(r.take.rsplit("@", 1)[1])
            g = gt[s:s + r.frames]
            n += 1
            acc["truth"] = acc.get("truth", 0) + np.abs(M.hinge_acceleration(g[:SHORT], ds.fps))
            for name, q in r.qpos.items():
                if name == "start":
                    continue
                acc[name] = acc.get(name, 0) + np.abs(M.hinge_acceleration(q[:SHORT], ds.fps))
                d = M.pose_angles(q) - M.pose_angles(g)
                err[name] = err.get(name, 0) + np.linalg.norm(d, axis=1)
                sq[name] = sq.get(name, 0) + d ** 2
    print(f"{where} (start: {args.start}): {n} windows; E_pose at forecast frame " + ", ".join(map(str, FRAMES)))
    for name, e in err.items():
        print(f"| {name} | " + " | ".join(f"{e[f - 1] / n:.3f}" for f in FRAMES) + " |")
    print("\nsquared error by body part (rad², summed over the part's angles), at frames " + ", ".join(map(str, PART_FRAMES)))
    for name, s2 in sq.items():
        cells = []
        for f in PART_FRAMES:
            cells.append(" / ".join(f"{s2[f - 1, parts == p].sum() / n:.3f}" for p in PARTS))
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("(each cell: " + " / ".join(PARTS) + ")")
    print("\n|v̇| (rad/s², mean over hinges) at forecast frames " + ", ".join(map(str, ACCEL_FRAMES))
          + "; A_accl (first 1 s); its mean per body part (" + " / ".join(p for p in PARTS if p != "root tilt") + ")")
    for name, a in acc.items():
        a = a / n  # (SHORT - 2, H), row i centred on forecast frame i + 2
        by_part = " / ".join(f"{a[:, hinge_parts == p].mean():.2f}" for p in PARTS if p != "root tilt")
        print(f"| {name} | " + " | ".join(f"{a[f - 2].mean():.2f}" for f in ACCEL_FRAMES)
              + f" | {a.mean():.3f} | {by_part} |")


if __name__ == "__main__":
    main()
