"""The flow encoder: a ResNet-18-style CNN from a flow field to ψ_t ∈ R^128 (paper Sec. 3.1, 4.4).

Architecture: ResNet-18's — 7×7/2 stem, 3×3/2 max-pool, four stages of two BasicBlocks with widths
``w·(1, 2, 4, 8)`` (ResNet-18: w = 64), global average pool, linear to 128 — with 2 input channels
(normalised u, v flow) and a width multiplier so it runs on a CPU. Default ``width=16``: with DIS-medium
flow the per-frame streaming path stays under half the 10 ms budget (sizes and times per width:
docs/video.md, "CNN features ψ").

Training from scratch, as a supervised pretext task. The paper starts from ImageNet weights, which
cannot be fetched here. Instead :func:`train_encoder` trains the CNN with a linear head to regress,
from the flow of frame t, the wearer's motion that flow determines (:func:`motion_targets`): the head
camera's angular and linear velocity in head axes and the root's velocity and yaw rate in the heading
frame. That is the information ψ must carry for the policy; :mod:`egopose.models.end_to_end` then
trains the encoder with the state regressor F, from these weights or from scratch. A check run's held-out R² per target is in docs/video.md.

Checkpoints (:func:`save_encoder`, :func:`load_encoder`): ``encoder.safetensors`` (encoder and head
tensors) and ``encoder.json`` (configs, target statistics, metrics, the weights' sha256), each
written atomically.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import mujoco
import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn
from tqdm import tqdm

from egopose.errors import InputError
from egopose.features.flow import FlowConfig, file_sha256
from egopose.geometry import heading_angle, quat_conj, quat_mul, quat_rotate
from egopose.io import atomic_path, build_with_weights, read_json, read_tensors, reading, write_json

FORMAT = "egopose-flow-encoder"
VERSION = 1
WEIGHTS_FILE = "encoder.safetensors"
CONFIG_FILE = "encoder.json"
#: What :func:`motion_targets` returns, column by column (rad/s, m/s).
TARGET_NAMES = ("head_angvel_x", "head_angvel_y", "head_angvel_z",
                "cam_linvel_x", "cam_linvel_y", "cam_linvel_z",
                "root_linvel_fwd", "root_linvel_left", "root_linvel_up", "root_yaw_rate")


@dataclass(frozen=True)
class EncoderConfig:
    """Shape of the flow encoder. ``width=64`` is ResNet-18's."""

    in_channels: int = 2
    width: int = 16
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    feature_dim: int = 128

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "EncoderConfig":
        return cls(**{**d, "blocks": tuple(d["blocks"])})


@dataclass(frozen=True)
class EncoderTrainConfig:
    """Pretext training. One epoch draws ``samples_per_epoch`` frames (t >= 1) at random."""

    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    samples_per_epoch: int = 4096
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


