"""Precomputed visual features ψ per take, cached by content (paper Sec. 4.4: "we precompute ψ_t").

Video layout (written by :mod:`egopose.video`)::

    DATASET/video/<family>/<take>/ego.npy          (T, H, W, 3) uint8, 30 fps, + meta.json
                                  flow_<k>.npy     normalised flow (T, H, W, 2) float16 (+ .json sidecar)
                                  psi_<k>.npy      ψ (T, 128) float32 (+ .json sidecar)

``psi_<k>``: ``k`` hashes the flow config, the encoder config and the sha256 of the encoder's weights
file, so a new config or new weights always get a new file; the sidecar records the sha256 of the
``ego.npy`` it was computed from, and a mismatch (re-rendered frames) recomputes it in place.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from egopose.data.dataset import check_scenes, scene_family, video_root
from egopose.errors import InputError
from egopose.features.cnn import (EncoderConfig, EncoderTrainConfig, TrainedEncoder, evaluate, flow_to_tensor,
                                  load_encoder, motion_targets, save_encoder, train_encoder)
from egopose.features.flow import (FRAMES_FILE, FlowConfig, cached_array, compute_flow, file_sha256, flow_for_take,
                                   flow_path, load_frames)

PSI_CACHE_VERSION = 1
FAMILIES = ("lab", "wild")


def default_encoder_dir(dataset: str | Path) -> Path:
    """Where ``egopose features`` looks for the encoder when none is named."""
    return Path(dataset) / "features" / "encoder"


def psi_key(flow_cfg: FlowConfig, encoder: TrainedEncoder) -> str:
    """Hash of (flow config, encoder config, encoder weights sha256). Shape: 12 hex digits."""
    if encoder.weights_sha256 is None:
        raise ValueError("encoder has no weights file: save it with save_encoder first")
    blob = json.dumps({"v": PSI_CACHE_VERSION, "flow": flow_cfg.to_dict(), "encoder": encoder.config.to_dict(),
                       "weights": encoder.weights_sha256}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def encode(encoder: torch.nn.Module, flow: np.ndarray, batch_size: int = 64) -> np.ndarray:
    """ψ of normalised flow (T, H, W, 2) -> (T, feature_dim) float32; eval mode, no grad, in batches."""
    encoder.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(flow), batch_size):
            out.append(encoder(flow_to_tensor(flow[i:i + batch_size])).numpy())
    return np.concatenate(out).astype(np.float32)


def frames_psi(frames: np.ndarray, encoders, path=None, progress: bool = False) -> list[np.ndarray]:
    """ψ of egocentric frames (T, H, W, 3) uint8 with each of ``encoders`` (:class:`TrainedEncoder`), the optical
    flow computed once per distinct flow config. -> [(T, feature_dim) float32 per encoder]"""
    flows: dict[str, np.ndarray] = {}
    out = []
    for enc in encoders:
        key = json.dumps(enc.flow.to_dict(), sort_keys=True)
        if key not in flows:
            flows[key] = compute_flow(np.asarray(frames), enc.flow, path=path, progress=progress)
        out.append(encode(enc.encoder, flows[key]))
    return out


def _as_encoder(encoder: str | Path | TrainedEncoder) -> TrainedEncoder:
    return encoder if isinstance(encoder, TrainedEncoder) else load_encoder(encoder)


def features_for_take(take_dir: str | Path, encoder: str | Path | TrainedEncoder,
                      flow_cfg: FlowConfig | None = None, *, batch_size: int = 64, keep_flow: bool = True,
                      progress: bool = False) -> np.ndarray:
    """ψ for every frame of a take, computed once and cached as ``psi_<key>.npy`` beside ``ego.npy``.

    Args:
        take_dir: folder holding ``ego.npy``.
        encoder: a folder written by :func:`save_encoder`, or a loaded encoder.
        flow_cfg: defaults to the flow config the encoder was trained with.
        keep_flow: also cache the flow (``flow_<key>.npy``, 64 KB a frame at 128 px: what encoder training
            reads); ``False`` computes it in memory only.
    Returns:
        (T, 128) float32; row 0 is ψ of the all-zero flow of the first frame.
    """
    take_dir = Path(take_dir)
    enc = _as_encoder(encoder)
    flow_cfg = enc.flow if flow_cfg is None else flow_cfg
    load_frames(take_dir)  # validates
    sha = file_sha256(take_dir / FRAMES_FILE)
    out = take_dir / f"psi_{psi_key(flow_cfg, enc)}.npy"

    def compute():
        if keep_flow:
            flow = flow_for_take(take_dir, flow_cfg, mmap=True, progress=progress)
        else:
            flow = compute_flow(np.asarray(load_frames(take_dir)), flow_cfg, progress=progress)
        return encode(enc.encoder, flow, batch_size)

    return np.asarray(cached_array(out, sha, compute), np.float32)


# ---- datasets ----------------------------------------------------------------------------------------
def take_dirs(dataset: str | Path, family: str | None = None, scenes: int = 1) -> list[Path]:
    """Take folders with an ``ego.npy`` under ``DATASET/video/<family>/`` (all families when ``None``) and,
    with ``scenes`` > 1, under the family's extra scene folders ``<family>-1/`` ... (:func:`scene_family`)."""
    root = video_root(dataset)
    if family is not None and family not in FAMILIES:
        raise InputError(None, f"family must be one of {', '.join(FAMILIES)}, not {family!r}")
    fams = [scene_family(f, k) for f in ([family] if family else FAMILIES) for k in range(check_scenes(scenes))]
    dirs = [d for f in fams if (root / f).is_dir() for d in sorted((root / f).iterdir()) if (d / FRAMES_FILE).exists()]
    if not dirs:
        raise InputError(root, "no egocentric videos (DATASET/video/<family>/<take>/ego.npy); render them first")
    return dirs


