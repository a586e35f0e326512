"""Score forecasting models on people no reported protocol scores: the validation a shipping choice is made on.

    .venv/bin/python scripts/forecast_validation.py checkpoints/forecaster-halfangle/a14 egopose/pretrained/forecaster \
        --data runs/data/fval --subjects 2 9 12 13 14 [--baselines hold erd aclstm]

The takes are the single-subject test parts of ``--subjects`` in ``--data`` (``--all-parts``: all their takes), from
their lab video (render it first with ``egopose video render DATA --family lab [--part test] --ego-only``). The paper-scale trackers the forecasters
start from trained on those people's training parts only, and no forecaster, estimator or F saw them, so the test
parts are new to every component, and none of the reported protocols scores them (docs/forecasting.md). Every
window as in ``egopose eval --task forecast`` (1 s apart, 30 context frames, 3 s forecast), start states from the
estimator (default: the shipped one; ``--start truth``: the ground truth). One markdown row per model: windows, E_pose at 1/3, 2/3, 1, 2 and 3 s,
A_accl (first 1 s) and the share of windows the humanoid stays up.
"""

from __future__ import annotations

import argparse
import time

from egopose.data.dataset import Dataset
from egopose.eval.forecasting import HORIZONS, ForecastEvalConfig, combine, evaluate_take
from egopose.infer.estimate import EstimationModel
from egopose.infer.forecasters import load_method
from egopose.pipelines import default_model_dir


def validation_takes(ds: Dataset, subjects: list[str], all_parts: bool = False) -> list[str]:
    """The single-subject test parts of ``subjects`` (mirrors have no test part of their own); ``all_parts``:
    every original take of theirs (people no component saw in any part, e.g. CMU 131)."""
    missing = [s for s in subjects if s not in ds.subjects]
    if missing:
        raise SystemExit(f"{ds.path}: no subject {missing[0]!r} (has {', '.join(ds.subjects)})")
    if all_parts:
        return [n for s in subjects for n in ds.originals(s)]
    return [n for s in subjects for n in ds.split("single-subject", s)["test"]]


def row(name: str, table: dict, windows: int) -> str:
    r = table[next(iter(table))]
    hz = " / ".join(f"{r[h]:.3f}" for h in HORIZONS)
    up = r["stayed up"]
    return f"| {name} | {windows} | {hz} | {r['A_accl']:.3f} | {'–' if up != up else f'{up:.2f}'} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*", help="forecasting-policy model folders ('ours')")
    ap.add_argument("--data", required=True, help="dataset folder holding the validation people")
    ap.add_argument("--subjects", nargs="+", required=True)
    ap.add_argument("--baselines", nargs="*", default=[], choices=["hold", "erd", "aclstm"],
                    help="shipped baselines to score beside them")
    ap.add_argument("--all-parts", action="store_true",
                    help="every take of the subjects, not only their test parts (for people no component saw at all)")
    ap.add_argument("--estimator", default=None, help="estimation model of the start states (default: shipped)")
    ap.add_argument("--start", choices=["estimate", "truth"], default="estimate",
                    help="start state: the estimator's on the context frames (the protocols'), or the ground truth "
                    "(the forecast alone, without the estimator's error on these people)")
    a = ap.parse_args()
    ds = Dataset(a.data)
    takes = validation_takes(ds, a.subjects, a.all_parts)
    est = EstimationModel.load(a.estimator or default_model_dir())
    cfg = ForecastEvalConfig(start=a.start)
    print(f"validation: subjects {' '.join(a.subjects)} of {ds.path}, {len(takes)} takes; start states: "
          + (f"the estimator {est.path}" if a.start == "estimate" else "the ground truth"))
    print("| forecaster | windows | E_pose " + " / ".join(HORIZONS) + " | A_accl | stays up |")
    print("|---|---|---|---|---|")
    runs = [(b, load_method(b)) for b in a.baselines] + [(m, load_method("ours", m)) for m in a.models]
    for name, f in runs:
        t0 = time.perf_counter()
        results = [r for n in takes for r in evaluate_take([f], ds, n, "lab", est, cfg)]
        if not results:
            raise SystemExit(f"{ds.path}: no test part of {', '.join(a.subjects)} holds a 120-frame window")
        print(row(name, combine(results), len(results)) + f" <!-- {time.perf_counter() - t0:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
