"""How much of the wearer's pose the head camera's own motion could tell: a regressor of the true camera path.

    .venv/bin/python scripts/head_motion_oracle.py --data runs/data/paper-scale-v6 --out runs/oracle \
        --test-people ~/.cache/egopose/datasets/cmu-embedded:16 runs/data/paper-scale-v6:131 \
        [--exclude-subjects bandai] [--minutes 10] [--half-window 15] [--steps 4000] \
        [--input path|rotation|velocities|encoder [--encoder DIR]]

F sees the camera's motion only through optical flow of a rendered scene. This script gives a regressor the
*exact* egocentric camera path instead (from the mocap, by forward kinematics): for every frame t, the camera's
positions at t + k (k = −W … W, every second frame) relative to its position at t, in the camera's heading
frame at t, its up and forward axes at those frames in the same frame, and its height above the floor. An MLP
maps that to the whole state z_t; it is trained on the same pool as ``scripts/regressor_curve.py`` (training
takes of every person but the validation and test people, seeded order, the first ``--minutes``), picked by
its validation loss on the validation people, and scored with F's table (:mod:`egopose.eval.regressor`).
If this oracle cannot beat the constant pose on a new person's legs, no better flow encoder will: the
information is not in the head's motion. If it can, the gap between it and F is the visual pipeline's.

``--input`` narrows what the regressor reads: ``rotation`` (the camera's axes only), ``velocities`` (the
ten pretext targets of the flow encoder, true, windowed the same way), ``encoder`` (the same ten as an
encoder's pretext head predicts them from the rendered flow: no longer an oracle, a two-stage F).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def camera_path(humanoid, qpos: np.ndarray, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """World position (T, 3) and orientation (T, 3, 3) of one of the model's cameras for each pose."""
    import mujoco

    m = humanoid.model
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    d = humanoid.make_data()
    pos, mat = np.empty((len(qpos), 3)), np.empty((len(qpos), 3, 3))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        pos[t], mat[t] = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
    return pos, mat


def window_index(T: int, half_window: int) -> np.ndarray:
    """Frame t + k for k = −W … W, every second frame, clamped at the ends. -> (T, K) int"""
    return np.clip(np.arange(T)[:, None] + np.arange(-half_window, half_window + 1, 2)[None], 0, T - 1)