def features_for_dataset(dataset: str | Path, encoder_dir: str | Path | None = None, family: str | None = None,
                         flow_cfg: FlowConfig | None = None, progress: bool = False, scenes: int = 1,
                         flow_only: bool = False, workers: int = 1) -> dict[str, Path]:
    """:func:`features_for_take` for every take with video (``scenes``: see :func:`take_dirs`). Returns
    ``family/take`` -> ψ file. ``flow_only``: the flow cache only (what end-to-end training reads), with
    ``flow_cfg``, else the encoder's flow config when ``encoder_dir`` is given, else the default; no encoder
    needed. Returns ``family/take`` -> flow file then. ``workers`` > 1: takes in that many processes, one
    torch thread each (the caches are per take and written atomically, so the result is the same file for
    file, and a killed run resumes from the takes already cached)."""
    dirs = take_dirs(dataset, family, scenes)
    if flow_only:
        cfg = flow_cfg or (load_encoder(encoder_dir).flow if encoder_dir is not None else FlowConfig())
        _each_take(_flow_job, [(str(d), cfg) for d in dirs], workers, "flow", progress)
        return {f"{d.parent.name}/{d.name}": flow_path(d, cfg) for d in dirs}
    files = features_for_dirs(dirs, default_encoder_dir(dataset) if encoder_dir is None else encoder_dir, flow_cfg,
                              workers=workers, progress=progress)
    return {f"{d.parent.name}/{d.name}": f for d, f in zip(dirs, files)}


def features_for_dirs(dirs: list[Path], encoder_dir: str | Path, flow_cfg: FlowConfig | None = None, *,
                      workers: int = 1, progress: bool = False) -> list[Path]:
    """:func:`features_for_take` for each take folder of ``dirs`` with the encoder saved in ``encoder_dir``
    (``workers`` > 1: in that many processes, one torch thread each). Returns the ψ files, in order."""
    enc = load_encoder(encoder_dir)
    cfg = enc.flow if flow_cfg is None else flow_cfg
    if workers > 1:
        _each_take(_features_job, [(str(d), str(encoder_dir), cfg) for d in dirs], workers, "features", progress)
    else:
        for d in tqdm(dirs, desc="features", unit="take", disable=not progress):
            features_for_take(d, enc, cfg)
    return [Path(d) / f"psi_{psi_key(cfg, enc)}.npy" for d in dirs]


def _one_thread() -> None:  # in a worker process: the pool, not the libraries, spreads the work over the cores
    import cv2

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def _flow_job(args) -> None:
    take_dir, cfg = args
    flow_for_take(take_dir, cfg, mmap=True)


