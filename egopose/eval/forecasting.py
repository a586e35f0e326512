"""Forecasting experiments (paper Table 1, forecasting, and Table 3): every method on every 1 s window.

Protocol (paper Sec. 5, "we test every 1s window to forecast poses in the next 3s"): in each test take of
T frames, windows start at s = 30, 60, … with s + 90 ≤ T. A forecaster gets ψ of the 30 past frames
s − 30 … s − 1 (from its own flow encoder, :func:`egopose.infer.forecasters.psi_encoder`) and the start state
at frame s − 1, and forecasts frames s … s + 89.

* start state ``estimate`` (default, the paper's test-time protocol: "provided by ego-pose estimation on
  V_{−f:0}"): the shipped estimator run on the 30 context frames alone (F's BiLSTM over them, the policy
  under physics with the value fail-safe, starting from F's estimate at frame s − 30 placed at the ground
  truth's position and heading there), its last frame's qpos and a finite-difference qvel
  (:func:`egopose.infer.forecasters.estimate_past`). No frame at or after s is seen.
* ``truth``: the ground-truth qpos and qvel of frame s − 1.

Metrics per window (:mod:`egopose.eval.metrics`, on the forecast frames only, the start frame excluded):
E_pose, E_vel, A_accl over the first 1 s (30 frames); E_pose(3s) over all 90; E_key (takes with side-view
keypoints, as in estimation — the paper reports it for the wild protocol; each frame moved rigidly to the
ground truth's root xy and heading, as estimation does) over the first 1 s; "stayed up": the share of windows in which a simulated humanoid did not fall
within the 3 s (``fell_at is None``; "–" for kinematic methods, which cannot fall). Table 3's horizons
(1/3, 2/3, 1, 2, 3 s) are the **mean E_pose over the frames up to the horizon** — the paper's Table 3 gives
the same numbers at 1 s and 3 s as Table 1's E_pose and E_pose(3s) ("computed inside the first 1s / 3s
window"), so a horizon column is a window mean, not the error at that single frame. Windows have equal
length, so the mean over windows is the frame-weighted mean.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from egopose.data.protocols import eval_set
from egopose.eval import metrics as M
from egopose.eval.experiments import TakeResult, align_root_to, plot_per_joint, side_keypoints, table_markdown
from egopose.geometry import heading_angle
from egopose.infer.forecast import CONTEXT_FRAMES, HORIZON_FRAMES, WINDOW_STRIDE, ForecastInput
from egopose.io import read_npy

METRICS = ("E_pose", "E_pose(3s)", "E_vel", "A_accl", "E_key", "stayed up", "root force")
#: Table 3's horizons: label -> frames (30 fps)
HORIZONS = {"1/3 s": 10, "2/3 s": 20, "1 s": 30, "2 s": 60, "3 s": 90}
SHORT = 30  # "the first 1s window"
HIP, SHOULDER = 8, 1
UNITS = ("E_pose, E_vel in radians (per s), A_accl radians / s² over the first 1 s of each 3 s forecast; E_pose(3s) "
         "over all 3 s; E_key unitless (side-view keypoints, first 1 s); stayed up: share of windows in which the "
         "simulated humanoid did not fall (– for kinematic methods); root force: the mean size of the external "
         "root force over the 3 s, body weights (residual force control, not in the paper; 0: the paper's "
         "physics, – for kinematic methods).")
STARTS = ("estimate", "truth")


def window_starts(T: int, context: int = CONTEXT_FRAMES, horizon: int = HORIZON_FRAMES,
                  stride: int = WINDOW_STRIDE) -> list[int]:
    """s = context, context + stride, … with s + horizon ≤ T."""
    return list(range(context, T - horizon + 1, stride))


def label(forecaster) -> str:
    """The table name of a forecaster (``ours`` -> ``Ours``, ``erd`` -> ``ERD``, ``aclstm`` -> ``acLSTM``)."""
    from egopose.infer.forecasters import LABELS

    return LABELS.get(forecaster.name, forecaster.name)


def kinematic(forecaster) -> bool:
    """Whether a forecaster has no physics (it cannot fall): the baselines say so with ``kinematic = True``."""
    return bool(getattr(forecaster, "kinematic", False))


def score_window(q: np.ndarray, g: np.ndarray, fps: float, kp: np.ndarray | None = None,
                 kp_gt: np.ndarray | None = None) -> dict[str, float]:
    """One window's metrics from the forecast q (horizon, nq) and the truth g (horizon, nq); ``kp``/``kp_gt``
    (≥ 30, K, 2): the first second's side-view keypoints, when the take has them. Horizon columns included."""
    per_frame = M.pose_error_per_frame(q, g)
    out = {"E_pose": float(per_frame[:SHORT].mean()), "E_pose(3s)": float(per_frame.mean()),
           "E_vel": M.velocity_error(q[:SHORT], g[:SHORT], fps), "A_accl": M.mean_acceleration(q[:SHORT], fps),
           "E_key": float("nan")}
    if kp is not None and kp_gt is not None:
        out["E_key"] = M.keypoint_error(kp[:SHORT], kp_gt[:SHORT], HIP, SHOULDER)
    for name, n in HORIZONS.items():
        out[name] = float(per_frame[:n].mean()) if len(per_frame) >= n else float("nan")
    return out


