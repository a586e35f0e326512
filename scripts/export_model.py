"""Copy what inference needs from a trained estimation model folder into a small shippable one.

    .venv/bin/python scripts/export_model.py runs/estimator egopose/pretrained/estimator [--earlier RUN ...]
    .venv/bin/python scripts/export_model.py runs/forecaster egopose/pretrained/forecaster   # a forecasting model
    .venv/bin/python scripts/export_model.py runs/vgail egopose/pretrained/vgail --encoder-ref ../estimator/encoder

SRC is a training run (its ``policy/checkpoint``) or a folder this script wrote (a run's checkpoint
exported mid-run, to keep an iteration that later ones overwrite).

Keeps encoder/, regressor/, model.json and the policy's weights, value, z-filter, config, state and
training log; leaves out the optimiser moments, TensorBoard events and the training guides. With
``--encoder-ref REL`` the encoder is not copied: model.json names it by REL (relative to DST) and its weights'
sha256, which must be SRC's encoder's (a baseline that reads the shipped estimator's encoder). A forecasting model
(``egopose train forecaster``: model.json + policy/, no regressor) keeps model.json and the same policy files.
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

from egopose.io import atomic_dir
from egopose.rl.checkpoint import INFERENCE_FILES, checkpoint_dir


def export(src: Path, dst: Path, earlier: list[Path] = (), encoder_ref: str | None = None) -> None:
    """``earlier``: the runs this one was warm-started from, oldest first; their training logs are kept as
    ``policy/history/<n>_<run>.csv``. ``encoder_ref``: name the encoder instead of copying it."""
    import json

    from egopose.features.cnn import load_encoder
    from egopose.io import write_json
    ck = checkpoint_dir(src / "policy")  # a run's policy/checkpoint, or SRC is itself an exported folder
    forecaster = not (src / "regressor").exists()
    with atomic_dir(dst) as tmp:
        for sub in () if forecaster else ("regressor",) if encoder_ref else ("encoder", "regressor"):
            shutil.copytree(src / sub, tmp / sub)
        shutil.copy2(src / "model.json", tmp / "model.json")
        if encoder_ref:
            sha = load_encoder(src / "encoder").weights_sha256
            if load_encoder(Path(os.path.normpath(dst / encoder_ref))).weights_sha256 != sha:  # dst may not exist yet
                raise SystemExit(f"{encoder_ref} is not the encoder of {src}")
            meta = json.loads((src / "model.json").read_text())
            write_json(tmp / "model.json", {**meta, "encoder": encoder_ref, "encoder_sha256": sha})
        (tmp / "policy").mkdir()
        for f in INFERENCE_FILES:
            shutil.copy2(ck / f, tmp / "policy" / f)
        for name in ("train_log.csv", "provenance.json"):  # the log; the record of what the policy saw
            if (src / "policy" / name).exists():
                shutil.copy2(src / "policy" / name, tmp / "policy" / name)
        for i, run in enumerate(earlier, 1):
            (tmp / "policy" / "history").mkdir(exist_ok=True)
            shutil.copy2(run / "policy" / "train_log.csv", tmp / "policy" / "history" / f"{i}_{run.name}.csv")
        readme = dst / "README.md"
        if readme.exists():
            shutil.copy2(readme, tmp / "README.md")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--earlier", type=Path, nargs="*", default=[], metavar="RUN",
                    help="runs SRC was warm-started from, oldest first (their train logs go to policy/history/)")
    ap.add_argument("--encoder-ref", metavar="REL", help="name the encoder (a path relative to DST) instead of copying it")
    a = ap.parse_args()
    export(a.src, a.dst, a.earlier, a.encoder_ref)
    print(f"wrote {a.dst}")
