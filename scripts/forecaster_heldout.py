"""A quick check of forecasting policies on a held-out subject's takes (not the paper's forecast evaluation, which
is ``egopose eval --task forecast``): windows every 30 frames, 30 context frames of ψ, the ground-truth start state,
90 forecast frames with the policy's mean action; the share of forecasts that stay up for the whole horizon, the
mean first fall frame, and E_pose (``egopose.eval.metrics.pose_error``) over the first 1 s and the 3 s.

    .venv/bin/python scripts/forecaster_heldout.py MODEL [MODEL ...] [--init-from TRACKER] [--fresh] [--out FILE.json]

``--init-from``/``--fresh`` add the untrained policy of a warm-started / a fresh run (iteration 0) as rows.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def windows(ds, subject: str, context: int = 30, horizon: int = 90, stride: int = 30):
    for n in ds.take_names:
        if ds.entry(n)["subject"] != subject:
            continue
        t = ds.take(n)
        for s in range(context - 1, t.num_frames - horizon, stride):
            yield n, s


def check(fc, ds, psi: dict, subject: str, head_min: dict) -> dict:
    from egopose.eval.metrics import pose_error
    from egopose.infer.forecast import ForecastInput

    up, fell, e1, e3 = [], [], [], []
    for n, s in windows(ds, subject):
        t = ds.take(n)
        out = fc.forecast(ForecastInput(psi[n][s - 29:s + 1], t.qpos[s], t.qvel[s], 90, head_z_min=head_min[n]))
        gt = t.qpos[s + 1:s + 91]
        up.append(out.fell_at is None)
        fell.append(90 if out.fell_at is None else out.fell_at)
        q = np.nan_to_num(out.qpos)
        e1.append(pose_error(q[:30], gt[:30]))
        e3.append(pose_error(q, gt))
    return {"windows": len(up), "stays_up": float(np.mean(up)), "mean_frames_before_fall": float(np.mean(fell)),
            "E_pose_1s": float(np.mean(e1)), "E_pose_3s": float(np.mean(e3))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*", type=Path)
    ap.add_argument("--init-from", metavar="TRACKER")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--subject", default="16")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    import torch

    from egopose.data.dataset import Dataset
    from egopose.humanoid.model import Humanoid
    from egopose.models.forecaster import ControlForecaster, load_forecaster
    from egopose.pretrained import pretrained_dir
    from egopose.rl.forecast_trainer import ForecastTrainConfig, ForecastTrainer, load_training_psi
    from egopose.sim.reference import load_references

    torch.set_num_threads(1)
    fcs = {str(m): load_forecaster(m) for m in a.models}
    meta = next(iter(fcs.values())).meta if fcs else {}
    ds = Dataset(meta.get("dataset") or Path.home() / ".cache/egopose/datasets/cmu-embedded")
    enc = Path(meta.get("encoder") or pretrained_dir("estimator") / "encoder")
    if not enc.is_dir():  # a record of where it was at training (a shipped model: the shipped estimator's)
        enc = pretrained_dir("estimator") / "encoder"
    from egopose.features.flow import file_sha256

    if meta.get("encoder_sha256") and file_sha256(enc / "encoder.safetensors") != meta["encoder_sha256"]:
        raise SystemExit(f"{enc} is not the encoder the forecaster was trained with")
    names = sorted({n for n, _ in windows(ds, a.subject)})
    psi = dict(zip(names, load_training_psi(ds, names, enc)))
    h = Humanoid.load()
    head_min = {r.name: r.head_z_min for r in load_references(ds, names, h)}
    for label, init in (("warm start, untrained", a.init_from), ("fresh, untrained", "" if a.fresh else None)):
        if init is None:
            continue
        train = meta.get("training_takes") or names
        cfg = ForecastTrainConfig(dataset=str(ds.path), takes=tuple(train), out="/nonexistent-forecaster-check",
                                  init_from=init or None)
        tr = ForecastTrainer(cfg, psi=[np.zeros((ds.take(n).num_frames, 128), np.float32) for n in train],
                             progress=False)
        tr.policy.eval()
        fcs[label] = ControlForecaster(tr.policy, tr.norm.mean.copy(), tr.norm.std.copy(), tr.norm.clip, cfg.env,
                                       Path("."), {})
    res = {k: check(fc, ds, psi, a.subject, head_min) for k, fc in fcs.items()}
    for k, v in res.items():
        print(k, json.dumps(v))
    if a.out:
        from egopose.io import write_json

        write_json(a.out, res)


if __name__ == "__main__":
    main()