@dataclass(frozen=True)
class ForecastEvalConfig:
    start: str = "estimate"          # the start state: the estimator's (the paper's) or the ground truth
    frames: int | None = None        # only the first N frames of each take (quick runs)
    context: int = CONTEXT_FRAMES
    horizon: int = HORIZON_FRAMES
    stride: int = WINDOW_STRIDE


def evaluate_take(forecasters: Sequence, dataset, take: str, family: str, est_model,
                  cfg: ForecastEvalConfig = ForecastEvalConfig(), keep_qpos: bool = False) -> list[TakeResult]:
    """Every window of one take, every forecaster: one :class:`TakeResult` per window (``take``:
    ``NAME@s``, ``frames``: the horizon; ``metrics[label]`` as :func:`score_window` plus ``stayed up``;
    ``per_joint``: mean |angle error| over the first 1 s; ``qpos`` with ``keep_qpos``, plus ``"start"``)."""
    from egopose.errors import InputError
    from egopose.infer.forecasters import estimate_past, psi_encoder
    from egopose.models.estimator import take_psi

    if cfg.start not in STARTS:
        raise ValueError(f"start must be one of {', '.join(STARTS)}, not {cfg.start!r}")
    t = dataset.take(take)
    take_dir = dataset.video_dir(family, take)
    gt, gt_vel = t.qpos, t.qvel
    by_weights: dict = {}

    def psi_of(encoder) -> np.ndarray:  # ψ of this take per encoder (the estimator's and each forecaster's)
        key = getattr(encoder, "weights_sha256", None)
        if key not in by_weights:
            p = take_psi(dataset, family, take, encoder)
            if len(p) != len(gt):
                raise InputError(take_dir, f"{len(p)} frames of ψ for {len(gt)} frames of motion")
            bad = np.flatnonzero(~np.isfinite(p).all(1))
            if len(bad):
                raise InputError(take_dir, "the features ψ of this frame are not finite", frame=int(bad[0]))
            by_weights[key] = p
        return by_weights[key]

    psi = psi_of(est_model.encoder)  # the start state's estimate reads the estimator's ψ
    f_psi = [psi_of(psi_encoder(f, est_model)) for f in forecasters]
    T = min(len(gt), cfg.frames) if cfg.frames else len(gt)
    kp_all = read_npy(take_dir / "keypoints.npy") if (take_dir / "keypoints.npy").exists() else None
    results = []
    for s in window_starts(T, cfg.context, cfg.horizon, cfg.stride):
        ctx = psi[s - cfg.context:s]
        if cfg.start == "truth":
            q0, v0 = gt[s - 1].copy(), gt_vel[s - 1].copy()
        else:
            a = s - cfg.context
            _, q0, v0 = estimate_past(est_model, ctx, gt[a, :2], float(heading_angle(gt[a, 3:7])), dataset.fps)
        g = gt[s:s + cfg.horizon]
        kp_gt = kp_all[s:s + SHORT] if kp_all is not None else None
        res = TakeResult(f"{take}@{s}", cfg.horizon, {})
        for f, fp in zip(forecasters, f_psi):
            out = f.forecast(ForecastInput(fp[s - cfg.context:s].copy(), q0.copy(), v0.copy(), cfg.horizon))
            q = np.asarray(out.qpos, float)
            if q.shape != g.shape or not np.isfinite(q).all():
                raise ValueError(f"forecaster {f.name!r} returned {q.shape} poses (finite: {np.isfinite(q).all()}) "
                                 f"for a {g.shape} window of {take} at frame {s}")
            kp = (side_keypoints(est_model.humanoid, align_root_to(q[:SHORT], g[:SHORT]), take_dir, s)
                  if kp_gt is not None else None)
            m = score_window(q, g, dataset.fps, kp, kp_gt)
            m["stayed up"] = float("nan") if kinematic(f) else float(out.fell_at is None or out.fell_at >= cfg.horizon)
            force = getattr(out, "force_bw", None)
            m["root force"] = (float("nan") if kinematic(f) else 0.0 if force is None
                               else float(np.mean(force)))
            res.metrics[label(f)] = m
            res.per_joint[label(f)] = np.abs(M.pose_angles(q[:SHORT]) - M.pose_angles(g[:SHORT])).mean(0)
            if keep_qpos:
                res.qpos[label(f)] = q
        if keep_qpos:
            res.qpos["start"] = q0
        results.append(res)
    return results


