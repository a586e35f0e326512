"""The estimation model folder: everything ``egopose estimate`` needs, trained on one dataset.

Layout (``MODEL/``)::

    encoder/      flow CNN (encoder.safetensors + encoder.json)          — ψ_t from optical flow
    regressor/    state regressor F (regressor.safetensors + .json)      — ẑ_t, φ_t from ψ
    guides_train.npz  cross-fitted F outputs on the training takes        — what the policy trains on
                      (``egopose train guides``: rewritten, e.g. from Fs that never saw the person)
    policy/       estimation policy, value and z-filter (PPO checkpoint)  — π(a | z_t, φ_t), V(s)
    model.json    dataset, held-out subject, training takes, commands

:func:`train_regressor_for_dataset` writes the first three; ``egopose train estimator`` the policy.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Callable

import numpy as np

from egopose.errors import InputError
from egopose.io import atomic_dir, read_json, write_json

MODEL_FILE = "model.json"


def read_model_meta(model_dir: str | Path, required: bool = False) -> dict:
    """``MODEL/model.json`` (dataset, held-out subject, training takes, regressor record), validated. A folder
    without one gives ``{}``, or, with ``required``, an :class:`InputError` saying to train the regressor first."""
    f = Path(model_dir) / MODEL_FILE
    if not f.exists():
        if required:
            raise InputError(f, "missing: train the regressor first ('egopose train regressor --out DIR')")
        return {}
    meta = read_json(f)
    for key, kind in (("dataset", str), ("held_out_subject", str), ("training_takes", list), ("family", str),
                      ("regressor", dict)):
        if key not in meta:
            if key in ("family", "regressor"):  # records, not needed to use the model
                continue
            raise InputError(f, f"wrong keys: no {key!r}")
        if not isinstance(meta[key], kind) or (kind is list and not all(isinstance(t, str) for t in meta[key])):
            raise InputError(f, f"wrong values: {key} must be {'a list of take names' if kind is list else kind.__name__}"
                             f", got {meta[key]!r}")
    if not meta["training_takes"]:
        raise InputError(f, "wrong values: training_takes is empty")
    return meta


def check_model_dataset(model_dir: str | Path, meta: dict, dataset) -> None:
    """A model's ``model.json`` must fit the dataset it is used with: its held-out subject is one of the
    dataset's subjects (and, when the model was trained on that dataset, its training takes are takes of it)."""
    f = Path(model_dir) / MODEL_FILE
    if not meta:
        return
    if meta["held_out_subject"] not in dataset.subjects:
        raise InputError(f, f"held-out subject {meta['held_out_subject']!r} is not a subject of {dataset.path} "
                         f"(subjects: {', '.join(dataset.subjects)})")
    if Path(meta["dataset"]).resolve() == Path(dataset.path).resolve():
        unknown = [t for t in meta["training_takes"] if t not in dataset.take_names]
        if unknown:
            raise InputError(f, f"training take {unknown[0]!r} is not a take of {dataset.path}")


def take_psi(dataset, family: str, take: str, encoder) -> np.ndarray:
    """ψ (T, 128) of a dataset's take from its ``family`` video (cached beside it; InputError if not rendered)."""
    return _video_psi(dataset.video_dir(family, take), family, take, encoder)


def _video_psi(d: Path, family: str, take: str, encoder) -> np.ndarray:
    from egopose.features.cache import features_for_take

    if not (d / "ego.npy").exists():
        raise InputError(d, f"no rendered {family} video for take {take}; run 'egopose video render' first")
    return features_for_take(d, encoder)


def _video_flow(d: Path, take: str, flow_cfg) -> np.ndarray:
    from egopose.features.flow import read_cached_flow

    if not (d / "ego.npy").exists():
        raise InputError(d, f"no rendered video of take {take} here; run 'egopose video render' (with --scenes N "
                         "for the extra scenes) first")
    return read_cached_flow(d, flow_cfg)


