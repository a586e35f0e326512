"""The kinematic forecasting baselines of the paper's Table 1 and 3: ERD and acLSTM (Sec. 4.2).

Both forecast 90 frames of pose from the same inputs as the forecasting policy (the contract of
:mod:`egopose.infer.forecast`): the ψ features of the 30 past frames and the start state (qpos0, qvel0).

**Pose representation** (:func:`encode_poses` / :func:`decode_poses`), per frame t, ``8 + H`` numbers:
root height, the root orientation with its heading removed (w-first quaternion), the H hinge angles, and
the root's motion since frame t − 1 in the heading frame of t − 1: horizontal displacement (2, metres) and
heading change (1, radians, wrapped to (−π, π]). Everything but the root's world position and heading is
therefore local; a forecast is integrated back to world ``qpos`` from ``qpos0`` exactly (the round trip of a
ground-truth clip is exact up to floating point, tests/test_forecast_baselines.py). The start frame's motion
comes from ``qvel0`` (heading-frame root velocity and yaw rate over 1/30 s).

**Network** (:class:`BaselineNet`): a forward LSTM over the standardised ψ context; its last state, with the
standardised start state z_0 (:func:`~egopose.sim.features.state_vector`, velocities included), sets the
initial hidden and cell state of the pose LSTM through a linear layer and tanh. Each step reads pose x_t
and outputs x_{t+1} = x_t + decoder(h_t) (standardised units).

* **ERD** (Fragkiadaki et al. 2015): encoder MLP -> LSTM -> decoder MLP, trained teacher-forced (every input
  is the ground truth) with Gaussian noise on the inputs to reduce drift.
* **acLSTM** (Li et al. 2018): a 2-layer LSTM with linear in/out, trained auto-conditioned: the inputs
  alternate ``gt_frames`` ground-truth frames and ``self_frames`` frames of its own output (5 / 5).

Training regularisers for the small data: noise on ψ, dropout on its summary, validation-based checkpoint
selection. At test time the start state comes from the estimator, whose states differ from the ground truth
(the humanoid is lifted out of the floor, its velocities are damped); the training windows therefore start
in the estimator's state at frame s − 1 for a share ``estimate_start`` of them (and every validation window),
computed on the same 30 context frames as at test time (:attr:`Sequence_.start_qpos`), the others in the
ground truth. At test time both run on their own outputs for the whole horizon. Model folder: ``baseline.json`` (format,
configs, training history, data record) and ``baseline.safetensors`` (weights and the standardisers).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn

from egopose.errors import InputError
from egopose.geometry import heading_angle, quat_from_axis_angle, quat_mul, quat_normalize
from egopose.io import atomic_dir, build_with_weights, read_json, read_tensors, reading, write_json
from egopose.sim.features import de_heading, root_velocities, state_vector

METHODS = ("erd", "aclstm")
#: the paper's window (the values of :mod:`egopose.infer.forecast`, a higher layer; a test checks they agree)
CONTEXT_FRAMES, HORIZON_FRAMES = 30, 90
WEIGHTS_FILE = "baseline.safetensors"
CONFIG_FILE = "baseline.json"
FORMAT = "egopose-forecast-baseline-1"


# ---- pose representation -----------------------------------------------------------------------------------
def pose_dim(num_hinges: int) -> int:
    """Size of one frame of the representation: height, de-headed quaternion, hinges, Δxy, Δheading."""
    return 8 + num_hinges


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _rot2(v: np.ndarray, ang: np.ndarray) -> np.ndarray:
    """Rotate 2D vectors v (..., 2) by angles (...,) about z."""
    c, s = np.cos(ang), np.sin(ang)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def encode_poses(qpos: np.ndarray, qvel0: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """World poses -> the local representation (module docstring). Frame 0's motion comes from ``qvel0``
    (its root velocity); frame t > 0's from qpos[t − 1]. qpos (T, nq), qvel0 (nv,) -> (T, 8 + H)"""
    qpos = np.asarray(qpos, float)
    heading = heading_angle(qpos[:, 3:7])
    lin, ang = root_velocities(qpos[0], np.asarray(qvel0, float))
    dxy = np.empty((len(qpos), 2))
    dh = np.empty(len(qpos))
    dxy[0], dh[0] = lin[:2] / fps, ang[2] / fps
    dxy[1:] = _rot2(np.diff(qpos[:, :2], axis=0), -heading[:-1])
    dh[1:] = _wrap(np.diff(heading))
    return np.concatenate([qpos[:, 2:3], de_heading(qpos[:, 3:7]), qpos[:, 7:], dxy, dh[:, None]], 1)