def combine(results: list[TakeResult]) -> dict[str, dict[str, float]]:
    """Means over windows of every metric and horizon (NaN where no window has the metric)."""
    if not results:
        return {}
    keys = (*METRICS, *HORIZONS)
    out = {}
    for name in results[0].metrics:
        row = {}
        for k in keys:
            v = np.array([r.metrics[name][k] for r in results], float)
            row[k] = float(np.nanmean(v)) if not np.isnan(v).all() else float("nan")
        out[name] = row
    return out


def run_protocol(forecasters: Sequence, dataset, protocol: str, est_model, cfg: ForecastEvalConfig = ForecastEvalConfig(),
                 held_out: str | None = None, takes: Sequence[str] | None = None,
                 progress: bool = False) -> tuple[dict, list[TakeResult]]:
    """All windows of a protocol's test takes (or ``takes``): (table, per-window results)."""
    from tqdm import tqdm

    es = eval_set(dataset, protocol, held_out)
    results = []
    for n in tqdm(list(takes or es.takes), desc=f"forecast {protocol}", unit="take", disable=not progress):
        results += evaluate_take(forecasters, dataset, n, es.family, est_model, cfg)
    return combine(results), results


def horizons_markdown(tables: dict[str, dict], per_window: dict[str, list[TakeResult]]) -> str:
    """Table 3: E_pose (mean over the frames up to each horizon) per protocol and method."""
    cols = list(HORIZONS)
    md = ["# Ego-pose forecasting: E_pose by horizon (paper Table 3)", "",
          "E_pose in radians, the mean over the forecast frames up to each horizon (the paper's 1 s and 3 s columns "
          "equal Table 1's E_pose and E_pose(3s)), averaged over windows.", ""]
    for proto, table in tables.items():
        md += [f"**{proto} ({len(per_window[proto])} windows)**", "", "| method | " + " | ".join(cols) + " |",
               "|---|" + "---|" * len(cols)]
        for name, row in table.items():
            md.append(f"| {name} | " + " | ".join("–" if np.isnan(row[c]) else f"{row[c]:.3f}" for c in cols) + " |")
        md.append("")
    return "\n".join(md)


HORIZONS_PER_WINDOW = "forecast_horizons_per_window.csv"


