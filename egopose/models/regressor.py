"""The state regressor F (paper Sec. 3.1, "Initial State Estimation") and PoseReg (Sec. 4.2).

F maps the CNN features ψ_{1:T} of a video to the humanoid states z_{1:T}: a bidirectional LSTM gives the
visual context φ_t ∈ R^128, an MLP (300, 200) gives z_t; trained with MSE. PoseReg turns F's states into
a global pose sequence by integrating the predicted root velocities (position and heading).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn

from egopose.errors import InputError
from egopose.io import atomic_path, build_with_weights, read_json, read_tensors, reading, write_json

from egopose.geometry import quat_from_axis_angle, quat_mul, quat_normalize, quat_rotate
from egopose.rl.networks import mlp
from egopose.sim.features import StateLayout


@dataclass(frozen=True)
class RegressorConfig:
    feature_dim: int = 128        # ψ_t
    context_dim: int = 128        # φ_t (the BiLSTM's two directions, 64 each)
    hidden: tuple[int, ...] = (300, 200)
    state_dim: int = 115          # z_t of the default humanoid
    dropout: float = 0.2          # on φ before the MLP, while training only
    context: str = "bilstm"       # φ from ψ: "bilstm" (the paper's; whole sequence) or "window" (a 1-D
    #                               convolution over ψ_{t−W..t+W}: a fixed, short receptive field)
    half_window: int = 10         # W of the "window" context (10: the streaming look-ahead)

    def __post_init__(self):
        if self.context not in ("bilstm", "window"):
            raise ValueError(f"context must be 'bilstm' or 'window', not {self.context!r}")
        if self.half_window < 0:
            raise ValueError(f"half_window must be >= 0, not {self.half_window}")


class VisualContext(nn.Module):
    """φ_{1:T} = BiLSTM(ψ_{1:T}). Shape: (B, T, feature_dim) -> (B, T, context_dim)"""

    def __init__(self, feature_dim: int = 128, context_dim: int = 128):
        super().__init__()
        self.lstm = nn.LSTM(feature_dim, context_dim // 2, batch_first=True, bidirectional=True)

    def forward(self, psi: torch.Tensor) -> torch.Tensor:
        return self.lstm(psi)[0]


class WindowContext(nn.Module):
    """φ_t = ReLU(conv(ψ_{t−W..t+W})), the sequence's ends repeated. (B, T, feature_dim) -> (B, T, context_dim)

    What φ_t can depend on is the 2W + 1 frames around t, not the whole take: less to fit a training
    person's style by (docs/dataset.md, "Eighth session")."""

    def __init__(self, feature_dim: int = 128, context_dim: int = 128, half_window: int = 10):
        super().__init__()
        self.half_window = half_window
        self.conv = nn.Conv1d(feature_dim, context_dim, 2 * half_window + 1)

    def forward(self, psi: torch.Tensor) -> torch.Tensor:
        x = psi.transpose(1, 2)
        x = nn.functional.pad(x, (self.half_window, self.half_window), mode="replicate") if self.half_window else x
        return torch.relu(self.conv(x)).transpose(1, 2)


class StateRegressor(nn.Module):
    """F: ψ_{1:T} -> z_{1:T} (normalised state units; see :class:`StateScaler`). (B, T, F) -> (B, T, S)"""

    def __init__(self, cfg: RegressorConfig = RegressorConfig()):
        super().__init__()
        self.cfg = cfg
        self.context = (VisualContext(cfg.feature_dim, cfg.context_dim) if cfg.context == "bilstm"
                        else WindowContext(cfg.feature_dim, cfg.context_dim, cfg.half_window))
        self.drop = nn.Dropout(cfg.dropout)
        self.head = mlp(cfg.context_dim, cfg.hidden, cfg.state_dim)

    def forward(self, psi: torch.Tensor) -> torch.Tensor:
        return self.head(self.drop(self.context(psi)))