def decode_poses(x: np.ndarray, qpos_prev: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_poses`: frames x (T, 8 + H) that follow the world pose ``qpos_prev`` (nq,)
    integrated to world poses (T, nq) (root xy and heading accumulated, the quaternion normalised)."""
    x = np.asarray(x, float)
    T, H = len(x), x.shape[1] - 8
    h_prev = float(heading_angle(np.asarray(qpos_prev, float)[3:7]))
    heads = h_prev + np.cumsum(x[:, -1])
    prev_heads = np.concatenate([[h_prev], heads[:-1]])
    xy = np.asarray(qpos_prev, float)[:2] + np.cumsum(_rot2(x[:, -3:-1], prev_heads), 0)
    hq = quat_from_axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (T, 3)), heads)
    out = np.empty((T, 7 + H))
    out[:, :2], out[:, 2] = xy, x[:, 0]
    out[:, 3:7] = quat_normalize(quat_mul(hq, quat_normalize(x[:, 1:5])))
    out[:, 7:] = x[:, 5:5 + H]
    return out


# ---- network -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaselineNetConfig:
    method: str = "erd"
    psi_dim: int = 128
    pose_dim: int = 60             # 8 + H
    state_dim: int = 115           # 11 + 2H
    context_dim: int = 128         # the forward LSTM over ψ
    hidden: int = 128              # the pose LSTM
    lstm_layers: int = 1
    encoder: tuple[int, ...] = (128,)   # ERD's encoder MLP (empty: one linear layer)
    decoder: tuple[int, ...] = (128,)   # ERD's decoder MLP (empty: one linear layer)
    dropout: float = 0.2           # on the ψ summary, while training

    @classmethod
    def for_method(cls, method: str, **kw) -> "BaselineNetConfig":
        """ERD: encoder/decoder MLPs (128) around a 1-layer LSTM; acLSTM: a 2-layer LSTM, linear in and out."""
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, not {method!r}")
        if method == "aclstm":
            kw = {"lstm_layers": 2, "encoder": (), "decoder": (), **kw}
        return cls(method=method, **kw)


def _mlp(n_in: int, hidden: Sequence[int], n_out: int) -> nn.Sequential:
    layers, d = [], n_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, n_out))
    return nn.Sequential(*layers)


class BaselineNet(nn.Module):
    """ψ context + start state -> initial LSTM state; then one pose step at a time (module docstring)."""

    def __init__(self, cfg: BaselineNetConfig):
        super().__init__()
        self.cfg = cfg
        self.context = nn.LSTM(cfg.psi_dim, cfg.context_dim, batch_first=True)
        self.drop = nn.Dropout(cfg.dropout)
        self.init = nn.Linear(cfg.context_dim + cfg.state_dim, 2 * cfg.lstm_layers * cfg.hidden)
        d_in = cfg.encoder[-1] if cfg.encoder else cfg.hidden
        self.encoder = _mlp(cfg.pose_dim, cfg.encoder[:-1], d_in) if cfg.encoder else nn.Linear(cfg.pose_dim, d_in)
        self.lstm = nn.LSTM(d_in, cfg.hidden, cfg.lstm_layers, batch_first=True)
        self.decoder = _mlp(cfg.hidden, cfg.decoder, cfg.pose_dim)

    def start(self, psi: torch.Tensor, z0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(h0, c0), each (layers, B, hidden), from ψ (B, f, psi_dim) and z0 (B, state_dim)."""
        ctx = self.drop(self.context(psi)[0][:, -1])
        hc = torch.tanh(self.init(torch.cat([ctx, z0], -1)))
        L, B, Hd = self.cfg.lstm_layers, len(z0), self.cfg.hidden
        hc = hc.view(B, 2, L, Hd).permute(1, 2, 0, 3).contiguous()
        return hc[0], hc[1]

    def step(self, x: torch.Tensor, state) -> tuple[torch.Tensor, tuple]:
        """Next poses from poses x (B, K, pose_dim) fed in order: (B, K, pose_dim), new state."""
        h, state = self.lstm(self.encoder(x), state)
        return x + self.decoder(h), state

    def rollout(self, x0: torch.Tensor, state, horizon: int) -> torch.Tensor:
        """Free-running forecast from x0 (B, pose_dim): (B, horizon, pose_dim)."""
        out, x = [], x0[:, None]
        for _ in range(horizon):
            x, state = self.step(x, state)
            out.append(x)
        return torch.cat(out, 1)


@dataclass
class Scaler:
    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> "Scaler":
        return cls(x.mean(0), np.maximum(x.std(0), 1e-3))

    def encode(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std

    def decode(self, x: np.ndarray) -> np.ndarray:
        return x * self.std + self.mean


SCALERS = ("psi", "pose", "state")


class BaselineForecaster:
    """A trained ERD or acLSTM (``name``: the method). :mod:`egopose.infer.forecasters` wraps it as a
    :class:`~egopose.infer.forecast.PoseForecaster`."""

    def __init__(self, net: BaselineNet, scalers: dict[str, Scaler], fps: float = 30.0, meta: dict | None = None,
                 path: Path | None = None):
        self.net, self.scalers, self.fps = net.eval(), scalers, fps
        self.name = net.cfg.method
        self.meta, self.path = meta or {}, path

    @property
    def num_hinges(self) -> int:
        return self.net.cfg.pose_dim - 8

    def predict(self, psi_context: np.ndarray, qpos0: np.ndarray, qvel0: np.ndarray,
                horizon: int = HORIZON_FRAMES) -> np.ndarray:
        """The ``horizon`` poses after (qpos0 (nq,), qvel0 (nv,)) given ψ of the past frames (f, D), run on
        its own outputs. -> (horizon, nq) world qpos"""
        H = self.num_hinges
        psi_context, qpos0, qvel0 = (np.asarray(a, float) for a in (psi_context, qpos0, qvel0))
        if qpos0.shape != (7 + H,) or qvel0.shape != (6 + H,):
            raise ValueError(f"this {self.name} model forecasts a humanoid with nq = {7 + H}, nv = {6 + H}; got "
                             f"qpos0 {qpos0.shape}, qvel0 {qvel0.shape}")
        if psi_context.ndim != 2 or psi_context.shape[1] != self.net.cfg.psi_dim:
            raise ValueError(f"psi_context must be (frames, {self.net.cfg.psi_dim}), got {psi_context.shape}")
        for k, a in (("psi_context", psi_context), ("qpos0", qpos0), ("qvel0", qvel0)):
            if not np.isfinite(a).all():
                raise ValueError(f"{k} has NaN or infinite values")
        sc = self.scalers
        x0 = sc["pose"].encode(encode_poses(qpos0[None], qvel0, self.fps))
        z0 = sc["state"].encode(state_vector(qpos0, qvel0))
        t = lambda a: torch.as_tensor(np.asarray(a, np.float32))[None]  # noqa: E731
        with torch.no_grad():
            state = self.net.start(t(sc["psi"].encode(psi_context)), t(z0))
            xs = self.net.rollout(t(x0[0]), state, int(horizon))[0].numpy().astype(float)
        return decode_poses(sc["pose"].decode(xs), qpos0)


# ---- training ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaselineTrainConfig:
    method: str = "erd"
    steps: int = 20000             # Adam steps at most (``minutes`` usually ends training first)
    minutes: float = 6.0           # wall-time budget
    batch: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    context: int = CONTEXT_FRAMES
    horizon: int = HORIZON_FRAMES
    input_noise: float = 0.1       # ERD: std of the noise on the teacher-forced inputs (standardised units)
    psi_noise: float = 0.1         # std of the noise on the standardised ψ context while training
    estimate_start: float = 0.5    # share of training windows that start in the estimator's state (where known)
    gt_frames: int = 5             # acLSTM: ground-truth inputs per cycle
    self_frames: int = 5           # acLSTM: own-output inputs per cycle
    val_fraction: float = 0.15     # validation: the last part of each training take long enough to hold it
    val_min_take: int = 480        # ... takes shorter than this give no validation frames
    val_stride: int = 5            # start offsets of the validation windows
    eval_every: int = 100
    seed: int = 0


@dataclass
class Sequence_:
    """One take's frames for training: ψ (T, D), qpos (T, nq), qvel (T, nv); optionally the estimator's state
    at frame s − 1 for the windows starting at s (``start_qpos`` (T, nq), ``start_qvel`` (T, nv), NaN rows
    where not computed): the start states a forecaster meets at test time."""

    name: str
    psi: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    start_qpos: np.ndarray | None = None
    start_qvel: np.ndarray | None = None

    def cut(self, a: int, b: int, name: str) -> "Sequence_":
        """Frames a … b − 1."""
        sl = slice(a, b)
        return Sequence_(name, self.psi[sl], self.qpos[sl], self.qvel[sl],
                         None if self.start_qpos is None else self.start_qpos[sl],
                         None if self.start_qvel is None else self.start_qvel[sl])

    def has_estimate(self, s: int) -> bool:
        """Whether the window starting at s has an estimated start state."""
        return self.start_qpos is not None and bool(np.isfinite(self.start_qpos[s - 1]).all())


def split_train_val(seqs: Sequence[Sequence_], cfg: BaselineTrainConfig) -> tuple[list[Sequence_], list[Sequence_]]:
    """Training pieces and validation pieces: the last ``val_fraction`` (at least one window) of each take with
    at least ``val_min_take`` frames is validation; everything else trains."""
    win = cfg.context + cfg.horizon
    train, val = [], []
    for s in seqs:
        T = len(s.qpos)
        n_val = max(int(np.ceil(cfg.val_fraction * T)), win)
        if T >= cfg.val_min_take and T - n_val >= win:
            cut = T - n_val
            train.append(s.cut(0, cut, s.name))
            val.append(s.cut(cut, T, s.name + ":val"))
        elif T >= win:
            train.append(s)
    if not train:
        raise ValueError(f"no take has the {win} frames of one window")
    return train, val


def windows(seqs: Sequence[Sequence_], cfg: BaselineTrainConfig, stride: int = 1, estimated: bool = False):
    """Every (sequence index, start s) with context s − f … s − 1 and target s … s + horizon − 1 (``estimated``:
    only those with an estimated start state)."""
    return [(k, s) for k, q in enumerate(seqs)
            for s in range(cfg.context, len(q.qpos) - cfg.horizon + 1, stride) if not estimated or q.has_estimate(s)]


class _Batcher:
    """Standardised tensors of windows: ψ (B, f, D), z0 (B, S), x (B, horizon + 1, P) (x[:, 0]: the start).

    Each take is encoded once: its frames' representation (motion since the previous frame) and, for every
    frame as a window's start, the representation with the motion taken from its qvel (as at test time)."""

    def __init__(self, seqs: Sequence[Sequence_], scalers: dict[str, Scaler], cfg: BaselineTrainConfig, fps: float):
        self.cfg = cfg
        self.psi = [scalers["psi"].encode(q.psi).astype(np.float32) for q in seqs]
        self.z = [scalers["state"].encode(state_vector(q.qpos, q.qvel)).astype(np.float32) for q in seqs]
        self.x, self.x_start, self.z_est, self.x_est = [], [], [], []

        def start_rows(qp, qv):
            x = encode_poses(qp, qv[0], fps)
            lin, ang = root_velocities(qp, qv)
            x[:, -3:-1], x[:, -1] = lin[:, :2] / fps, ang[:, 2] / fps
            return scalers["pose"].encode(x).astype(np.float32)

        for q in seqs:
            self.x.append(scalers["pose"].encode(encode_poses(q.qpos, q.qvel[0], fps)).astype(np.float32))
            self.x_start.append(start_rows(q.qpos, q.qvel))
            if q.start_qpos is not None:
                ok = np.isfinite(q.start_qpos).all(1) & np.isfinite(q.start_qvel).all(1)
                qp = np.where(ok[:, None], q.start_qpos, q.qpos)  # rows without an estimate are never read
                qv = np.where(ok[:, None], q.start_qvel, q.qvel)
                self.x_est.append(start_rows(qp, qv))
                self.z_est.append(scalers["state"].encode(state_vector(qp, qv)).astype(np.float32))
            else:
                self.x_est.append(None)
                self.z_est.append(None)

    def get(self, idx: Sequence[tuple[int, int]], estimated: Sequence[bool] | None = None):
        """``estimated[i]``: window i starts in the estimator's state (else the ground truth's)."""
        f, h = self.cfg.context, self.cfg.horizon
        est = estimated if estimated is not None else [False] * len(idx)
        psi = np.stack([self.psi[k][s - f:s] for k, s in idx])
        z0 = np.stack([(self.z_est if e else self.z)[k][s - 1] for (k, s), e in zip(idx, est)])
        x = np.stack([np.concatenate([(self.x_est if e else self.x_start)[k][s - 1:s], self.x[k][s:s + h]])
                      for (k, s), e in zip(idx, est)])
        return torch.as_tensor(psi), torch.as_tensor(z0), torch.as_tensor(x)


def _loss(net: BaselineNet, psi, z0, x, cfg: BaselineTrainConfig, training: bool) -> torch.Tensor:
    """Mean squared error (summed over pose dimensions) of the next-pose predictions over the horizon."""
    if training and cfg.psi_noise > 0:
        psi = psi + cfg.psi_noise * torch.randn_like(psi)
    state = net.start(psi, z0)
    target = x[:, 1:]
    if not training:
        pred = net.rollout(x[:, 0], state, cfg.horizon)
    elif cfg.method == "erd":  # teacher forcing with noisy inputs
        inp = x[:, :-1] + cfg.input_noise * torch.randn_like(x[:, :-1])
        pred, _ = net.step(inp, state)
    else:  # auto-conditioned: gt_frames ground-truth inputs, then self_frames of its own outputs, repeated
        out, t = [], 0
        while t < cfg.horizon:  # a ground-truth segment in one call, then its own outputs one at a time
            n = min(cfg.gt_frames, cfg.horizon - t)
            prev, state = net.step(x[:, t:t + n], state)
            out.append(prev)
            prev, t = prev[:, -1:], t + n
            for _ in range(min(cfg.self_frames, cfg.horizon - t)):
                prev, state = net.step(prev, state)
                out.append(prev)
                t += 1
        pred = torch.cat(out, 1)
    return ((pred - target) ** 2).sum(-1).mean()


@dataclass
class TrainedBaseline:
    forecaster: BaselineForecaster
    train: BaselineTrainConfig
    history: list = field(default_factory=list)
    data: dict = field(default_factory=dict)


def train_baseline(seqs: Sequence[Sequence_], cfg: BaselineTrainConfig, fps: float = 30.0,
                   net_cfg: BaselineNetConfig | None = None,
                   callback: Callable[[dict], None] | None = None) -> TrainedBaseline:
    """Fit ERD or acLSTM (``cfg.method``) on random windows of the training pieces of ``seqs``; every
    ``eval_every`` steps the free-running validation loss (the same MSE, no ground-truth inputs) is recorded
    and the best evaluation's weights are kept. Deterministic for a seed (one thread)."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    train, val = split_train_val(seqs, cfg)
    H = train[0].qpos.shape[1] - 7
    scalers = {"psi": Scaler.fit(np.concatenate([s.psi for s in train])),
               "pose": Scaler.fit(np.concatenate([encode_poses(s.qpos, s.qvel[0], fps) for s in train])),
               "state": Scaler.fit(np.concatenate([state_vector(s.qpos, s.qvel) for s in train]))}
    net_cfg = net_cfg or BaselineNetConfig.for_method(cfg.method, psi_dim=train[0].psi.shape[1],
                                                      pose_dim=pose_dim(H), state_dim=11 + 2 * H)
    net = BaselineNet(net_cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    tr_b, va_b = _Batcher(train, scalers, cfg, fps), _Batcher(val, scalers, cfg, fps)
    has_est = any(q.start_qpos is not None for q in seqs)
    tr_w = windows(train, cfg, estimated=has_est)
    va_w = windows(val, cfg, 1 if has_est else cfg.val_stride, estimated=has_est)
    if not tr_w:
        raise ValueError("no training window (with an estimated start state)")
    history, best = [], (float("inf"), None, 0)
    t0 = time.time()

    def val_loss() -> float:
        if not va_w:
            return float("nan")
        net.eval()
        with torch.no_grad():
            v = float(_loss(net, *va_b.get(va_w, [has_est] * len(va_w)), cfg, training=False))
        net.train()
        return v

    net.train()
    for step in range(cfg.steps):
        idx = [tr_w[i] for i in rng.integers(0, len(tr_w), cfg.batch)]
        est = list(has_est & (rng.random(cfg.batch) < cfg.estimate_start))
        loss = _loss(net, *tr_b.get(idx, est), cfg, training=True)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        out_of_time = (time.time() - t0) / 60.0 >= cfg.minutes
        if (step + 1) % cfg.eval_every == 0 or step + 1 == cfg.steps or out_of_time:
            rec = {"step": step + 1, "loss": float(loss.detach()), "val": val_loss(),
                   "minutes": round((time.time() - t0) / 60.0, 3)}
            if not np.isnan(rec["val"]) and rec["val"] < best[0]:
                best = (rec["val"], {k: v.clone() for k, v in net.state_dict().items()}, step + 1)
            history.append(rec)
            if callback:
                callback(rec)
        if out_of_time:
            break
    if best[1] is not None:
        net.load_state_dict(best[1])
        history.append({"best_step": best[2], "best_val": best[0]})
    data = {"train_windows": len(tr_w), "val_windows": len(va_w), "estimated_starts": bool(has_est), "train": [s.name for s in train],
            "val": [s.name for s in val], "train_frames": int(sum(len(s.qpos) for s in train)),
            "val_frames": int(sum(len(s.qpos) for s in val))}
    return TrainedBaseline(BaselineForecaster(net, scalers, fps), cfg, history, data)


# ---- the model folder --------------------------------------------------------------------------------------
def save_baseline(directory: str | Path, tb: TrainedBaseline, extra: dict | None = None,
                  encoder_dir: str | Path | None = None) -> Path:
    """``DIR/baseline.safetensors`` and ``DIR/baseline.json`` (and, with ``encoder_dir``, a copy of the flow
    encoder whose ψ it trained on in ``DIR/encoder/``), written together (the folder atomically)."""
    import shutil

    from egopose.features.cnn import MODEL_ENCODER_SUBDIR, read_encoder_meta

    f = tb.forecaster
    if encoder_dir is not None:
        extra = {**(extra or {}), "encoder": MODEL_ENCODER_SUBDIR,
                 "encoder_sha256": read_encoder_meta(encoder_dir)["weights_sha256"]}
    tensors = {f"net.{k}": v.detach().contiguous() for k, v in f.net.state_dict().items()}
    for name in SCALERS:
        tensors[f"{name}_mean"] = torch.as_tensor(f.scalers[name].mean, dtype=torch.float64)
        tensors[f"{name}_std"] = torch.as_tensor(f.scalers[name].std, dtype=torch.float64)
    with atomic_dir(directory) as tmp:
        save_file(tensors, str(Path(tmp) / WEIGHTS_FILE), metadata={"format": FORMAT})
        write_json(Path(tmp) / CONFIG_FILE, {"format": FORMAT, "fps": f.fps, "model": dataclasses.asdict(f.net.cfg),
                                             "train": dataclasses.asdict(tb.train), "data": tb.data,
                                             "history": tb.history, **(extra or {})})
        if encoder_dir is not None:
            shutil.copytree(encoder_dir, Path(tmp) / MODEL_ENCODER_SUBDIR)
    return Path(directory)


def load_baseline(directory: str | Path) -> BaselineForecaster:
    """What :func:`save_baseline` wrote, validated: a missing or damaged file, wrong keys, sizes that do not fit
    the weights or non-positive standard deviations are an :class:`InputError` naming the file."""
    d = Path(directory)
    cfg_path, weights = d / CONFIG_FILE, d / WEIGHTS_FILE
    for p in (cfg_path, weights):
        if not p.exists():
            raise InputError(p, "missing: not a forecasting baseline folder (train one with 'egopose train "
                             "forecast-baseline --method erd|aclstm --out DIR')")
    meta = read_json(cfg_path)
    if meta.get("format") != FORMAT:
        raise InputError(cfg_path, f"format {meta.get('format')!r}, expected {FORMAT!r}")
    with reading(cfg_path, "wrong model settings"):
        mc = dict(meta["model"])
        mcfg = BaselineNetConfig(**{**mc, "encoder": tuple(mc["encoder"]), "decoder": tuple(mc["decoder"])})
        if mcfg.method not in METHODS:
            raise ValueError(f"method {mcfg.method!r} is not one of {', '.join(METHODS)}")
        fps = float(meta.get("fps", 30.0))
    t = read_tensors(weights)
    net = build_with_weights(lambda: BaselineNet(mcfg), {k[4:]: v for k, v in t.items() if k.startswith("net.")},
                             weights, cfg_path)
    dims = {"psi": mcfg.psi_dim, "pose": mcfg.pose_dim, "state": mcfg.state_dim}
    scalers = {}
    for name in SCALERS:
        with reading(weights, "wrong standardiser"):
            mean, std = t[f"{name}_mean"].numpy(), t[f"{name}_std"].numpy()
            if mean.shape != (dims[name],) or std.shape != (dims[name],) or not (std > 0).all():
                raise ValueError(f"{name}_mean {mean.shape} and {name}_std {std.shape} must be ({dims[name]},), std > 0")
        scalers[name] = Scaler(mean, std)
    return BaselineForecaster(net, scalers, fps, meta, d)