def write_horizons(out_dir: str | Path, tables: dict[str, dict], per_window: dict[str, list[TakeResult]]) -> list[Path]:
    """``forecast_horizons.md``, ``forecast_horizons.csv``, ``forecast_horizons.png`` (E_pose vs horizon, one
    curve per method and protocol) and ``forecast_horizons_per_window.csv`` (every window's horizon columns, the
    input of :func:`paired_difference`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from egopose.io import atomic_path, write_text

    out_dir = Path(out_dir)
    write_text(out_dir / "forecast_horizons.md", horizons_markdown(tables, per_window))
    with atomic_path(out_dir / "forecast_horizons.csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["protocol", "method", *HORIZONS])
            for proto, table in tables.items():
                for name, row in table.items():
                    w.writerow([proto, name, *[f"{row[c]:.6g}" for c in HORIZONS]])
    with atomic_path(out_dir / HORIZONS_PER_WINDOW) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["protocol", "window", "method", *HORIZONS])
            for proto, res in per_window.items():
                for r in res:
                    for name, m in r.metrics.items():
                        w.writerow([proto, r.take, name, *[f"{m[c]:.6g}" for c in HORIZONS]])
    fig, ax = plt.subplots(figsize=(6, 3.8))
    secs = np.array(list(HORIZONS.values())) / 30.0
    for proto, table in tables.items():
        for name, row in table.items():
            ax.plot(secs, [row[c] for c in HORIZONS], marker="o", label=f"{name} ({proto})")
    ax.set_xlabel("forecast horizon (s)")
    ax.set_ylabel("E_pose up to the horizon (rad)")
    ax.set_title("Forecasting error vs horizon")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(out_dir / "forecast_horizons.png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return [out_dir / "forecast_horizons.md", out_dir / "forecast_horizons.csv", out_dir / "forecast_horizons.png",
            out_dir / HORIZONS_PER_WINDOW]


def read_horizons_per_window(path: str | Path) -> dict[tuple[str, str], dict[str, np.ndarray]]:
    """``forecast_horizons_per_window.csv`` of :func:`write_horizons` as ``{(protocol, method): {window: E_pose at
    each of HORIZONS (5,)}}``. A missing file, a header that is not this writer's, a short row or a value that is
    not a number is an :class:`InputError` naming the file and line."""
    from egopose.errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "missing: written by egopose eval --task forecast (this version or later)")
    out: dict = {}
    with open(path, newline="") as f:
        rows = csv.reader(f)
        header = next(rows, None)
        if header != ["protocol", "window", "method", *HORIZONS]:
            raise InputError(path, f"not a per-window horizon table (header {header!r})", line=1)
        for i, row in enumerate(rows, start=2):
            try:
                if len(row) != 3 + len(HORIZONS):
                    raise ValueError(f"{len(row)} fields, expected {3 + len(HORIZONS)}")
                vals = np.array([float(v) for v in row[3:]])
            except ValueError as e:
                raise InputError(path, str(e), line=i) from None
            out.setdefault((row[0], row[2]), {})[row[1]] = vals
    return out


def paired_difference(a: np.ndarray, b: np.ndarray, resamples: int = 10000, seed: int = 0,
                      level: float = 0.95) -> dict[str, float]:
    """Paired comparison of two methods' per-window errors a, b (W,) on the same windows: the mean difference
    a − b, its percentile bootstrap interval at ``level`` (windows resampled with replacement, ``resamples``
    times, seeded: deterministic), and the share of windows where a is lower. Negative: a is better."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"paired errors need two equal non-empty vectors, got {a.shape} and {b.shape}")
    d = a - b
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, d.size, size=(resamples, d.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return {"mean": float(d.mean()), "low": float(lo), "high": float(hi), "a_better": float((d < 0).mean()),
            "windows": int(d.size)}


def write_forecast_tables(out_dir: str | Path, tables: dict[str, dict], per_window: dict[str, list[TakeResult]],
                          info: dict, humanoid=None) -> list[Path]:
    """``forecast.md``/``.csv``, ``forecast_per_window.csv`` (the estimation writers), Table 3's files, and with
    ``humanoid`` a per-joint plot (first 1 s) per protocol."""
    from egopose.eval.experiments import write_tables

    paths = write_tables(out_dir, tables, per_window, info, stem="forecast", metrics=METRICS,
                         heading="Ego-pose forecasting results", units=UNITS, per="window", note=None)
    paths += write_horizons(out_dir, tables, per_window)
    if humanoid is not None:
        for proto, res in per_window.items():
            if res:
                paths.append(plot_per_joint(Path(out_dir) / f"per_joint_forecast_{proto}.png", res, humanoid,
                                            f"Per-joint forecasting error (first 1 s), {proto}",
                                            methods=tuple(res[0].metrics)))
    return paths


def forecast_markdown(table: dict, title: str) -> str:
    """Table 1's forecasting columns of one protocol (for printing)."""
    return table_markdown(table, title, METRICS, note=None)