@dataclass
class StateScaler:
    """Per-dimension standardisation of z (fitted on the training takes)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, z: np.ndarray, floor: np.ndarray | float = 1e-3) -> "StateScaler":
        """Mean and std per dimension; no std below ``floor`` (a number or one per dimension)."""
        return cls(z.mean(axis=0), np.maximum(z.std(axis=0), np.maximum(floor, 1e-3)))

    def encode(self, z: np.ndarray) -> np.ndarray:
        return (z - self.mean) / self.std

    def decode(self, zn: np.ndarray) -> np.ndarray:
        return zn * self.std + self.mean


def state_std_floor(z: np.ndarray, fraction: float) -> np.ndarray:
    """Per state dimension, ``fraction`` × the median std of its block of z (root height, root orientation,
    hinge angles, root linear velocity, root angular velocity, hinge velocities). (T, S) -> (S,)

    Why: a pool of mixed rigs has dimensions that barely move in most of it (the Bandai rig drives the
    humanoid's upper back and upper neck from neighbours, std 0.006–0.04 there) but do move in other people.
    Standardised by their own std, those few dimensions made 85 % of F's validation loss on new people and
    picked its step (the 250th of 3,000) by noise; a floor relative to their block keeps every dimension in
    the loss without letting a near-constant one dominate it."""
    layout = StateLayout((z.shape[1] - 11) // 2)
    std = z.std(axis=0)
    out = np.zeros(z.shape[1])
    for sl in (layout.root_height, layout.root_quat, layout.hinge_pos, layout.root_linvel, layout.root_angvel,
               layout.hinge_vel):
        out[sl] = fraction * np.median(std[sl])
    return out


def validation_dims(state_dim: int, val_on: str) -> np.ndarray:
    """The state dimensions F's validation error sums over (:attr:`RegressorTrainConfig.val_on`). -> (K,) int"""
    if val_on == "state":
        return np.arange(state_dim)
    layout = StateLayout((state_dim - 11) // 2)
    return np.r_[np.arange(state_dim)[layout.root_quat], np.arange(state_dim)[layout.hinge_pos]]


def fit_state_scaler(z: np.ndarray, std_floor: float = 0.0) -> StateScaler:
    """F's output standardisation on training states (T, S): with ``std_floor`` > 0, floored by
    :func:`state_std_floor` (``RegressorTrainConfig.std_floor``)."""
    return StateScaler.fit(z, state_std_floor(z, std_floor) if std_floor > 0 else 1e-3)


def integrate_states(z: np.ndarray, layout: StateLayout, fps: float = 30.0, start_xy=(0.0, 0.0),
                     start_heading: float = 0.0) -> np.ndarray:
    """PoseReg: a global qpos sequence from states z (T, S) by integrating the root's heading-frame linear
    velocity and its yaw rate; height, de-headed root orientation and hinge angles come from z. -> (T, 7 + H)"""
    T = len(z)
    lin = z[:, layout.root_linvel]
    yaw_rate = z[:, layout.root_angvel][:, 2]
    heading = start_heading + np.concatenate([[0.0], np.cumsum(yaw_rate[:-1]) / fps])
    hq = quat_from_axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (T, 3)), heading)
    vel_world = quat_rotate(hq, lin)
    xy = np.asarray(start_xy, float) + np.concatenate([np.zeros((1, 2)), np.cumsum(vel_world[:-1, :2], 0) / fps])
    qpos = np.zeros((T, 7 + layout.num_hinges))
    qpos[:, :2] = xy
    qpos[:, 2] = z[:, layout.root_height][:, 0]
    qpos[:, 3:7] = quat_normalize(quat_mul(hq, quat_normalize(z[:, layout.root_quat])))
    qpos[:, 7:] = z[:, layout.hinge_pos]
    return qpos


# ---- training ----------------------------------------------------------------------------------------------
WEIGHTS_FILE = "regressor.safetensors"
CONFIG_FILE = "regressor.json"
FORMAT = "egopose-state-regressor-1"


@dataclass(frozen=True)
class RegressorTrainConfig:
    steps: int = 1500              # Adam steps (at most, with validation: the best step's weights are kept)
    window: int = 120              # frames scored per sampled fragment
    pad: int = 10                  # frames of ψ on both sides of a fragment (paper: 10, "border effects")
    batch: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    input_noise: float = 0.1       # std of Gaussian noise on standardised ψ while training (regularises)
    seed: int = 0
    std_floor: float = 0.0         # > 0: no state dimension standardised by less than this × its block's median
    #                                std (state_std_floor); 0: its own std (the shipped models)
    val_on: str = "state"          # what picks the best step: "state" (every dimension, the shipped models) or
    #                                "pose" (root tilt and hinge angles only: what E_pose scores; velocities,
    #                                whose rare spikes at take joins dominated the sum, are left out)

    def __post_init__(self):
        if self.val_on not in ("state", "pose"):
            raise ValueError(f"val_on must be 'state' or 'pose', not {self.val_on!r}")


