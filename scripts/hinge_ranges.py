"""Compute a humanoid's data joint ranges (``--joint-ranges data``) from a dataset's training takes.

    .venv/bin/python scripts/hinge_ranges.py --data runs/data/paper-scale-v2 --held-out 131 \
        [--model egopose/humanoid/assets/humanoid_cmu.xml]

Takes: the single-subject training parts (first 80 %, mirrored copies included) of every subject but the
``--held-out`` ones, the takes ``egopose train tracker --held-out`` trains on. Per hinge the 0.01–99.99
percentile range of their angles, 10° wider on both sides (``egopose.humanoid.ranges.hinge_ranges``), is
written beside the model as ``<model>.ranges.json``. Prints, per hinge, the range and the share of frames
outside it, and the share of the held-out people's frames outside.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset folder")
    ap.add_argument("--held-out", nargs="+", required=True, metavar="SUBJECT", help="subjects whose takes are not used")
    ap.add_argument("--model", help="humanoid MJCF (default: the shipped one)")
    ap.add_argument("--test-people", nargs="*", default=[], metavar="DATASET:SUBJECT",
                    help="only reported: the share of these people's frames outside the ranges")
    args = ap.parse_args()
    from egopose.data.dataset import Dataset
    from egopose.humanoid.builder import file_sha256
    from egopose.humanoid.model import Humanoid, default_model_path
    from egopose.humanoid.ranges import MARGIN, PERCENTILES, hinge_ranges, outside, ranges_file, write_ranges
    from egopose.rl.tracking import single_subject_takes

    model = Path(args.model) if args.model else default_model_path()
    h = Humanoid.load(model)
    ds = Dataset(args.data)
    missing = set(args.held_out) - set(ds.subjects)
    if missing:
        ap.error(f"--held-out names subjects {args.data} does not have: {', '.join(sorted(missing))}")
    takes = [n for n in single_subject_takes(ds, "train") if ds.entry(n)["subject"] not in set(args.held_out)]
    angles = np.concatenate([ds.take(n).qpos[:, 7:] for n in takes])
    ranges = hinge_ranges(angles)
    names = [x.name for x in h.hinges]
    free = np.flatnonzero(h.model.jnt_limited[1:] == 0)  # the hinges the option limits
    out = ranges_file(model)
    write_ranges(out, names, ranges, file_sha256(model), {
        "dataset": str(ds.path), "held_out_subjects": sorted(args.held_out),
        "subjects": sorted({ds.entry(n)["subject"] for n in takes}), "takes": len(takes), "frames": len(angles),
        "percentiles": list(PERCENTILES), "margin_deg": round(float(np.rad2deg(MARGIN)), 6),
        "note": "the single-subject training takes (mirrors included) of every subject but the held-out ones; "
                "used for the hinges the builder leaves unlimited (knees and elbows keep theirs)"})
    print(f"{len(takes)} takes, {len(angles)} frames of {ds.path} (held out: {', '.join(args.held_out)})")
    for i, n in enumerate(names):
        lo, hi = np.rad2deg(ranges[i])
        share = np.mean((angles[:, i] < ranges[i, 0]) | (angles[:, i] > ranges[i, 1]))
        used = "" if i in free else "  (keeps the builder's range)"
        print(f"{n:16s} {lo:8.1f} {hi:8.1f} deg  outside {100 * share:.3f} %{used}")
    print(f"training frames outside on some limited hinge: {100 * outside(angles, ranges, free).mean():.3f} %")
    for spec in args.test_people:
        folder, subject = spec.rsplit(":", 1)
        other = Dataset(folder)
        a = np.concatenate([other.take(n).qpos[:, 7:] for n in other.originals(subject)])
        print(f"{spec}: {len(a)} frames, outside on some limited hinge {100 * outside(a, ranges, free).mean():.3f} %")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