# ---- network ---------------------------------------------------------------------------------------
class BasicBlock(nn.Module):
    """Two 3×3 conv-BN layers and a residual (1×1 conv-BN projection when the shape changes)."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + (x if self.down is None else self.down(x)))


class FlowEncoder(nn.Module):
    """ResNet-18-style encoder. Input (N, C=2, H, W) float32 normalised flow -> ψ (N, feature_dim)."""

    def __init__(self, cfg: EncoderConfig = EncoderConfig()):
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.stem = nn.Sequential(nn.Conv2d(cfg.in_channels, w, 7, 2, 3, bias=False), nn.BatchNorm2d(w),
                                  nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        stages, cin = [], w
        for i, n in enumerate(cfg.blocks):
            cout = w * 2 ** i
            stages.append(nn.Sequential(*[BasicBlock(cin if k == 0 else cout, cout, 2 if (k == 0 and i > 0) else 1)
                                          for k in range(n)]))
            cin = cout
        self.stages = nn.Sequential(*stages)
        self.fc = nn.Linear(cin, cfg.feature_dim)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        for m in self.modules():  # zero-init the last BN of each residual branch: blocks start as identity
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stages(self.stem(x))
        return self.fc(x.mean(dim=(2, 3)))


def flow_to_tensor(flow: np.ndarray) -> torch.Tensor:
    """Normalised flow (N, H, W, 2) (any float dtype, memmaps too) -> (N, 2, H, W) float32 tensor."""
    return torch.from_numpy(np.ascontiguousarray(np.asarray(flow, np.float32).transpose(0, 3, 1, 2)))


# ---- pretext targets ---------------------------------------------------------------------------------
def motion_targets(humanoid, qpos: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """The wearer's motion between frames t-1 and t, which the flow of frame t determines.

    Columns (:data:`TARGET_NAMES`): head angular velocity in head axes at t-1 (rad/s); the egocentric
    camera's linear velocity in head axes at t-1 (m/s); the root's linear velocity in the heading frame
    at t-1 (forward, left, up; m/s); the heading's yaw rate (rad/s). Backward differences, so row t
    matches ``flow[t]``; row 0 repeats row 1.

    Args:
        humanoid: :class:`egopose.humanoid.model.Humanoid`.
        qpos: (T, nq), T >= 2.
    Returns:
        (T, 10) float32.
    """
    qpos = np.asarray(qpos, np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != humanoid.nq or len(qpos) < 2:
        raise InputError(None, f"qpos must be (T >= 2, {humanoid.nq}), got {qpos.shape}")
    m, d = humanoid.model, humanoid.make_data()
    head = humanoid.body_id(humanoid.body_by_role["head"])
    cam = humanoid.head_camera
    quat = np.empty((len(qpos), 4))
    cam_pos = np.empty((len(qpos), 3))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)  # camera poses are not part of mj_kinematics
        quat[t] = d.xquat[head]
        cam_pos[t] = d.cam_xpos[cam]
    prev_inv = quat_conj(quat[:-1])
    dq = quat_mul(prev_inv, quat[1:])
    dq = np.where(dq[:, :1] < 0, -dq, dq)
    sin = np.linalg.norm(dq[:, 1:], axis=1, keepdims=True)
    angle = 2.0 * np.arctan2(sin, dq[:, :1])
    angvel = np.where(sin > 1e-12, dq[:, 1:] / np.maximum(sin, 1e-12) * angle, 2.0 * dq[:, 1:]) * fps
    cam_vel = quat_rotate(prev_inv, np.diff(cam_pos, axis=0) * fps)
    yaw = heading_angle(qpos[:, 3:7])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    dp = np.diff(qpos[:, :3], axis=0) * fps
    root_vel = np.stack([c * dp[:, 0] + s * dp[:, 1], -s * dp[:, 0] + c * dp[:, 1], dp[:, 2]], axis=1)
    yaw_rate = (np.diff(yaw) + np.pi) % (2 * np.pi) - np.pi
    out = np.concatenate([angvel, cam_vel, root_vel, yaw_rate[:, None] * fps], axis=1)
    return np.concatenate([out[:1], out], axis=0).astype(np.float32)


# ---- training ----------------------------------------------------------------------------------------
@dataclass
class TrainedEncoder:
    """An encoder with its pretext head and everything :func:`save_encoder` records."""

    encoder: FlowEncoder
    head: nn.Linear
    flow: FlowConfig
    train: EncoderTrainConfig | None = None
    target_mean: np.ndarray = field(default_factory=lambda: np.zeros(len(TARGET_NAMES), np.float32))
    target_std: np.ndarray = field(default_factory=lambda: np.ones(len(TARGET_NAMES), np.float32))
    history: list[dict] = field(default_factory=list)
    weights_sha256: str | None = None  # set by save/load

    @property
    def config(self) -> EncoderConfig:
        return self.encoder.cfg

    def predict(self, flow: torch.Tensor) -> torch.Tensor:
        """(N, 2, H, W) -> targets in their units (N, 10)."""
        mean, std = torch.from_numpy(self.target_mean), torch.from_numpy(self.target_std)
        return self.head(self.encoder(flow)) * std + mean

    def motion_from_features(self, psi: np.ndarray) -> np.ndarray:
        """The pretext head on cached ψ: the wearer's motion (:data:`TARGET_NAMES`) in its units. (T, 128) -> (T, 10)

        A ten-number summary of what the flow says about the head and root; a regressor fed these instead
        of ψ has far fewer inputs to fit a pool's people by (docs/dataset.md, "Eighth session")."""
        mean, std = torch.from_numpy(self.target_mean), torch.from_numpy(self.target_std)
        with torch.no_grad():
            return (self.head(torch.as_tensor(np.asarray(psi), dtype=torch.float32)) * std + mean).numpy()


Clip = tuple[np.ndarray, np.ndarray]  # normalised flow (T, H, W, 2), targets (T, D)


def _batches(clips: Sequence[Clip], index: np.ndarray, batch: int):
    for i in range(0, len(index), batch):
        sel = index[i:i + batch]
        x = flow_to_tensor(np.stack([clips[c][0][t] for c, t in sel]))
        y = torch.from_numpy(np.stack([clips[c][1][t] for c, t in sel]).astype(np.float32))
        yield x, y


