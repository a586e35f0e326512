"""Training curves of a PPO run from its ``train_log.csv``: reward (and every term) and episode length."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from egopose.io import atomic_path


def plot_training_curve(log: str | Path, out_png: str | Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(Path(log).open()))
    x = np.array([float(r["samples"]) for r in rows]) / 1e6
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(x, [float(r["reward"]) for r in rows], label="reward per step (training, with exploration noise)")
    for k in ("r_pose", "r_end_effector", "r_root_pose", "r_root_velocity"):
        ax[0].plot(x, [float(r[k]) for r in rows], lw=0.8, alpha=0.7, label=k[2:])
    ax[0].set_xlabel("samples (millions)")
    ax[0].set_ylabel("reward")
    ax[0].legend(fontsize=7)
    ax[1].plot(x, [float(r["episode_len"]) for r in rows], color="C3")
    ax[1].set_xlabel("samples (millions)")
    ax[1].set_ylabel("mean episode length (steps, max 200)")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(out_png)
