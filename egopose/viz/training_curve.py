"""Training curves of a PPO run from its ``train_log.csv``: reward (and every term), episode length and,
where logged, the policy's action change between consecutive steps. A run trained in stages (each warm-started
from the one before) is drawn end to end, stage boundaries marked."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from egopose.io import atomic_path


def _col(rows: list[dict], k: str) -> np.ndarray:
    return np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows])


def concat_stages(stages: list[tuple[str | Path, str | None]]) -> tuple[list[dict], list[tuple[float, str | None]]]:
    """The rows of several stages' logs end to end: each stage counts its samples from 0, here they continue
    from the stage before. Returns the rows (``samples`` as float) and (first sample, label) per stage."""
    rows, bounds, offset = [], [], 0.0
    for path, label in stages:
        for r in csv.DictReader(Path(path).open()):
            rows.append({**r, "samples": offset + float(r["samples"])})
        bounds.append((offset, label))
        offset = rows[-1]["samples"] if rows else offset
    return rows, bounds


def plot_training_curve(log: str | Path | list, out_png: str | Path, title: str) -> Path:
    """``log``: one ``train_log.csv``, or a list of (path, stage label) drawn one after the other."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, bounds = concat_stages([(log, None)] if isinstance(log, (str, Path)) else list(log))
    x = _col(rows, "samples") / 1e6
    has_change = np.isfinite(_col(rows, "action_change")).any() if rows and "action_change" in rows[-1] else False
    fig, ax = plt.subplots(1, 3 if has_change else 2, figsize=(15 if has_change else 10, 3.6))
    ax[0].plot(x, _col(rows, "reward"), label="reward per step (training, with exploration noise)")
    for k in ("r_pose", "r_end_effector", "r_root_pose", "r_root_velocity"):
        ax[0].plot(x, _col(rows, k), lw=0.8, alpha=0.7, label=k[2:])
    ax[0].set_ylabel("reward")
    ax[0].legend(fontsize=6, loc="lower right")
    ax[1].plot(x, _col(rows, "episode_len"), color="C3")
    ax[1].set_ylabel("mean episode length (steps, max 200)")
    if has_change:
        ax[2].plot(x, _col(rows, "action_change"), color="C4")
        ax[2].set_ylabel("‖μ(s_t) − μ(s_t+1)‖² (rad²)")
        ax[2].set_xlim(ax[0].get_xlim())
    for a in ax:
        a.set_xlabel("samples (millions)")
        for b, _ in bounds[1:]:
            a.axvline(b / 1e6, color="0.5", lw=0.8, ls="--")
    if len(bounds) > 1:
        for b, label in bounds:
            ax[1].annotate(label, (b / 1e6, 1.0), xycoords=("data", "axes fraction"), fontsize=6,
                           rotation=90, va="top", ha="left")
    return _save(fig, title, out_png, 110)


def _save(fig, title: str, out_png: str | Path, dpi: int) -> Path:
    """Title, layout and an atomic PNG write; closes the figure."""
    import matplotlib.pyplot as plt

    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    plt.close(fig)
    return Path(out_png)


#: The PPO health panels of :func:`plot_ppo_runs`: column of ``train_log.csv`` and its axis label.
HEALTH_PANELS = (("reward", "reward per step (training)"), ("episode_len", "mean episode length (steps)"),
                 ("falls_per_min", "falls per simulated minute"), ("approx_kl", "approx. KL per update"),
                 ("clip_frac", "clip fraction"), ("policy_lr", "policy learning rate"))


def plot_ppo_runs(logs: dict[str, str | Path], out_png: str | Path, title: str, panels=HEALTH_PANELS) -> Path:
    """Several runs side by side against samples: reward, episode length, falls per minute, KL, clip
    fraction and the (adapted) learning rate (``panels``: six (column, axis label) pairs to draw instead).
    ``logs``: label -> ``train_log.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(14, 6.4))
    for label, log in logs.items():
        rows, _ = concat_stages([(log, None)])
        x = _col(rows, "samples") / 1e6
        for ax, (k, _) in zip(axes.ravel(), panels):
            if rows and k in rows[-1]:
                ax.plot(x, _col(rows, k), label=label, lw=1.0)
    for ax, (k, name) in zip(axes.ravel(), panels):
        ax.set_xlabel("samples (millions)")
        ax.set_ylabel(name)
        if k == "policy_lr":
            ax.set_yscale("log")
    axes[0, 0].legend(fontsize=7)
    return _save(fig, title, out_png, 100)
