"""Episode length and stays-up share at the start of forecasting training, with vs without the tracker warm start
(docs/forecasting.md, "The warm start"): one collection of 4,096 samples per seed on the cross-subject training
takes with real ψ, sampled and mean actions. Prints one row per case, writes nothing.

    .venv/bin/python scripts/forecaster_warm_start.py [--data DIR] [--tracker DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(Path.home() / ".cache/egopose/datasets/cmu-embedded"))
    ap.add_argument("--tracker", default="checkpoints/tracker-paper-scale/paper")
    a = ap.parse_args()
    from egopose.data.dataset import Dataset
    from egopose.data.protocols import training_takes
    from egopose.pretrained import pretrained_dir
    from egopose.rl.forecast_trainer import ForecastTrainConfig, ForecastTrainer, load_training_psi

    torch.set_num_threads(1)
    ds = Dataset(a.data)
    takes = training_takes(ds, "16")
    psi = load_training_psi(ds, takes, pretrained_dir("estimator") / "encoder")
    for init in (None, a.tracker):
        for seed in (0, 1):
            with tempfile.TemporaryDirectory() as tmp:
                cfg = ForecastTrainConfig(dataset=str(ds.path), takes=tuple(takes), out=tmp, steps_per_iter=4096,
                                          num_envs=16, seed=seed, init_from=init)
                tr = ForecastTrainer(cfg, psi=psi, progress=False)
                for mean_action in (False, True):
                    if mean_action:
                        tr.policy.log_std.fill_(-30.0)  # σ → 0: the mean action
                    b = tr.collect()
                    key = f"{'warm' if init else 'fresh'} seed{seed} {'mean-action' if mean_action else 'sampled'}"
                    print(key, json.dumps({"episodes": len(b["ep_len"]), "episode_len": float(np.mean(b["ep_len"])),
                                           "stays_up": float(np.mean(b["stayed_up"])),
                                           "reward": float(b["rew"].mean())}), flush=True)


if __name__ == "__main__":
    main()