def _training_inputs(ds, takes: list[str], scenes: int, read: Callable[[Path, str], np.ndarray]):
    """F's training sequences: per take (input of scene 0 (T, ...), state z (T, S)) and the inputs of its other
    scenes (``video_pool``); ``read(video_dir, take)`` gives one input (ψ, or the cached flow)."""
    from egopose.data.protocols import video_pool
    from egopose.sim.features import state_vector

    pool = video_pool(ds, takes, scenes=scenes)
    seqs, views = [], []
    for n in takes:
        t = ds.take(n)
        xs = []
        for d in pool[n]:
            x = read(d, n)
            if len(x) != t.num_frames:
                raise InputError(d, f"{len(x)} video frames but {t.num_frames} poses")
            xs.append(x)
        seqs.append((xs[0], state_vector(t.qpos, t.qvel)))
        views.append(xs[1:])
    return seqs, views


def train_regressor_for_dataset(dataset: str | Path, out: str | Path, held_out: str | None = None,
                                encoder_dir: str | Path | None = None, cfg=None, folds: int = 3,
                                callback: Callable[[dict], None] | None = None, scenes: int = 1,
                                end_to_end=None, scratch_width: int | None = None) -> dict:
    """Train F on the lab video of :func:`~egopose.data.protocols.training_takes`, save it with its encoder,
    and write the cross-fitted training guides. Returns the model.json record.

    Validation, in both modes: held-out frames of the training pool — fold ``k`` of the 3-fold cross-fit
    holds out the ``k``-th contiguous third of every training take (every scene of it); the mean held-out
    curve picks the full model's number of steps.

    Args:
        scenes: pool the first ``scenes`` lab scenes of every training take (``video_pool``); the guides
            are F's cross-fitted outputs on scene 0.
        end_to_end: an :class:`~egopose.models.end_to_end.EndToEndConfig`: train the flow encoder with F on
            the cached optical flow (``egopose features compute --flow-only``; a missing cache is an
            error), starting from ``encoder_dir``'s weights, or, with ``scratch_width``, from a random
            encoder of that width. ``OUT/encoder`` is then the trained encoder; ``None``: the encoder
            stays frozen and is copied.
    """
    from egopose.data.dataset import Dataset, check_scenes
    from egopose.data.protocols import held_out_subject, training_takes
    from egopose.data.provenance import PROVENANCE_FILE, write_provenance
    from egopose.features.cache import default_encoder_dir
    from egopose.features.cnn import EncoderConfig, load_encoder, save_encoder
    from egopose.models.regressor import (RegressorTrainConfig, crossfit_predictions, save_regressor,
                                          train_regressor)
    from egopose.rl.estimation import guide_from_estimate
    from egopose.rl.guides import save_guides
    from egopose.sim.features import StateLayout

    ds = Dataset(dataset)
    out = Path(out)
    cfg = cfg or RegressorTrainConfig()
    check_scenes(scenes)
    if scratch_width is not None and (end_to_end is None or encoder_dir is not None):
        raise InputError(None, "a scratch encoder is trained end to end and replaces --encoder: give one of them")
    s0 = held_out_subject(ds, held_out)
    takes = training_takes(ds, s0)
    if scratch_width is not None:
        from egopose.models.end_to_end import scratch_encoder

        enc_dir, enc = None, scratch_encoder(EncoderConfig(width=scratch_width), seed=cfg.seed)
    else:
        enc_dir = Path(encoder_dir) if encoder_dir else default_encoder_dir(ds.path)
        enc = load_encoder(enc_dir)
    seqs, views = _training_inputs(ds, takes, scenes, (lambda d, n: _video_psi(d, d.parent.name, n, enc))
                                   if end_to_end is None else (lambda d, n: _video_flow(d, n, enc.flow)))
    fit = None
    if end_to_end is not None:
        from egopose.models.end_to_end import crossfit_fit, train_end_to_end

        fit = crossfit_fit(enc, end_to_end)
    guides, val_curve = crossfit_predictions(seqs, folds, cfg, callback, views, fit)
    best_steps = min(val_curve, key=val_curve.get)
    report = (lambda r: callback({"model": "full", **r})) if callback else None
    full_cfg = dataclasses.replace(cfg, steps=best_steps)
    all_seqs = [(x, z) for (x0, z), more in zip(seqs, views) for x in [x0, *more]]
    if end_to_end is None:
        full = train_regressor(all_seqs, full_cfg, callback=report)
    else:
        new_enc, full = train_end_to_end(all_seqs, enc, full_cfg, end_to_end, callback=report)
    layout = StateLayout((seqs[0][1].shape[1] - 11) // 2)
    mse_cf = float(np.mean([np.mean(((full.z_scaler.encode(z_hat) - full.z_scaler.encode(z)) ** 2).sum(1))
                            for (z_hat, _), (_, z) in zip(guides, seqs)]))
    start = "scratch" if enc_dir is None else str(enc_dir)
    e2e_rec = None if end_to_end is None else {**end_to_end.to_dict(), "start": start,
                                               "start_sha256": enc.weights_sha256}
    out.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out / "encoder") as tmp:
        if end_to_end is None:
            for f in enc_dir.iterdir():
                if f.is_file():
                    shutil.copy2(f, tmp / f.name)
        else:
            save_encoder(tmp, new_enc, {"dataset": str(ds.path), "takes": takes, "held_out": s0, "scenes": scenes,
                                        "end_to_end": e2e_rec})
            parent = [] if enc_dir is None else [enc_dir]
            if all((p / PROVENANCE_FILE).exists() for p in parent):  # an unknown start stays unknown
                write_provenance(tmp, "encoder", ds, takes, parents=parent)
    with atomic_dir(out / "regressor") as tmp:
        save_regressor(tmp, full, {"dataset": str(ds.path), "takes": takes, "held_out": s0, "scenes": scenes,
                                   **({"end_to_end": e2e_rec} if e2e_rec else {})})
        if (out / "encoder" / PROVENANCE_FILE).exists():
            write_provenance(tmp, "regressor", ds, takes, parents=[out / "encoder"])
    save_guides(out / "guides_train.npz", {n: guide_from_estimate(z_hat, phi, layout)
                                           for n, (z_hat, phi) in zip(takes, guides)})
    rec = {"dataset": str(ds.path), "held_out_subject": s0, "training_takes": takes, "family": "lab",
           "scenes": scenes,
           "regressor": {"final_loss": full.history[-1]["loss"], "crossfit_folds": folds, "steps": best_steps,
                         "crossfit_val_curve": val_curve, "crossfit_mse_standardised": mse_cf,
                         **({"end_to_end": e2e_rec} if e2e_rec else {})}}
    write_json(out / MODEL_FILE, rec)
    return rec


