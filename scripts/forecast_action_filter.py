"""Score a forecasting policy with a test-time low-pass of its PD targets (``action_filter`` in model.json).

    .venv/bin/python scripts/forecast_action_filter.py egopose/pretrained/forecaster --alpha 0 0.3 0.5 0.7 \
        [--alpha-upper 0.8 0.9] --out runs/fc_filter [--protocols cross-subject]

For each α, ``OUT/a<α>/`` is a model folder that names MODEL's policy and ψ encoder (absolute paths, nothing copied)
and records ``"action_filter": α`` in its model.json (:func:`egopose.models.forecaster.load_forecaster` applies it;
α = 0 is the model as trained), scored as ``egopose eval --task forecast --methods ours --forecaster-model OUT/a<α>``
does, into ``OUT/a<α>/eval/``. With ``--alpha-upper``, every pair (α, α_u): ``OUT/a<α>u<α_u>/`` records also
``"action_filter_upper": α_u`` (the trunk, neck, head and arm hinges' α; the legs keep α). Prints one row per
setting and protocol: E_pose at 1/3, 2/3, 1, 2 and 3 s, A_accl (first 1 s) and the share of windows the humanoid
stays up.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from egopose.io import read_json, write_json


def filtered_model(model: Path, alpha: float, out: Path, upper: float | None = None) -> Path:
    """A model folder ``out`` that is ``model`` with a test-time action filter α (and α ``upper`` on the upper
    body's hinges, when given; the policy linked, not copied)."""
    meta = read_json(model / "model.json")
    enc = meta.get("encoder")
    if enc is not None and not Path(enc).is_absolute():
        meta["encoder"] = str((model / enc).resolve())
    out.mkdir(parents=True, exist_ok=True)
    meta = {**meta, "action_filter": alpha}
    meta.pop("action_filter_upper", None)
    if upper is not None:
        meta["action_filter_upper"] = upper
    write_json(out / "model.json", meta)
    link = out / "policy"
    if not link.exists():
        link.symlink_to((model / "policy").resolve(), target_is_directory=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", type=Path, help="forecasting model folder (model.json + policy/)")
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.0, 0.3, 0.5, 0.7])
    ap.add_argument("--alpha-upper", type=float, nargs="+", default=None,
                    help="also α of the trunk, neck, head and arm hinges alone (every pair with --alpha)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--protocols", nargs="+", default=["single-subject", "cross-subject", "wild"])
    a = ap.parse_args()

    from egopose.eval.forecasting import HORIZONS
    from egopose.pipelines.forecast import evaluate_forecast

    rows = []
    settings = [(alpha, u) for alpha in a.alpha for u in (a.alpha_upper or [None])]
    for alpha, upper in settings:
        name = f"a{alpha:g}" + ("" if upper is None else f"u{upper:g}")
        d = filtered_model(a.model, alpha, a.out / name, upper)
        cmd = f"scripts/forecast_action_filter.py {a.model} --alpha {alpha:g}" + (
            "" if upper is None else f" --alpha-upper {upper:g}")
        evaluate_forecast(d / "eval", a.protocols, methods=["ours"], model_dirs={"ours": d}, progress=False,
                          command=cmd, echo=lambda s: None)
        label = f"{alpha:g}" if upper is None else f"{alpha:g}, upper {upper:g}"
        with open(d / "eval" / "forecast_horizons.csv") as f:
            hz = {(r["protocol"], r["method"]): r for r in csv.DictReader(f)}
        with open(d / "eval" / "forecast.csv") as f:
            for r in csv.DictReader(f):
                h = hz[(r["protocol"], r["method"])]
                rows.append(f"| {label} | {r['protocol']} | " + " / ".join(f"{float(h[k]):.3f}" for k in h
                            if k not in ("protocol", "method")) + f" | {float(r['A_accl']):.3f} | {float(r['stayed up']):.2f} |")
        print(rows[-1], flush=True)
    print(f"\n| α | protocol | E_pose at {', '.join(HORIZONS)} | A_accl | stayed up |\n| --- | --- | --- | --- | --- |")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