def _features_job(args) -> None:  # the encoder loaded once per worker process
    take_dir, enc_dir, cfg = args
    if _WORKER_ENCODER.get(enc_dir) is None:
        _WORKER_ENCODER.clear()
        _WORKER_ENCODER[enc_dir] = load_encoder(enc_dir)
    features_for_take(take_dir, _WORKER_ENCODER[enc_dir], cfg)


_WORKER_ENCODER: dict[str, TrainedEncoder] = {}


def _each_take(job: Callable, args: list, workers: int, desc: str, progress: bool) -> None:
    """Run ``job`` on every item of ``args`` in this process (``workers`` <= 1) or in a spawned pool."""
    bar = tqdm(total=len(args), desc=desc, unit="take", disable=not progress)
    try:
        if workers <= 1:
            for a in args:
                job(a)
                bar.update()
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_one_thread) as ex:
            for _ in ex.map(job, args):
                bar.update()
    finally:
        bar.close()


def _split_names(dataset) -> tuple[set[str], set[str]]:
    """Union over subjects of the single-subject train and test takes."""
    train, test = set(), set()
    for sp in dataset.manifest.get("splits", {}).get("single_subject", {}).values():
        train |= set(sp.get("train", []))
        test |= set(sp.get("test", []))
    return train, test


def train_encoder_for_dataset(dataset: str | Path, out: str | Path, family: str | None = "lab",
                              enc_cfg: EncoderConfig = EncoderConfig(), cfg: EncoderTrainConfig = EncoderTrainConfig(),
                              flow_cfg: FlowConfig = FlowConfig(), humanoid=None,
                              callback: Callable[[dict], None] | None = None, progress: bool = False,
                              train_takes: list[str] | None = None, scenes: int = 1) -> TrainedEncoder:
    """Pretext-train an encoder on a dataset's rendered takes and save it to ``out``.

    Trains on the single-subject *train* takes that have video (and reference motion), validates on
    the *test* ones (never trained on), so later evaluation on test takes stays clean. ``train_takes``
    narrows training to those takes (e.g. leaving a held-out subject out entirely). ``scenes`` > 1 pools
    the first ``scenes`` scenes of every train take (:func:`~egopose.data.protocols.video_pool`; a missing
    one is an error) and validates on scene 0 of the test takes.
    """
    from egopose.data.dataset import Dataset
    from egopose.data.protocols import video_pool
    from egopose.humanoid.model import Humanoid

    check_scenes(scenes)
    ds = Dataset(dataset)
    humanoid = Humanoid.load() if humanoid is None else humanoid
    train_names, test_names = _split_names(ds)
    if train_takes is not None:
        train_names = set(train_takes)
        test_names = {n for n in test_names if ds.entry(n)["subject"] in {ds.entry(t)["subject"] for t in train_names}}
    known = set(ds.take_names)
    clips: dict[str, list] = {"train": [], "test": []}
    for d in tqdm(take_dirs(dataset, family), desc="flow", unit="take", disable=not progress):
        if d.name not in known:
            continue  # e.g. a user's video without reference motion
        part = "train" if d.name in train_names else "test" if d.name in test_names else None
        if part is None:
            continue
        take = ds.take(d.name)
        targets = motion_targets(humanoid, take.qpos, ds.fps)
        pool = video_pool(ds, [d.name] if part == "train" else [], [d.name] if part == "test" else [], scenes,
                          d.parent.name)
        for v in pool[d.name]:
            flow = flow_for_take(v, flow_cfg, mmap=True)
            if len(flow) != take.num_frames:
                raise InputError(v / FRAMES_FILE, f"{len(flow)} frames but the take has {take.num_frames} poses")
            clips[part].append((flow, targets))
    if not clips["train"]:
        raise InputError(ds.video_root, "no rendered train takes with reference motion to train on")
    trained = train_encoder(clips["train"], flow_cfg, enc_cfg, cfg, clips["test"], callback, progress)
    extra = {"dataset": str(Path(dataset).resolve()), "family": family, "scenes": scenes,
             "takes": {"train": len(clips["train"]), "test": len(clips["test"])}}
    if clips["test"]:
        extra["val"] = evaluate(trained, clips["test"])
    save_encoder(out, trained, extra)
    return trained
