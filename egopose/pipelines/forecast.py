"""Jobs of ``egopose train forecast-baseline``, ``egopose eval --task forecast`` and ``egopose forecast``."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Sequence

from egopose.errors import InputError
from egopose.io import check_output_path
from egopose.pipelines.common import Echo, default_model_dir, ensure_video, open_dataset, read_frames, stderr


def _training_psi(ds, takes: Sequence[str], encoder_dir: Path, progress: bool, note: Echo):
    """ψ of the takes' lab video, rendering the (egocentric) video first where it is missing."""
    from egopose.features.cache import features_for_take
    from egopose.video.render import RenderConfig, render_dataset

    missing = [n for n in takes if not (ds.video_dir("lab", n) / "ego.npy").exists()]
    if missing:
        note(f"rendering lab video of {', '.join(missing)} ...")
        render_dataset(ds.path, "lab", seed=0, takes=missing, progress=progress,
                       config=RenderConfig(side=False, mp4=False))
    return {n: features_for_take(ds.video_dir("lab", n), encoder_dir, progress=progress) for n in takes}


def train_forecast_baseline(out: str | Path, method: str, data: str | Path | None = None,
                            held_out: str | None = None, minutes: float = 9.0, seed: int = 0,
                            estimator: str | Path | None = None, progress: bool = True, echo: Echo = print,
                            note: Echo = stderr):
    """``egopose train forecast-baseline``: ERD or acLSTM on the cross-subject training takes (every subject but
    ``held_out``: their first 80 %, lab video, ψ from the estimation model's encoder); writes ``out/``."""
    import torch

    from egopose.data.protocols import held_out_subject, training_takes
    from egopose.models.estimator import read_model_meta
    from egopose.models.forecast_baselines import (METHODS, BaselineTrainConfig, Sequence_, save_baseline,
                                                   train_baseline)

    if method not in METHODS:
        raise InputError(None, f"--method must be one of {', '.join(METHODS)}, not {method!r}")
    if not minutes > 0:
        raise InputError(None, f"--minutes must be positive, got {minutes}")
    out = check_output_path(out, "dir", "--out")
    est_dir = Path(estimator) if estimator else default_model_dir()
    enc = est_dir / "encoder"
    if not enc.is_dir():
        raise InputError(enc, "missing: the estimation model has no flow encoder")
    ds = open_dataset(data, progress=progress)
    meta = read_model_meta(est_dir)
    held = held_out_subject(ds, held_out or meta.get("held_out_subject"))
    takes = training_takes(ds, held)
    torch.set_num_threads(1)  # the budget is one core
    psi = _training_psi(ds, takes, enc, progress, note)
    seqs = []
    for n in takes:
        t = ds.take(n)
        p = psi[n]
        if len(p) != len(t.qpos):
            raise InputError(ds.video_dir("lab", n), f"{len(p)} frames of ψ for {len(t.qpos)} frames of motion")
        seqs.append(Sequence_(n, p, t.qpos, t.qvel))
    cfg = BaselineTrainConfig(method=method, minutes=minutes, seed=seed)
    t0 = time.time()

    def report(rec: dict) -> None:
        note(f"{method} step {rec['step']}: loss {rec['loss']:.3f}, val {rec['val']:.3f} ({rec['minutes']:.1f} min)")

    tb = train_baseline(seqs, cfg, ds.fps, callback=report)
    command = "egopose " + " ".join(sys.argv[1:]) if len(sys.argv) > 1 else "egopose train forecast-baseline"
    save_baseline(out, tb, {"dataset": str(ds.path), "held_out_subject": held, "encoder": str(enc),
                            "training_takes": list(takes), "command": command,
                            "train_minutes": round((time.time() - t0) / 60.0, 2)})
    best = tb.history[-1] if tb.history and "best_val" in tb.history[-1] else {}
    echo(f"wrote {out} ({method}, {tb.data['train_windows']} training windows, best validation loss "
         f"{best.get('best_val', float('nan')):.3f} at step {best.get('best_step', '-')}, "
         f"{(time.time() - t0) / 60.0:.1f} min)")
    return tb


def evaluate_forecast(*a, **k):  # placeholder, replaced below
    raise NotImplementedError


def forecast_video(*a, **k):  # placeholder, replaced below
    raise NotImplementedError