def _frame_index(clips: Sequence[Clip]) -> np.ndarray:
    for k, (f, y) in enumerate(clips):
        if len(f) != len(y) or len(f) < 2:
            raise InputError(None, f"clip {k}: {len(f)} flow frames but {len(y)} targets (need equal, >= 2)")
    return np.array([(c, t) for c, (f, _) in enumerate(clips) for t in range(1, len(f))], np.int64)


def evaluate(trained: TrainedEncoder, clips: Sequence[Clip], batch: int = 64) -> dict:
    """Standardised MSE and per-target R² of the pretext head on ``clips`` (frames t >= 1)."""
    index = _frame_index(clips)
    preds, ys = [], []
    trained.encoder.eval()
    with torch.no_grad():
        for x, y in _batches(clips, index, batch):
            preds.append(trained.predict(x).numpy())
            ys.append(y.numpy())
    p, y = np.concatenate(preds), np.concatenate(ys)
    mse = float((((p - y) / trained.target_std) ** 2).mean())
    r2 = 1.0 - ((p - y) ** 2).sum(0) / np.maximum(((y - y.mean(0)) ** 2).sum(0), 1e-12)
    return {"mse": mse, "r2": {n: float(v) for n, v in zip(TARGET_NAMES, r2)}}


def train_encoder(clips: Sequence[Clip], flow_cfg: FlowConfig, enc_cfg: EncoderConfig = EncoderConfig(),
                  cfg: EncoderTrainConfig = EncoderTrainConfig(), val_clips: Sequence[Clip] = (),
                  callback: Callable[[dict], None] | None = None, progress: bool = False) -> TrainedEncoder:
    """Train a fresh encoder and linear head on the pretext task (standardised MSE, Adam), seeded.

    Args:
        clips: per take, normalised flow (T, H, W, 2) (arrays or float16 memmaps of the flow cache,
            computed with ``flow_cfg``) and :func:`motion_targets` (T, 10).
        val_clips: the same, held out; evaluated after every epoch.
        callback: gets ``{"epoch", "loss", "val_mse"?}`` after each epoch.
    Returns:
        the trained encoder (eval mode) with its head, target statistics and history.
    """
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        return _train(clips, flow_cfg, enc_cfg, cfg, val_clips, callback, progress)
    finally:
        torch.use_deterministic_algorithms(was_deterministic)


def _train(clips, flow_cfg, enc_cfg, cfg, val_clips, callback, progress) -> TrainedEncoder:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    index = _frame_index(clips)
    ys = np.concatenate([clips[c][1][1:] for c in range(len(clips))]).astype(np.float64)
    trained = TrainedEncoder(FlowEncoder(enc_cfg), nn.Linear(enc_cfg.feature_dim, ys.shape[1]), flow_cfg, cfg,
                             ys.mean(0).astype(np.float32), np.maximum(ys.std(0), 1e-3).astype(np.float32))
    mean, std = torch.from_numpy(trained.target_mean), torch.from_numpy(trained.target_std)
    params = list(trained.encoder.parameters()) + list(trained.head.parameters())
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * math.ceil(min(cfg.samples_per_epoch, len(index)) / cfg.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=max(steps, 1), pct_start=0.1)
    bar = tqdm(total=steps, desc="train encoder", unit="step", disable=not progress)
    for epoch in range(cfg.epochs):
        trained.encoder.train()
        pick = index[rng.permutation(len(index))[:cfg.samples_per_epoch]]
        total, n = 0.0, 0
        for x, y in _batches(clips, pick, cfg.batch_size):
            if len(x) < 2:
                continue  # batch norm needs two samples
            loss = ((trained.head(trained.encoder(x)) - (y - mean) / std) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            value = float(loss.detach())
            total, n = total + value * len(x), n + len(x)
            bar.update(1)
            bar.set_postfix(loss=f"{value:.3f}")
        rec = {"epoch": epoch + 1, "loss": total / max(n, 1)}
        if val_clips:
            rec["val_mse"] = evaluate(trained, val_clips)["mse"]
        trained.history.append(rec)
        if callback is not None:
            callback(rec)
    bar.close()
    trained.encoder.eval()
    return trained


# ---- checkpoints -------------------------------------------------------------------------------------
def save_encoder(directory: str | Path, trained: TrainedEncoder, extra: dict | None = None) -> Path:
    """Write ``encoder.safetensors`` then ``encoder.json`` into ``directory`` (each atomically)."""
    directory = Path(directory)
    tensors = {f"encoder.{k}": v.detach().contiguous() for k, v in trained.encoder.state_dict().items()}
    tensors |= {f"head.{k}": v.detach().contiguous() for k, v in trained.head.state_dict().items()}
    weights = directory / WEIGHTS_FILE
    with atomic_path(weights) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT})
    trained.weights_sha256 = file_sha256(weights)
    meta = {"format": FORMAT, "version": VERSION, "encoder": trained.config.to_dict(), "flow": trained.flow.to_dict(),
            "train": None if trained.train is None else trained.train.to_dict(),
            "targets": {"names": list(TARGET_NAMES[:len(trained.target_mean)]),
                        "mean": trained.target_mean.tolist(), "std": trained.target_std.tolist()},
            "history": trained.history, "weights_sha256": trained.weights_sha256, **(extra or {})}
    write_json(directory / CONFIG_FILE, meta)
    return directory


