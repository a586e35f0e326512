"""The flow encoder trained end to end with the state regressor F (paper Sec. 3.1: the CNN is fine-tuned
together with F; here from the motion-pretext weights or from scratch).

One step: random fragments of cached optical flow, (B, L, H, W, 2) -> the CNN, frame by frame -> ψ
(B, L, 128) -> the fixed standardisation F was built with -> F (BiLSTM + MLP) -> z (B, L, S); the loss is
F's (Sec. 3.1: MSE on the standardised state over the fragment's inner frames, :func:`train_regressor`'s
fragments, padding and input noise). Two learning rates: F's and the encoder's (``encoder_lr``).

What comes out is an ordinary pair — a :class:`~egopose.features.cnn.TrainedEncoder` (its pretext head kept
as it was: unused by F) and a :class:`~egopose.models.regressor.TrainedRegressor` whose ψ standardisation is
the one training used — so the estimation model folder, :func:`~egopose.features.cache.features_for_take`
and inference load it unchanged; the new weights have a new sha256, so every ψ cache of the new encoder is
a new ``psi_<key>.npy`` (:func:`~egopose.features.cache.psi_key`).

Cost: every frame of a fragment passes the CNN forward and backward, so a step costs ``batch · (window +
2 · pad)`` CNN frames (:class:`EndToEndConfig` keeps them small by default); validation encodes at most
``val_frames`` held-out frames per evaluation.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from egopose.errors import InputError
from egopose.features.cnn import EncoderConfig, FlowEncoder, TrainedEncoder, flow_to_tensor
from egopose.features.flow import FlowConfig
from egopose.models.regressor import (RegressorConfig, RegressorTrainConfig, StateRegressor, StateScaler,
                                      TrainedRegressor, _fragments, fit_state_scaler, validation_dims)

Clip = tuple[np.ndarray, np.ndarray]  # normalised flow (T, H, W, 2) (float16 memmaps of the cache too), z (T, S)


@dataclass(frozen=True)
class EndToEndConfig:
    """What end-to-end training adds to :class:`~egopose.models.regressor.RegressorTrainConfig` (whose
    steps, window, pad, batch, lr, weight decay, input noise and seed it uses as they are)."""

    encoder_lr: float = 1e-4       # the CNN's learning rate (F's is RegressorTrainConfig.lr)
    eval_every: int = 100          # steps between validations
    val_frames: int = 4096         # at most this many held-out frames per validation (the first ones, in order)
    scaler_frames: int = 4096      # frames (drawn at random) whose initial ψ fit F's input standardisation
    encode_batch: int = 256        # frames per CNN call when encoding whole takes (no gradient)
    device: str = "cpu"            # "cuda" on a GPU machine

    def to_dict(self) -> dict:
        return asdict(self)


def scratch_encoder(cfg: EncoderConfig = EncoderConfig(), flow: FlowConfig = FlowConfig(), seed: int = 0
                    ) -> TrainedEncoder:
    """A randomly initialised encoder (seeded) with an unused random pretext head, to train end to end
    from scratch."""
    torch.manual_seed(seed)
    enc = FlowEncoder(cfg)
    enc.eval()
    return TrainedEncoder(enc, nn.Linear(cfg.feature_dim, 10), flow)


def encode_flow(encoder: nn.Module, flow: np.ndarray, batch: int = 256, device: str = "cpu") -> np.ndarray:
    """ψ of a whole take's flow, eval mode, no gradient. (T, H, W, 2) -> (T, feature_dim) float32"""
    encoder.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(flow), batch):
            out.append(encoder(flow_to_tensor(flow[i:i + batch]).to(device)).cpu().numpy())
    return np.concatenate(out).astype(np.float32)


def predict(encoder: TrainedEncoder, regressor: TrainedRegressor, flow: np.ndarray, batch: int = 256
            ) -> tuple[np.ndarray, np.ndarray]:
    """The pair on a whole take's flow, as inference runs it. (T, H, W, 2) -> (z (T, S), φ (T, C))"""
    return regressor.predict(encode_flow(encoder.encoder, flow, batch))


def _check(clips: Sequence[Clip], what: str) -> None:
    for k, (f, z) in enumerate(clips):
        if f.ndim != 4 or f.shape[-1] != 2 or len(f) != len(z) or len(f) < 2:
            raise InputError(None, f"{what} clip {k}: flow {f.shape} and states {z.shape} must be (T >= 2, H, W, 2) "
                             "and (T, S)")


def _val_subset(val: Sequence[Clip], frames: int) -> list[Clip]:
    """The first ``frames`` frames of the validation clips, in order (whole clips, the last one cut)."""
    out, left = [], frames
    for f, z in val:
        if left < 2:
            break
        n = min(len(f), left)
        out.append((f[:n], z[:n]))
        left -= n
    return out


