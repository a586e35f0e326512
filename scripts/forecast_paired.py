"""Is one forecaster better than another, or within the windows' noise? A paired bootstrap per horizon.

    .venv/bin/python scripts/forecast_paired.py EVAL_A [EVAL_B] --a Ours --b ERD [--protocols cross-subject]

EVAL_A, EVAL_B: output folders of ``egopose eval --task forecast`` (their ``forecast_horizons_per_window.csv``); one
folder when it holds both methods. The windows are paired by name (the same take and start frame; scored from the
same start states when both runs used the same estimator and machine), and for each protocol and Table 3 horizon it
prints the two means, the mean difference A − B with its 95 % percentile bootstrap interval over windows (10,000
resamples, seed 0: the same numbers every run) and the share of windows where A is lower. An interval that excludes
0 says the difference is larger than what resampling these windows moves; it does not cover a rerun of training.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from egopose.errors import InputError
from egopose.eval.forecasting import HORIZONS, HORIZONS_PER_WINDOW, paired_difference, read_horizons_per_window


def fail(message: str) -> None:
    """One line on stderr, exit code 2 (the egopose command's code for bad input)."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("evals", nargs="+", help="one or two egopose eval --task forecast output folders")
    ap.add_argument("--a", required=True, help="method A's table name in EVAL_A (e.g. Ours)")
    ap.add_argument("--b", required=True, help="method B's table name in EVAL_B, or in EVAL_A (e.g. ERD)")
    ap.add_argument("--protocols", nargs="+", default=None, help="default: every protocol in both")
    args = ap.parse_args()
    if len(args.evals) > 2:
        ap.error("one or two eval folders")
    try:
        ta = read_horizons_per_window(Path(args.evals[0]) / HORIZONS_PER_WINDOW)
        tb = read_horizons_per_window(Path(args.evals[-1]) / HORIZONS_PER_WINDOW)
    except InputError as e:
        fail(str(e))
    protos = args.protocols or sorted({p for p, m in ta if m == args.a} & {p for p, m in tb if m == args.b})
    if not protos:
        fail(f"no protocol has both {args.a!r} (in {args.evals[0]}) and {args.b!r} (in {args.evals[-1]})")
    print(f"| protocol | horizon | {args.a} | {args.b} | {args.a} − {args.b} [95 % interval] | {args.a} lower in |")
    print("| --- | --- | --- | --- | --- | --- |")
    for proto in protos:
        wa, wb = ta.get((proto, args.a)), tb.get((proto, args.b))
        if wa is None or wb is None:
            fail(f"{proto}: {args.a if wa is None else args.b} is not in its table")
        common = sorted(set(wa) & set(wb))
        if not common or len(common) != len(wa) or len(common) != len(wb):
            fail(f"{proto}: the two tables score different windows ({len(wa)} and {len(wb)}, "
                             f"{len(common)} in common)")
        A = np.stack([wa[w] for w in common])
        B = np.stack([wb[w] for w in common])
        for j, h in enumerate(HORIZONS):
            r = paired_difference(A[:, j], B[:, j])
            print(f"| {proto} ({r['windows']}) | {h} | {A[:, j].mean():.3f} | {B[:, j].mean():.3f} | "
                  f"{r['mean']:+.3f} [{r['low']:+.3f}, {r['high']:+.3f}] | {r['a_better']:.0%} |")


if __name__ == "__main__":
    main()