#: what one fold of ``egopose train guides`` holds out: a third of every take, one person, or one take
GUIDE_FOLDS = ("piece", "person", "take")


def rewrite_guides(model_dir: str | Path, by: str = "person", align_context: bool = False,
                   callback: Callable[[dict], None] | None = None) -> dict:
    """Rewrite ``MODEL/guides_train.npz`` from copies of F trained with the model's own F recipe (its
    ``regressor.json`` training config, hence its number of steps, no step picked on the predicted frames) on the
    model's own encoder: ``by="person"``: each training take predicted by an F trained on the other people's takes
    (:func:`~egopose.models.regressor.leave_group_out_predictions`, F's outputs as on a new person); ``"take"``:
    on every other take; ``"piece"``: the 3-fold cross-fit of ``train regressor``
    (:func:`~egopose.models.regressor.crossfit_predictions`). ``align_context``: every copy's visual context φ
    mapped into the full F's coordinates (:func:`~egopose.models.regressor.fit_context_map` on the copy's
    training frames): a copy's BiLSTM has its own coordinates, unrelated dimension by dimension to those of the F
    whose φ the policy reads at test time (docs/estimation.md, "Guides from an F that never saw the person").

    F itself, the encoder and the policy stay as they are; ``model.json`` records the scheme under ``"guides"``
    with the standardised MSE of the old and the new guides' states (every dimension, and the pose ones). The old
    guides are replaced (copy the folder first to keep them). A model whose encoder was trained end to end is
    refused: that encoder has seen every training take's video, the held-out people's too."""
    from egopose.data.dataset import Dataset
    from egopose.features.cnn import load_encoder
    from egopose.models.regressor import (crossfit_predictions, leave_group_out_predictions, load_regressor,
                                          train_regressor, validation_dims)
    from egopose.rl.estimation import guide_from_estimate
    from egopose.rl.guides import load_guides, save_guides
    from egopose.sim.features import StateLayout

    model = Path(model_dir)
    if by not in GUIDE_FOLDS:
        raise InputError(None, f"--by must be one of {', '.join(GUIDE_FOLDS)}, not {by!r}")
    meta = read_model_meta(model, required=True)
    ds = Dataset(meta["dataset"])
    check_model_dataset(model, meta, ds)
    full = load_regressor(model / "regressor")
    reg_meta = read_json(model / "regressor" / "regressor.json")
    if reg_meta.get("end_to_end") or meta.get("regressor", {}).get("end_to_end"):
        raise InputError(model / "regressor" / "regressor.json", "F was trained end to end with its encoder, which "
                         "has seen every training take: guides from held-out folds need a frozen encoder")
    takes = list(meta["training_takes"])
    groups = [ds.entry(n)["subject"] if by == "person" else n for n in takes]
    if by != "piece" and len(set(groups)) < 2:
        raise InputError(model / MODEL_FILE, f"one {by} in the training takes ({groups[0]}): nothing to hold out")
    enc = load_encoder(model / "encoder")
    seqs, views = _training_inputs(ds, takes, int(meta.get("scenes", 1)),
                                   lambda d, n: _video_psi(d, d.parent.name, n, enc))
    align_to = full.predict if align_context else None
    if by == "piece":
        def fixed(parts, held, cfg, cb):  # the full F's steps, no step picked on the held-out piece
            f = train_regressor(parts, cfg, callback=cb)
            return f.predict, f.history

        preds, _ = crossfit_predictions(seqs, 3, full.train, callback, views, fixed, align_to=align_to)
    else:
        preds = leave_group_out_predictions(seqs, groups, full.train, callback, views, align_to=align_to)
    dims = validation_dims(seqs[0][1].shape[1], "pose")

    def mse(z_hats) -> dict:
        e = [(full.z_scaler.encode(zh) - full.z_scaler.encode(z)) ** 2 for zh, (_, z) in zip(z_hats, seqs)]
        return {"all": float(np.mean([x.sum(1).mean() for x in e])),
                "pose": float(np.mean([x[:, dims].sum(1).mean() for x in e]))}

    guides_file = model / "guides_train.npz"
    old = None
    if guides_file.exists():
        olds = load_guides(guides_file, takes)
        if all(g.state is not None for g in olds):
            old = mse([g.state for g in olds])
    layout = StateLayout((seqs[0][1].shape[1] - 11) // 2)
    save_guides(guides_file, {n: guide_from_estimate(z_hat, phi, layout) for n, (z_hat, phi) in zip(takes, preds)})
    rec = {"by": by, "align_context": align_context, "folds": 3 if by == "piece" else len(set(groups)),
           "steps": full.train.steps, "seed": full.train.seed,
           "mse_standardised": mse([z for z, _ in preds]), "replaced_mse_standardised": old}
    if by != "piece":
        rec["groups"] = sorted(set(groups))
    meta["guides"] = rec
    write_json(model / MODEL_FILE, meta)
    return rec