def read_encoder_meta(directory: str | Path) -> dict:
    """``encoder.json``, checked against the weights file beside it."""
    directory = Path(directory)
    cfg_path, weights = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    for p in (cfg_path, weights):
        if not p.exists():
            raise InputError(p, "missing: not a flow encoder folder (train one with 'egopose features train-encoder')")
    meta = read_json(cfg_path)
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise InputError(cfg_path, f"not a {FORMAT} v{VERSION} config")
    if meta.get("weights_sha256") != file_sha256(weights):
        raise InputError(weights, "weights do not match encoder.json (sha256 differs); save the encoder again")
    return meta


def load_encoder(directory: str | Path) -> TrainedEncoder:
    """Load what :func:`save_encoder` wrote (validated); the encoder comes back in eval mode."""
    directory = Path(directory)
    meta = read_encoder_meta(directory)
    cfg_path, weights = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    with reading(cfg_path, "wrong encoder, flow, train or target settings"):
        cfg = EncoderConfig.from_dict(meta["encoder"])
        flow = FlowConfig.from_dict(meta["flow"])
        train = EncoderTrainConfig(**meta["train"]) if meta.get("train") else None
        t_mean = np.array(meta["targets"]["mean"], np.float32)
        t_std = np.array(meta["targets"]["std"], np.float32)
        if t_mean.ndim != 1 or t_std.shape != t_mean.shape or not (t_std > 0).all():
            raise ValueError("targets mean and std must be lists of one length, std > 0")
    tensors = read_tensors(weights)
    enc = build_with_weights(lambda: FlowEncoder(cfg), {k[8:]: v for k, v in tensors.items() if k.startswith("encoder.")},
                             weights, cfg_path)
    head = build_with_weights(lambda: nn.Linear(cfg.feature_dim, len(t_mean)),
                              {k[5:]: v for k, v in tensors.items() if k.startswith("head.")}, weights, cfg_path)
    enc.eval()
    return TrainedEncoder(enc, head, flow, train, t_mean, t_std, meta.get("history", []), meta["weights_sha256"])


#: the folder, inside a model folder, that holds the flow encoder its ψ came from
MODEL_ENCODER_SUBDIR = "encoder"


def recorded_encoder(folder: str | Path, recorded: str | None, sha256: str | None,
                     record_file: str | Path | None = None) -> TrainedEncoder | None:
    """The flow encoder a model folder says its ψ came from, or ``None`` when it names none that can be found.

    Looked up in order: ``folder/encoder/``; ``recorded`` (a path; relative to ``folder`` first, then as given).
    ``sha256``: the weights' sha256 the model recorded; an encoder found with other weights is an
    :class:`InputError` naming ``record_file`` (a model must never run on another encoder's ψ). ``None`` tells
    the caller to fall back on the estimation model's encoder, which it then checks against ``sha256``."""
    folder = Path(folder)
    candidates = [folder / MODEL_ENCODER_SUBDIR]
    if recorded:
        p = Path(recorded)
        candidates += [folder / p, p] if not p.is_absolute() else [p]
    found = next((c for c in candidates if (c / WEIGHTS_FILE).is_file() and (c / CONFIG_FILE).is_file()), None)
    if found is None:
        return None
    enc = load_encoder(found)
    if sha256 and enc.weights_sha256 != sha256:
        raise InputError(record_file or folder, f"the model was trained on ψ of encoder {sha256[:12]}, the encoder "
                         f"in {found} is {enc.weights_sha256[:12]}")
    return enc