@dataclass
class TrainedRegressor:
    """F with the statistics that standardise its input ψ and its output z."""

    net: StateRegressor
    psi_scaler: StateScaler
    z_scaler: StateScaler
    train: RegressorTrainConfig = field(default_factory=RegressorTrainConfig)
    history: list = field(default_factory=list)

    def predict(self, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Whole-sequence inference. psi (T, F) -> (z (T, S) in state units, φ (T, context_dim))."""
        if psi.ndim != 2 or psi.shape[1] != self.net.cfg.feature_dim:
            raise ValueError(f"psi must be (T, {self.net.cfg.feature_dim}), got {psi.shape}")
        self.net.eval()
        with torch.no_grad():
            x = torch.as_tensor(self.psi_scaler.encode(psi), dtype=torch.float32)[None]
            phi = self.net.context(x)
            zn = self.net.head(phi)
        return self.z_scaler.decode(zn[0].numpy().astype(np.float64)), phi[0].numpy().astype(np.float32)


Sequence_ = tuple[np.ndarray, np.ndarray]  # (ψ (T, F), z (T, S)) of one take


def _fragments(lengths: Sequence[int], length: int, pad: int, rng: np.random.Generator, n: int):
    """``n`` random fragments of ``length`` frames (or the whole take when shorter) as (seq, lo, hi, a, b):
    ψ rows [lo, hi) are fed and rows [a, b) scored — all but ``pad`` frames at each end, except at a take
    border, where there is no more context to wait for."""
    p = np.asarray(lengths, float) / sum(lengths)
    out = []
    for _ in range(n):
        k = int(rng.choice(len(lengths), p=p))
        T = lengths[k]
        L = min(length, T)
        lo = int(rng.integers(0, T - L + 1))
        hi = lo + L
        out.append((k, lo, hi, lo + pad if lo > 0 else 0, hi - pad if hi < T else T))
    return out


def train_regressor(seqs: Sequence[Sequence_], cfg: RegressorTrainConfig = RegressorTrainConfig(),
                    model_cfg: RegressorConfig | None = None,
                    callback: Callable[[dict], None] | None = None,
                    val: Sequence[Sequence_] = (), eval_every: int = 100) -> TrainedRegressor:
    """Fit F with the MSE of Sec. 3.1 on standardised states, from random fragments of the sequences.

    Each fragment feeds ``pad`` extra frames of ψ on both sides (when the take has them) and scores only
    its inner ``window`` frames. With ``val`` sequences, the validation MSE (whole sequences, summed over
    the standardised state dimensions, or the pose ones with ``cfg.val_on == "pose"``) is recorded every ``eval_every`` steps and the weights of the best
    evaluation are the ones returned. Deterministic for a seed.
    """
    if not seqs:
        raise ValueError("no training sequences")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    psi_all = np.concatenate([p for p, _ in seqs])
    z_all = np.concatenate([z for _, z in seqs])
    psi_sc = StateScaler.fit(psi_all)
    z_sc = fit_state_scaler(z_all, cfg.std_floor)
    mcfg = model_cfg or RegressorConfig(feature_dim=psi_all.shape[1], state_dim=z_all.shape[1])
    net = StateRegressor(mcfg)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    xs = [torch.as_tensor(psi_sc.encode(p), dtype=torch.float32) for p, _ in seqs]
    ys = [torch.as_tensor(z_sc.encode(z), dtype=torch.float32) for _, z in seqs]
    lengths = [len(p) for p, _ in seqs]
    history = []
    best = (float("inf"), None, 0)

    dims = torch.as_tensor(validation_dims(z_all.shape[1], cfg.val_on))

    def val_mse() -> float:
        net.eval()
        with torch.no_grad():
            errs = [((net(torch.as_tensor(psi_sc.encode(p), dtype=torch.float32)[None])[0]
                      - torch.as_tensor(z_sc.encode(z), dtype=torch.float32)) ** 2)[:, dims].sum(-1) for p, z in val]
        net.train()
        return float(torch.cat(errs).mean())

    net.train()
    for step in range(cfg.steps):
        frags = _fragments(lengths, cfg.window + 2 * cfg.pad, cfg.pad, rng, cfg.batch)
        loss = 0.0
        opt.zero_grad()
        # fragments of one length go through the BiLSTM together; a take shorter than a fragment alone
        for L in sorted({hi - lo for _, lo, hi, _, _ in frags}):
            group = [f for f in frags if f[2] - f[1] == L]
            x = torch.stack([xs[k][lo:hi] for k, lo, hi, _, _ in group])
            y = torch.stack([ys[k][lo:hi] for k, lo, hi, _, _ in group])
            mask = torch.zeros(len(group), L)
            for j, (_, lo, _, a, b) in enumerate(group):
                mask[j, a - lo:b - lo] = 1.0
            if cfg.input_noise > 0:
                x = x + cfg.input_noise * torch.randn_like(x)
            err = ((net(x) - y) ** 2).sum(-1)
            loss = loss + (err * mask).sum() / mask.sum() * len(group) / len(frags)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        sched.step()
        if (step + 1) % eval_every == 0 or step + 1 == cfg.steps:
            rec = {"step": step + 1, "loss": float(loss.detach())}
            if val:
                rec["val"] = val_mse()
                if rec["val"] < best[0]:
                    best = (rec["val"], {k: v.clone() for k, v in net.state_dict().items()}, step + 1)
            history.append(rec)
            if callback:
                callback(rec)
    if best[1] is not None:
        net.load_state_dict(best[1])
        history.append({"best_step": best[2], "best_val": best[0]})
    net.eval()
    return TrainedRegressor(net, psi_sc, z_sc, cfg, history)


def fold_pieces(T: int, folds: int) -> list[tuple[int, int]]:
    """``folds`` contiguous pieces [a, b) covering 0..T."""
    edges = np.linspace(0, T, folds + 1).round().astype(int)
    return [(int(edges[i]), int(edges[i + 1])) for i in range(folds)]


#: A fitted model's whole-take inference: input (T, ...) -> (z (T, S), φ (T, C)).
Predictor = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def _fit_frozen(parts, held, cfg, callback) -> tuple[Predictor, list]:
    f = train_regressor(parts, cfg, val=held, callback=callback)
    return f.predict, f.history


def fit_context_map(src: np.ndarray, dst: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """The affine map W ((C + 1), D) with ``[src, 1] W`` ≈ ``dst`` in least squares (ridge ``ridge`` × the mean
    diagonal of the normal matrix, bias unpenalised): src (N, C), dst (N, D). Two BiLSTMs trained with other
    seeds or data carry the same information in unrelated coordinates; fitted on frames both models trained
    on, this map puts a cross-fitted copy's visual context φ into the full F's coordinates."""
    if src.ndim != 2 or dst.ndim != 2 or len(src) != len(dst) or len(src) == 0:
        raise ValueError(f"src {src.shape} and dst {dst.shape} must be (N, C) and (N, D) with the same N > 0")
    x = np.concatenate([src, np.ones((len(src), 1))], 1).astype(np.float64)
    a = x.T @ x
    reg = ridge * float(np.mean(np.diag(a)[:-1])) * np.eye(len(a))
    reg[-1, -1] = 0.0
    return np.linalg.solve(a + reg, x.T @ dst.astype(np.float64))


def apply_context_map(phi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """φ (T, C) through :func:`fit_context_map`'s W: (T, D) float32."""
    return (np.concatenate([phi, np.ones((len(phi), 1))], 1) @ w).astype(np.float32)


def crossfit_predictions(seqs: Sequence[Sequence_], folds: int = 3, cfg: RegressorTrainConfig = RegressorTrainConfig(),
                         callback: Callable[[dict], None] | None = None,
                         views: Sequence[Sequence[np.ndarray]] | None = None,
                         fit: Callable[..., tuple[Predictor, list]] | None = None,
                         align_to: Predictor | None = None
                         ) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict[int, float]]:
    """F's output on training takes as it is on unseen video: fold ``k`` holds out the ``k``-th contiguous
    piece of every take, trains on the rest (keeping its best step on the held-out piece), and predicts
    that piece (whole-take context). Returns per take (z (T, S), φ (T, C)) — what the estimation policy
    trains on, so that it does not learn to trust an F that has memorised its training video — and the
    mean held-out MSE per evaluated step (which picks the full model's number of steps).

    ``views``: per take, more inputs of the same frames (its video in other scenes): each is cut into the
    same pieces, trained on and validated like the take's own input, never predicted (the outputs are the
    first input's). ``fit(parts, held, cfg, callback) -> (predictor, history)`` trains one fold (default:
    :func:`train_regressor` on ψ; :func:`~egopose.models.end_to_end.crossfit_fit` trains the encoder too).
    ``align_to``: the full F's predictor; each fold's φ is then mapped into its coordinates
    (:func:`fit_context_map` on the fold's training frames, scene 0), so that the guides' visual context is in
    the coordinates the policy reads at test time."""
    fit = fit or _fit_frozen
    full_phi = None if align_to is None else [align_to(x)[1] for x, _ in seqs]
    views = views or [[] for _ in seqs]
    if len(views) != len(seqs):
        raise ValueError(f"{len(views)} view lists for {len(seqs)} takes")
    zs = [np.zeros_like(z) for _, z in seqs]
    phis = [None] * len(seqs)
    curves = []
    for k in range(folds):
        parts, held = [], []
        for (x, z), more in zip(seqs, views):
            for j, (a, b) in enumerate(fold_pieces(len(x), folds)):
                if b - a > 0:
                    for v in [x, *more]:
                        (held if j == k else parts).append((v[a:b], z[a:b]))
        predict, history = fit(parts, held, dataclasses.replace(cfg, seed=cfg.seed + 101 * (k + 1)),
                               None if callback is None else (lambda r, k=k: callback({"fold": k, **r})))
        curves.append({r["step"]: r["val"] for r in history if "val" in r})
        fold = [(fold_pieces(len(x), folds)[k], predict(x)) for x, _ in seqs]
        w = None
        if full_phi is not None:
            keep = [np.r_[0:a, b:len(f)] for ((a, b), (_, f)) in fold]
            w = fit_context_map(np.concatenate([f[j] for (_, (_, f)), j in zip(fold, keep)]),
                                np.concatenate([g[j] for g, j in zip(full_phi, keep)]))
        for i, ((a, b), (z_hat, phi)) in enumerate(fold):
            zs[i][a:b] = z_hat[a:b]
            if w is not None:
                phi = apply_context_map(phi, w)
            if phis[i] is None:
                phis[i] = np.zeros((len(phi), phi.shape[1]), np.float32)
            phis[i][a:b] = phi[a:b]
    steps = sorted(set.intersection(*[set(c) for c in curves]))
    mean_val = {s: float(np.mean([c[s] for c in curves])) for s in steps}
    return list(zip(zs, phis)), mean_val