def path_features(pos: np.ndarray, mat: np.ndarray, half_window: int, rotation_only: bool = False) -> np.ndarray:
    """Per-frame windows of the camera path in the camera's heading frame. (T, 3), (T, 3, 3) -> (T, F)

    ``rotation_only``: the camera's axes only (no positions, no height): what a flow encoder that sees the
    head's rotation but not its translation could pass on.

    MuJoCo cameras look along their −z axis with +y up; the heading is the horizontal part of the view axis."""
    T = len(pos)
    fwd = -mat[:, :, 2]
    yaw = np.arctan2(fwd[:, 1], fwd[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    # world -> heading frame at t: rotate by −yaw about z
    R = np.zeros((T, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, s, -s, c, 1.0
    idx = window_index(T, half_window)                                       # (T, K)
    rel = np.einsum("tij,tkj->tki", R, pos[idx] - pos[:, None])             # (T, K, 3)
    up = np.einsum("tij,tkj->tki", R, mat[idx][:, :, :, 1])
    fw = np.einsum("tij,tkj->tki", R, fwd[idx])
    if rotation_only:
        return np.concatenate([up.reshape(T, -1), fw.reshape(T, -1)], 1)
    return np.concatenate([rel.reshape(T, -1), up.reshape(T, -1), fw.reshape(T, -1), pos[:, 2:3]], 1)


def window_stack(x: np.ndarray, half_window: int) -> np.ndarray:
    """Frames t + k (:func:`window_index`) side by side. (T, D) -> (T, D·K)"""
    return x[window_index(len(x), half_window)].reshape(len(x), -1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--test-people", nargs="+", metavar="DATASET:SUBJECT", required=True)
    ap.add_argument("--val-subjects", nargs="+", default=["7", "8"])
    ap.add_argument("--exclude-subjects", nargs="+", default=[])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--half-window", type=int, default=15, help="frames each side of t (default 15: 0.5 s at 30 fps)")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--input", choices=["path", "rotation", "velocities", "encoder"], default="path",
                    help="path: the camera's positions and axes; rotation: its axes only; velocities: the flow "
                         "encoder's ten pretext targets, true (egopose.features.cnn.motion_targets); encoder: the "
                         "same ten as --encoder's pretext head predicts them from the rendered video's flow")
    ap.add_argument("--encoder", help="with --input encoder: the flow encoder folder")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import torch

    from egopose.data.dataset import Dataset
    from egopose.data.protocols import prefix_within, shuffled_takes
    from egopose.eval.regressor import score_regressor, score_table
    from egopose.humanoid.model import Humanoid
    from egopose.io import write_text
    from egopose.models.regressor import state_std_floor
    from egopose.sim.features import state_vector
    from egopose.features.cnn import motion_targets
    from egopose.video.camera import EGO_CAMERA

    torch.manual_seed(args.seed)
    h = Humanoid.load()
    ds = Dataset(args.data)
    tests = [(Dataset(d), s) for d, s in (x.rsplit(":", 1) for x in args.test_people)]
    held = {s for _, s in tests}  # by subject id in every dataset: the embedded 16 is the BVH 16 too
    left_out = held | set(args.val_subjects) | set(args.exclude_subjects)
    originals = ds.originals()
    train = prefix_within(ds, shuffled_takes(ds, "train", left_out, np.random.default_rng(args.seed)),
                          int(args.minutes * 60 * ds.fps))
    val = [n for n in originals if ds.entry(n)["subject"] in set(args.val_subjects)]

    enc = None
    if args.input == "encoder":
        from egopose.features.cache import features_for_take
        from egopose.features.cnn import load_encoder
        enc = load_encoder(args.encoder)

    def inputs(d, n, t) -> np.ndarray:
        if args.input in ("path", "rotation"):
            return path_features(*camera_path(h, t.qpos, EGO_CAMERA), args.half_window, args.input == "rotation")
        if args.input == "velocities":
            return window_stack(motion_targets(h, t.qpos, d.fps), args.half_window)
        return window_stack(enc.motion_from_features(features_for_take(d.scene_dirs("lab", n, 1)[0], enc)),
                            args.half_window)

    def seq(d, n):
        t = d.take(n)
        return inputs(d, n, t), state_vector(t.qpos, t.qvel)

    t0 = time.time()
    tr = [seq(ds, n) for n in train]
    va = [seq(ds, n) for n in val]
    test_sets = {f"{d.path.name}:{s}": [seq(d, n) for n in d.originals(s)] for d, s in tests}
    t_feat = time.time() - t0
    X, Z = np.concatenate([x for x, _ in tr]), np.concatenate([z for _, z in tr])
    xm, xs = X.mean(0), X.std(0) + 1e-6
    zm, zs = Z.mean(0), np.maximum(Z.std(0), state_std_floor(Z, 0.5))  # near-still dims do not rule the loss
    norm = lambda x: torch.as_tensor((x - xm) / xs, dtype=torch.float32)
    Xt, Zt = norm(X), torch.as_tensor((Z - zm) / zs, dtype=torch.float32)
    Xv = norm(np.concatenate([x for x, _ in va]))
    Zv = torch.as_tensor((np.concatenate([z for _, z in va]) - zm) / zs, dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(X.shape[1], 256), torch.nn.ReLU(), torch.nn.Dropout(0.1),
                              torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Dropout(0.1),
                              torch.nn.Linear(256, Z.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-5)
    best, best_state, best_step = np.inf, None, 0
    t0 = time.time()
    for step in range(1, args.steps + 1):
        net.train()
        i = torch.randint(len(Xt), (512,))
        loss = ((net(Xt[i]) - Zt[i]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 250 == 0:
            net.eval()
            with torch.no_grad():
                v = float(((net(Xv) - Zv) ** 2).mean())
            print(f"step {step}: loss {loss.item():.3f}, validation {v:.3f}", flush=True)
            if v < best:
                best, best_step = v, step
                best_state = {k: x.clone() for k, x in net.state_dict().items()}
    net.load_state_dict(best_state)
    net.eval()
    t_train = time.time() - t0

    def run(x):
        with torch.no_grad():
            return net(norm(x)).numpy() * zs + zm

    rows = {f"head-motion oracle ({len(train)} takes, {len(X)} frames) → {k}": score_regressor(
        [run(x) for x, _ in items], [z for _, z in items], zm, h, ds.fps) for k, items in test_sets.items()}
    head = (f"Head-motion oracle (`scripts/head_motion_oracle.py`): input {args.input}"
            + (f" ({args.encoder})" if enc else "") + f", ±{args.half_window} frames, → z_t by an MLP; training people = {ds.path.name} minus "
            f"{', '.join(sorted(left_out))} ({args.minutes:g} min of the seeded order); best validation at step "
            f"{best_step} of {args.steps}; features {t_feat:.0f} s, training {t_train:.0f} s.")
    table = score_table(rows)
    print(head + "\n\n" + table)
    write_text(Path(args.out) / "oracle.md", head + "\n\n" + table + "\n")


if __name__ == "__main__":
    main()
