"""Estimation experiments (paper Table 1, estimation): run a model on a protocol's takes, score every method.

Methods: ``Ours`` (the policy under physics, value fail-safe), ``PoseReg`` (F's states with the root
integrated), ``PathPose`` (a chain CRF over retrieved training poses, :mod:`egopose.models.pathpose`; it needs
a bank built on the estimation model's ψ, passed as ``pathpose``), ``VGAIL`` (the control baseline: a policy of
joint torques trained with a video-conditioned GAIL reward, :mod:`egopose.rl.gail`; its own estimation model
folder, passed as ``vgail``, under the same value fail-safe), and the ablations ``Ours (no fail-safe)``,
``Ours (naive reset)`` (reset once fallen) and ``PD on F, no policy`` (PD targets = F's next pose, value
fail-safe: what the learned correction adds).
Metrics per take (:mod:`egopose.eval.metrics`), combined over takes weighted by frames.

E_key compares side-view keypoints: the estimate's keypoints are projected through the take's side
camera after moving each frame's estimate rigidly to the ground truth's root position and heading
(the side camera follows the ground-truth path; global drift is not what E_key measures).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from egopose.data.protocols import eval_set
from egopose.eval import metrics as M
from egopose.geometry import heading_angle, quat_from_axis_angle, quat_mul
from egopose.io import read_npy

#: method -> (fail-safe mode, scale of the policy's correction[, streaming look-ahead]); PoseReg (None) and
#: PathPose ("pathpose") have no simulation; VGAIL ("vgail") simulates its own model. The streaming rows run F's
#: BiLSTM as ``egopose stream`` does (:mod:`egopose.stream.context`: the backward direction over the next L frames
#: only), then the same simulation.
METHODS = {"Ours": ("value", 1.0), "PoseReg": None, "PathPose": "pathpose", "VGAIL": "vgail",
           "Ours (no fail-safe)": ("none", 1.0), "Ours (naive reset)": ("fallen", 1.0),
           "PD on F, no policy": ("value", 0.0),
           "Ours, streaming (look-ahead 10)": ("value", 1.0, 10), "Ours, streaming (causal, look-ahead 0)": ("value", 1.0, 0)}
#: the offline methods (what ``egopose demo`` scores)
OFFLINE_METHODS = tuple(k for k, v in METHODS.items() if not isinstance(v, tuple) or len(v) == 2)
METRICS = ("E_pose", "E_key", "E_vel", "A_accl", "N_reset", "E_pose†", "E_vel†", "A_accl†")
#: The authors' released evaluation (``metrics.authors_scores``): averaged over takes, not frames.
TAKE_MEAN = ("E_pose†", "E_vel†", "A_accl†")
HIP, SHOULDER = 8, 1  # keypoint indices (mid_hip, neck) that normalise E_key


@dataclass
class TakeResult:
    take: str
    frames: int
    metrics: dict[str, dict[str, float]]                 # method -> metric -> value
    per_joint: dict[str, np.ndarray] = field(default_factory=dict)  # method -> (2 + H,) mean |angle error|
    qpos: dict[str, np.ndarray] = field(default_factory=dict)       # method -> (T, nq)
    resets: dict[str, list[int]] = field(default_factory=dict)      # method -> frames reset


def align_root_to(qpos: np.ndarray, qpos_gt: np.ndarray) -> np.ndarray:
    """Each frame moved rigidly so its root's xy and heading equal the ground truth's. (T, nq) -> (T, nq)"""
    out = qpos.copy()
    dyaw = heading_angle(qpos_gt[:, 3:7]) - heading_angle(qpos[:, 3:7])
    rot = quat_from_axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (len(qpos), 3)), dyaw)
    out[:, 3:7] = quat_mul(rot, qpos[:, 3:7])
    out[:, :2] = qpos_gt[:, :2]
    return out


def side_keypoints(humanoid, qpos: np.ndarray, take_dir: Path, start: int = 0) -> np.ndarray:
    """Keypoints of poses ``qpos`` (T, nq) through the side camera of a rendered take, frames ``start`` …
    ``start + T − 1`` of its camera path. -> (T, K, 2) pixels"""
    from egopose.io import read_json, read_npz, reading
    from egopose.video.camera import Pinhole, keypoint_sources, keypoints_world, project

    meta = read_json(take_dir / "meta.json")
    cam = read_npz(take_dir / "side_camera.npz")
    m = humanoid.model
    d = mujoco.MjData(m)
    src = keypoint_sources(m, humanoid.body_by_role)
    kp = np.empty((len(qpos), len(src), 3))
    for t in range(len(qpos)):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        kp[t] = keypoints_world(d, src)
    with reading(take_dir / "meta.json", "wrong side camera"):
        size = (int(meta["side"]["size"][0]), int(meta["side"]["size"][1]))
        fovy = float(np.rad2deg(2.0 * np.arctan(size[1] / (2.0 * float(meta["side"]["focal_px"])))))
    T = len(qpos)
    with reading(take_dir / "side_camera.npz", "wrong side camera"):
        if cam["pos"].shape[0] < start + T or cam["xmat"].shape[0] < start + T:
            raise ValueError(f"{cam['pos'].shape[0]} frames of camera poses for frames {start} to {start + T - 1}")
        uv, _ = project(kp, Pinhole(cam["pos"][start:start + T], cam["xmat"][start:start + T], fovy, size))
    return uv


def score(qpos: np.ndarray, qpos_gt: np.ndarray, kp_gt: np.ndarray | None, humanoid, take_dir: Path | None,
          fps: float, resets: int | None) -> dict[str, float]:
    out = {"E_pose": M.pose_error(qpos, qpos_gt), "E_vel": M.velocity_error(qpos, qpos_gt, fps),
           "A_accl": M.mean_acceleration(qpos, fps), "N_reset": float("nan") if resets is None else float(resets),
           **M.authors_scores(qpos, qpos_gt, humanoid.model, fps)}
    out["E_key"] = float("nan")
    if kp_gt is not None and take_dir is not None:
        kp = side_keypoints(humanoid, align_root_to(qpos, qpos_gt), take_dir)
        out["E_key"] = M.keypoint_error(kp, kp_gt, HIP, SHOULDER)
    return out


def evaluate_take(model, dataset, take: str, family: str, methods=OFFLINE_METHODS, frames: int | None = None,
                  keep_qpos: bool = False, modes: dict | None = None, pathpose=None, vgail=None) -> TakeResult:
    """Score ``methods`` (names in ``modes``, default :data:`METHODS`) on one take (its first ``frames``);
    ``pathpose``: the :class:`~egopose.models.pathpose.PathPoseBank` PathPose retrieves from (on ``model``'s ψ);
    ``vgail``: VGAIL's :class:`~egopose.infer.estimate.EstimationModel`."""
    from egopose.infer.estimate import simulate_estimate
    from egopose.models.estimator import take_psi
    from egopose.stream.estimator import stream_context

    t = dataset.take(take)
    take_dir = dataset.video_dir(family, take)
    psi = take_psi(dataset, family, take, model.encoder)
    gt = t.qpos
    if frames is not None:
        psi, gt = psi[:frames], gt[:frames]
    kp_gt = read_npy(take_dir / "keypoints.npy")[:len(gt)] if (take_dir / "keypoints.npy").exists() else None
    z_hat, phi = model.regressor.predict(psi)
    start_xy, start_heading = gt[0, :2], float(heading_angle(gt[0, 3:7]))
    res = TakeResult(take, len(gt), {})
    cache = {}
    for name in methods:
        mode = (modes or METHODS)[name]
        if mode == "vgail":
            if vgail is None:
                raise ValueError("VGAIL needs its model (vgail=...)")
            psi_v = psi if vgail.encoder.weights_sha256 == model.encoder.weights_sha256 else \
                take_psi(dataset, family, take, vgail.encoder)[:len(gt)]
            z_v, phi_v = vgail.regressor.predict(psi_v)
            est = simulate_estimate(vgail, z_v, phi_v, "value", start_xy=start_xy, start_heading=start_heading)
            q, resets = est.qpos, est.num_resets
            res.resets[name] = list(est.resets)
        elif mode is None or mode == "pathpose":
            from egopose.models.regressor import integrate_states

            if mode == "pathpose" and pathpose is None:
                raise ValueError("PathPose needs its bank (pathpose=...)")
            z = z_hat if mode is None else pathpose.predict(psi)[0]
            q = integrate_states(z, model.layout, dataset.fps, start_xy=start_xy, start_heading=start_heading)
            resets = None
        else:
            if mode not in cache:
                z_m, phi_m = (z_hat, phi) if len(mode) < 3 else stream_context(model.regressor, psi, mode[2])
                cache[mode] = simulate_estimate(model, z_m, phi_m, mode[0], start_xy=start_xy,
                                                start_heading=start_heading, action_scale=mode[1])
            est = cache[mode]
            q, resets = est.qpos, est.num_resets
            res.resets[name] = list(est.resets)
        res.metrics[name] = score(q, gt, kp_gt, model.humanoid, take_dir, dataset.fps, resets)
        res.per_joint[name] = np.abs(M.pose_angles(q) - M.pose_angles(gt)).mean(0)
        if keep_qpos:
            res.qpos[name] = q
    return res


def combine(results: list[TakeResult]) -> dict[str, dict[str, float]]:
    """Frame-weighted means over takes (N_reset: the total; the authors' † metrics: plain means over takes)."""
    w = np.array([r.frames for r in results], float)
    out = {}
    for name in results[0].metrics:
        row = {}
        for k in METRICS:
            v = np.array([r.metrics[name][k] for r in results])
            if k == "N_reset":
                row[k] = float(np.nansum(v)) if not np.isnan(v).all() else float("nan")
            elif k in TAKE_MEAN:
                row[k] = float(np.mean(v))
            else:
                row[k] = float(np.sum(v * w) / w.sum())
        out[name] = row
    return out


def run_protocol(model, dataset, protocol: str, methods=OFFLINE_METHODS, frames: int | None = None,
                 takes: list[str] | None = None, progress: bool = False,
                 modes: dict | None = None, pathpose=None, vgail=None) -> tuple[dict, list[TakeResult]]:
    es = eval_set(dataset, protocol, model.meta.get("held_out_subject"))
    names = list(takes or es.takes)
    results = []
    from tqdm import tqdm

    for n in tqdm(names, desc=protocol, unit="take", disable=not progress):
        results.append(evaluate_take(model, dataset, n, es.family, methods, frames, modes=modes, pathpose=pathpose,
                                     vgail=vgail))
    return combine(results), results


def _fmt(v: float, k: str) -> str:
    if np.isnan(v):
        return "–"
    return f"{v:.0f}" if k == "N_reset" else f"{v:.3f}"


AUTHORS_NOTE = ("† as the authors' released evaluation computes it: velocities of the full qpos (root included, "
                "58 dimensions), 10 frames skipped at each end, the mean over takes.")


def table_markdown(table: dict[str, dict[str, float]], title: str, metrics: Sequence[str] = METRICS,
                   note: str | None = AUTHORS_NOTE) -> str:
    """One markdown table: a row per method, a column per metric (``–`` for NaN), then ``note``."""
    lines = [f"**{title}**", "", "| method | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
    for name, row in table.items():
        lines.append(f"| {name} | " + " | ".join(_fmt(row[k], k) for k in metrics) + " |")
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"


ESTIMATION_UNITS = ("E_pose, E_vel in radians (per s); A_accl radians / s²; E_key unitless (side-view keypoints, hip "
                    "at the origin, shoulder–hip height 0.5); N_reset: fail-safe resets over all test frames.")


def write_tables(out_dir: str | Path, tables: dict[str, dict], per_take: dict[str, list[TakeResult]], info: dict,
                 stem: str = "estimation", metrics: Sequence[str] = METRICS, heading: str = "Ego-pose estimation results",
                 units: str = ESTIMATION_UNITS, per: str = "take", note: str | None = AUTHORS_NOTE) -> list[Path]:
    """``<stem>.md`` / ``<stem>.csv`` (one row per protocol and method) and ``<stem>_per_<per>.csv`` (one row per
    :class:`TakeResult` — a take, or a forecasting window — and method). Estimation: the defaults."""
    from egopose.io import atomic_path, write_text

    out_dir = Path(out_dir)
    md = [f"# {heading}", "", units, ""]
    for k, v in info.items():
        md.append(f"- {k}: {v}")
    md.append("")
    for proto, table in tables.items():
        frames = sum(r.frames for r in per_take[proto])
        md.append(table_markdown(table, f"{proto} ({len(per_take[proto])} {per}s, {frames} frames)", metrics, note))
    write_text(out_dir / f"{stem}.md", "\n".join(md))
    paths = [out_dir / f"{stem}.md"]
    with atomic_path(out_dir / f"{stem}.csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["protocol", "method", *metrics])
            for proto, table in tables.items():
                for name, row in table.items():
                    w.writerow([proto, name, *[f"{row[k]:.6g}" for k in metrics]])
    paths.append(out_dir / f"{stem}.csv")
    with atomic_path(out_dir / f"{stem}_per_{per}.csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["protocol", per, "frames", "method", *metrics])
            for proto, results in per_take.items():
                for r in results:
                    for name, row in r.metrics.items():
                        w.writerow([proto, r.take, r.frames, name, *[f"{row[k]:.6g}" for k in metrics]])
    paths.append(out_dir / f"{stem}_per_{per}.csv")
    return paths


def plot_per_joint(out_png: str | Path, per_take: list[TakeResult], humanoid, title: str,
                   methods=("Ours", "PoseReg")) -> Path:
    """Bar chart of the mean absolute angle error per joint (root roll/pitch, then each body's hinges)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from egopose.io import atomic_path

    # one bar per body: the mean over its hinges (the root: roll and pitch)
    bodies = ["root", "root"] + [h.body for h in humanoid.hinges]  # the order of pose_angles
    groups = list(dict.fromkeys(bodies))
    idx = {g: [i for i, b in enumerate(bodies) if b == g] for g in groups}
    w = np.array([r.frames for r in per_take], float)
    fig, ax = plt.subplots(figsize=(12, 3.8))
    width = 0.8 / len(methods)
    for j, m in enumerate(methods):
        if m not in per_take[0].per_joint:
            continue
        err = sum(r.per_joint[m] * wi for r, wi in zip(per_take, w)) / w.sum()
        vals = [np.rad2deg(err[idx[g]].mean()) for g in groups]
        ax.bar(np.arange(len(groups)) + j * width, vals, width, label=m)
    ax.set_xticks(np.arange(len(groups)) + 0.4 - width / 2)
    ax.set_xticklabels(groups, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("mean |angle error| (degrees)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(out_png)