def train_end_to_end(clips: Sequence[Clip], encoder: TrainedEncoder,
                     cfg: RegressorTrainConfig = RegressorTrainConfig(window=60, pad=10, batch=4),
                     e2e: EndToEndConfig = EndToEndConfig(), model_cfg: RegressorConfig | None = None,
                     callback: Callable[[dict], None] | None = None, val: Sequence[Clip] = ()
                     ) -> tuple[TrainedEncoder, TrainedRegressor]:
    """Train a copy of ``encoder`` and a fresh F jointly with F's MSE (module notes). ``encoder`` is not
    changed. With ``val`` clips, the validation MSE (whole clips, summed over the standardised state
    dimensions, as :func:`~egopose.models.regressor.train_regressor`) is recorded every ``e2e.eval_every``
    steps and the best evaluation's weights of both networks are returned. Seeded.

    Args:
        clips: per training video, normalised flow (T, H, W, 2) computed with ``encoder.flow`` and the
            states z (T, S); several scenes of one take are several clips with the same z.
    Returns:
        (encoder, regressor), both on the CPU in eval mode; the encoder's ``weights_sha256`` is ``None``
        until it is saved.
    """
    if not clips:
        raise ValueError("no training clips")
    _check(clips, "training")
    _check(val, "validation")
    dev = torch.device(e2e.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    enc = copy.deepcopy(encoder.encoder).to(dev)
    # F's input standardisation: the starting encoder's ψ on a random sample of training frames, then fixed
    index = np.array([(c, t) for c, (f, _) in enumerate(clips) for t in range(len(f))])
    pick = index[np.sort(rng.permutation(len(index))[:e2e.scaler_frames])]
    sample = np.stack([clips[c][0][t] for c, t in pick])
    psi_sc = StateScaler.fit(encode_flow(enc, sample, e2e.encode_batch, e2e.device).astype(np.float64))
    z_sc = fit_state_scaler(np.concatenate([z for _, z in clips]), cfg.std_floor)
    mcfg = model_cfg or RegressorConfig(feature_dim=enc.cfg.feature_dim, state_dim=clips[0][1].shape[1])
    net = StateRegressor(mcfg).to(dev)
    opt = torch.optim.AdamW([{"params": net.parameters(), "lr": cfg.lr},
                             {"params": enc.parameters(), "lr": e2e.encoder_lr}], weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    mean = torch.as_tensor(psi_sc.mean, dtype=torch.float32, device=dev)
    std = torch.as_tensor(psi_sc.std, dtype=torch.float32, device=dev)
    ys = [torch.as_tensor(z_sc.encode(z), dtype=torch.float32) for _, z in clips]
    lengths = [len(f) for f, _ in clips]
    val = _val_subset(val, e2e.val_frames)
    history, best = [], (float("inf"), None, 0)

    def forward(flow: torch.Tensor) -> torch.Tensor:  # (G, L, H, W, 2) -> (G, L, S)
        G, L = flow.shape[:2]
        # contiguous NCHW: a channels-last view through conv backward corrupted the heap (torch 2.x, CPU)
        psi = enc(flow.reshape(G * L, *flow.shape[2:]).permute(0, 3, 1, 2).contiguous()).reshape(G, L, -1)
        x = (psi - mean) / std
        if cfg.input_noise > 0 and net.training:
            x = x + cfg.input_noise * torch.randn_like(x)
        return net(x)

    dims = torch.as_tensor(validation_dims(val[0][1].shape[1], cfg.val_on), device=dev) if val else None

    def val_mse() -> float:
        net.eval()
        errs = []
        with torch.no_grad():
            for f, z in val:
                x = torch.as_tensor(psi_sc.encode(encode_flow(enc, f, e2e.encode_batch, e2e.device)),
                                    dtype=torch.float32, device=dev)
                y = torch.as_tensor(z_sc.encode(z), dtype=torch.float32, device=dev)
                errs.append(((net(x[None])[0] - y) ** 2)[:, dims].sum(-1).cpu())
        net.train()
        enc.train()
        return float(torch.cat(errs).mean())

    net.train()
    enc.train()
    params = list(net.parameters()) + list(enc.parameters())
    for step in range(cfg.steps):
        frags = _fragments(lengths, cfg.window + 2 * cfg.pad, cfg.pad, rng, cfg.batch)
        loss = 0.0
        opt.zero_grad(set_to_none=True)
        for L in sorted({hi - lo for _, lo, hi, _, _ in frags}):
            group = [f for f in frags if f[2] - f[1] == L]
            x = torch.from_numpy(np.stack([np.asarray(clips[k][0][lo:hi], np.float32) for k, lo, hi, _, _ in group]))
            y = torch.stack([ys[k][lo:hi] for k, lo, hi, _, _ in group]).to(dev)
            mask = torch.zeros(len(group), L, device=dev)
            for j, (_, lo, _, a, b) in enumerate(group):
                mask[j, a - lo:b - lo] = 1.0
            err = ((forward(x.to(dev)) - y) ** 2).sum(-1)
            loss = loss + (err * mask).sum() / mask.sum() * len(group) / len(frags)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        sched.step()
        if (step + 1) % e2e.eval_every == 0 or step + 1 == cfg.steps:
            rec = {"step": step + 1, "loss": float(loss.detach())}
            if val:
                rec["val"] = val_mse()
                if rec["val"] < best[0]:
                    best = (rec["val"], ({k: v.detach().clone() for k, v in net.state_dict().items()},
                                         {k: v.detach().clone() for k, v in enc.state_dict().items()}), step + 1)
            history.append(rec)
            if callback:
                callback(rec)
    if best[1] is not None:
        net.load_state_dict(best[1][0])
        enc.load_state_dict(best[1][1])
        history.append({"best_step": best[2], "best_val": best[0]})
    net, enc = net.cpu().eval(), enc.cpu().eval()
    out_enc = TrainedEncoder(enc, copy.deepcopy(encoder.head), encoder.flow, encoder.train, encoder.target_mean,
                             encoder.target_std, list(encoder.history))
    return out_enc, TrainedRegressor(net, psi_sc, z_sc, cfg, history)


def crossfit_fit(encoder: TrainedEncoder, e2e: EndToEndConfig = EndToEndConfig()):
    """A ``fit`` for :func:`~egopose.models.regressor.crossfit_predictions`: each fold trains the pair end
    to end from ``encoder`` and predicts whole takes' flow with it."""

    def fit(parts, held, cfg, callback):
        e, r = train_end_to_end(parts, encoder, cfg, e2e, callback=callback, val=held)
        return (lambda flow: predict(e, r, flow, e2e.encode_batch)), r.history

    return fit