def leave_group_out_predictions(seqs: Sequence[Sequence_], groups: Sequence[str],
                                cfg: RegressorTrainConfig = RegressorTrainConfig(),
                                callback: Callable[[dict], None] | None = None,
                                views: Sequence[Sequence[np.ndarray]] | None = None,
                                align_to: Predictor | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """F's output on training takes as it is on a *person* it never saw: for every group label ``g`` (a
    person, or a take; sorted), an F trained on the takes of every other group (their ``views`` too) for
    exactly ``cfg.steps`` steps — the full F's recipe, no step picked on the predicted frames — predicts the
    takes of ``g`` (whole-take context). Returns per take (z (T, S), φ (T, C)). :func:`crossfit_predictions`
    holds out pieces of every take instead, so its F has seen the person of the frames it predicts.

    Fold ``k`` (the ``k``-th label) trains with seed ``cfg.seed + 101 (k + 1)``. Needs at least two groups.
    ``align_to``: as in :func:`crossfit_predictions` (the fold's training frames: the other groups' takes)."""
    if len(groups) != len(seqs):
        raise ValueError(f"{len(groups)} group labels for {len(seqs)} takes")
    labels = sorted(set(groups))
    if len(labels) < 2:
        raise ValueError(f"leaving a group out needs at least two groups, got {labels}")
    views = views or [[] for _ in seqs]
    if len(views) != len(seqs):
        raise ValueError(f"{len(views)} view lists for {len(seqs)} takes")
    full_phi = None if align_to is None else [align_to(x)[1] for x, _ in seqs]  # once, not once per fold
    out: list = [None] * len(seqs)
    for k, g in enumerate(labels):
        parts = [(v, z) for (x, z), more, gi in zip(seqs, views, groups) if gi != g for v in [x, *more]]
        f = train_regressor(parts, dataclasses.replace(cfg, seed=cfg.seed + 101 * (k + 1)),
                            callback=None if callback is None else (lambda r, g=g: callback({"group": g, **r})))
        w = None
        if full_phi is not None:
            train = [i for i, gi in enumerate(groups) if gi != g]
            w = fit_context_map(np.concatenate([f.predict(seqs[i][0])[1] for i in train]),
                                np.concatenate([full_phi[i] for i in train]))
        for i, ((x, _), gi) in enumerate(zip(seqs, groups)):
            if gi == g:
                z_hat, phi = f.predict(x)
                out[i] = (z_hat, phi if w is None else apply_context_map(phi, w))
    return out


def save_regressor(directory: str | Path, tr: TrainedRegressor, extra: dict | None = None) -> Path:
    """``regressor.safetensors`` (weights and scalers) then ``regressor.json`` (configs, history)."""
    directory = Path(directory)
    tensors = {f"net.{k}": v.detach().contiguous() for k, v in tr.net.state_dict().items()}
    for name, sc in (("psi", tr.psi_scaler), ("z", tr.z_scaler)):
        tensors[f"{name}_mean"] = torch.as_tensor(sc.mean, dtype=torch.float64)
        tensors[f"{name}_std"] = torch.as_tensor(sc.std, dtype=torch.float64)
    with atomic_path(directory / WEIGHTS_FILE) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT})
    write_json(directory / CONFIG_FILE, {"format": FORMAT, "model": dataclasses.asdict(tr.net.cfg),
                                         "train": dataclasses.asdict(tr.train), "history": tr.history, **(extra or {})})
    return directory


def load_regressor(directory: str | Path) -> TrainedRegressor:
    """What :func:`save_regressor` wrote, validated: damaged files, wrong keys or values, and a config whose
    sizes do not fit the weights are an :class:`InputError` naming the file."""
    directory = Path(directory)
    for p in (directory / CONFIG_FILE, directory / WEIGHTS_FILE):
        if not p.exists():
            raise InputError(p, "missing: not a state regressor folder (train one with 'egopose train regressor')")
    cfg_path, weights = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    meta = read_json(cfg_path)
    if meta.get("format") != FORMAT:
        raise InputError(cfg_path, f"format {meta.get('format')!r}, expected {FORMAT!r}")
    with reading(cfg_path, "wrong model or train settings"):
        mc = meta["model"]
        mcfg = RegressorConfig(**{**mc, "hidden": tuple(mc["hidden"])})
        train = RegressorTrainConfig(**meta["train"])
        history = meta.get("history", [])
        if not isinstance(history, list):
            raise ValueError("history must be a list")
    t = read_tensors(weights)
    net = build_with_weights(lambda: StateRegressor(mcfg), {k[4:]: v for k, v in t.items() if k.startswith("net.")},
                             weights, cfg_path)
    net.eval()
    scalers = {}
    for name, dim in (("psi", mcfg.feature_dim), ("z", mcfg.state_dim)):
        with reading(weights, "wrong scaler"):
            mean, std = t[f"{name}_mean"].numpy(), t[f"{name}_std"].numpy()
            if mean.shape != (dim,) or std.shape != (dim,) or not (std > 0).all():
                raise ValueError(f"{name}_mean {mean.shape} and {name}_std {std.shape} must be ({dim},), std > 0")
        scalers[name] = StateScaler(mean, std)
    return TrainedRegressor(net, scalers["psi"], scalers["z"], train, history)
