"""PathPose (paper Sec. 4.2): a chain CRF over retrieved candidate poses, after Jiang & Grauman (CVPR 2017).

The paper compares against "an adaptation of a CRF-based method [17]" that does not use static scene cues (its
training data is mocap). Jiang & Grauman estimate a wearer's pose from the egocentric camera's motion by
retrieving candidate poses from training data and choosing one per frame with a temporal CRF. Here:

1. **Motion descriptor** d_t (:func:`motion_descriptors`): the standardised ψ of the frames t + o for the
   offsets o of :attr:`PathPoseConfig.offsets` (edge frames repeated), stacked and projected on the training
   descriptors' first :attr:`~PathPoseConfig.pca_dim` principal axes. ψ is the flow CNN's feature, so the
   descriptor sees the camera's motion around t, not the scene.
2. **Candidates**: the K training frames nearest to d_t (Euclidean), the labels of frame t's CRF node.
3. **Energy** (:func:`path_energy`) of a choice c_{1:T}, one candidate per frame:
   E = Σ_t u_t(c_t) + λ Σ_t p(c_t, c_{t+1}), with the unary u_t(i) = ‖d_t − d_i‖² / s_d (how well the training
   frame's motion matches) and the pairwise p(i, j) = ‖pose_j − pose_{succ(i)}‖² / s_p (how far candidate j is
   from where the training motion went after i: succ(i) is the frame after i in its take, so following one
   training take costs nothing). s_d and s_p are the mean squared distances of random training pairs, so λ
   (:attr:`~PathPoseConfig.smoothness`) is unitless. pose = the de-headed root orientation and the hinge angles.
4. **Decoding** (:func:`crf_decode`): the exact minimum by Viterbi, O(T K²).

The chosen frames' states z (T, S) are the estimate; the root is integrated from their velocities as PoseReg
does (:func:`~egopose.models.regressor.integrate_states`). K and λ are chosen by leave-takes-out validation on
the training takes (:func:`select_config`; by person where the takes' people differ), never on a protocol.

Files (this module owns them): ``DIR/pathpose.json`` (format, config, the encoder's sha256 the ψ came from,
dataset, takes, the validation table, the bank file's sha256) and ``DIR/pathpose.safetensors`` (the bank:
standardisation, projection, descriptors, states, successors).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from egopose.errors import InputError
from egopose.io import atomic_dir, read_json, read_tensors, reading, sha256_hex, write_bytes, write_json
from egopose.sim.features import StateLayout

FORMAT = "egopose-pathpose-1"
CONFIG_FILE = "pathpose.json"
BANK_FILE = "pathpose.safetensors"


@dataclass(frozen=True)
class PathPoseConfig:
    offsets: tuple[int, ...] = (-10, -5, 0, 5, 10)  # frames of ψ around t in d_t (±10: the streaming look-ahead)
    pca_dim: int = 64          # descriptor dimensions kept
    candidates: int = 32       # K: retrieved training frames per test frame
    smoothness: float = 1.0    # λ: weight of the pairwise (dynamics) term

    def __post_init__(self):
        if not self.offsets:
            raise ValueError("offsets must not be empty")
        if self.pca_dim < 1 or self.candidates < 1:
            raise ValueError(f"pca_dim and candidates must be >= 1, not {self.pca_dim}, {self.candidates}")
        if not self.smoothness >= 0:
            raise ValueError(f"smoothness must be >= 0, not {self.smoothness}")

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "offsets": list(self.offsets)}


Sequence_ = tuple[np.ndarray, np.ndarray]  # (ψ (T, F), z (T, S)) of one take


def pose_part(z: np.ndarray) -> np.ndarray:
    """The rows of a state that the pairwise term compares: de-headed root quaternion and hinge angles.
    (..., S) -> (..., 4 + H)"""
    layout = StateLayout((z.shape[-1] - 11) // 2)
    return np.concatenate([z[..., layout.root_quat], z[..., layout.hinge_pos]], axis=-1)


def motion_descriptors(psi_std: np.ndarray, offsets: Sequence[int]) -> np.ndarray:
    """ψ (already standardised) of the frames t + o, o in ``offsets``, stacked per frame; frames outside the
    take repeat its first or last. (T, F) -> (T, len(offsets) · F)"""
    T = len(psi_std)
    idx = np.clip(np.arange(T)[:, None] + np.asarray(offsets)[None, :], 0, T - 1)
    return psi_std[idx].reshape(T, -1)


def crf_decode(unary: np.ndarray, pairwise) -> np.ndarray:
    """The labels c_{1:T} minimising Σ_t unary[t, c_t] + Σ_t pairwise[t, c_t, c_{t+1}] (Viterbi, exact).
    unary (T, K), pairwise (T − 1, K, K), or a function t -> (K, K) (computed step by step: O(K²) memory)
    -> (T,) int"""
    T, K = unary.shape
    if callable(pairwise):
        pair = pairwise
    else:
        if pairwise.shape != (max(T - 1, 0), K, K):
            raise ValueError(f"pairwise must be ({T - 1}, {K}, {K}), got {pairwise.shape}")
        pair = pairwise.__getitem__
    cost = unary[0].copy()
    back = np.empty((max(T - 1, 0), K), dtype=np.int64)
    for t in range(T - 1):
        total = cost[:, None] + pair(t)              # (from, to)
        back[t] = np.argmin(total, axis=0)
        cost = total[back[t], np.arange(K)] + unary[t + 1]
    path = np.empty(T, dtype=np.int64)
    path[-1] = int(np.argmin(cost))
    for t in range(T - 2, -1, -1):
        path[t] = back[t, path[t + 1]]
    return path


def path_energy(unary: np.ndarray, pairwise, path: np.ndarray) -> float:
    """E of one labelling (what :func:`crf_decode` minimises). (T, K), (T − 1, K, K) or t -> (K, K), (T,) -> float"""
    pair = pairwise if callable(pairwise) else pairwise.__getitem__
    return float(unary[np.arange(len(path)), path].sum() + sum(pair(t)[path[t], path[t + 1]] for t in range(len(path) - 1)))


@dataclass
class PathPoseBank:
    """The training frames PathPose retrieves from, with what turns ψ into descriptors."""

    cfg: PathPoseConfig
    psi_mean: np.ndarray      # (F,)
    psi_std: np.ndarray       # (F,)
    desc_mean: np.ndarray     # (D,) mean of the stacked descriptors, D = len(offsets) · F
    proj: np.ndarray          # (D, P) principal axes
    desc: np.ndarray          # (N, P) training descriptors
    states: np.ndarray        # (N, S) training states z
    succ: np.ndarray          # (N,) int: the next frame of the same take (the last frame: itself)
    unary_scale: float        # s_d
    pair_scale: float         # s_p
    meta: dict = field(default_factory=dict)

    def describe(self, psi: np.ndarray) -> np.ndarray:
        """Projected motion descriptors of one take. ψ (T, F) -> (T, P)"""
        if psi.ndim != 2 or psi.shape[1] != len(self.psi_mean):
            raise ValueError(f"psi must be (T, {len(self.psi_mean)}), got {psi.shape}")
        d = motion_descriptors((psi - self.psi_mean) / self.psi_std, self.cfg.offsets)
        return (d - self.desc_mean) @ self.proj

    def candidates(self, desc: np.ndarray, k: int | None = None, exclude: np.ndarray | None = None,
                   chunk: int = 512) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest training frames of each descriptor and their unary costs, nearest first;
        ``exclude`` (N,) bool masks training frames out. (T, P) -> idx (T, k) int, unary (T, k)"""
        k = min(k or self.cfg.candidates, len(self.desc) - (0 if exclude is None else int(exclude.sum())))
        if k < 1:
            raise ValueError("no training frames to retrieve from")
        sq = (self.desc ** 2).sum(1)
        idx = np.empty((len(desc), k), dtype=np.int64)
        dist = np.empty((len(desc), k))
        for a in range(0, len(desc), chunk):
            q = desc[a:a + chunk]
            d2 = np.maximum((q ** 2).sum(1)[:, None] - 2.0 * q @ self.desc.T + sq[None], 0.0)
            if exclude is not None:
                d2[:, exclude] = np.inf
            part = np.argpartition(d2, k - 1, axis=1)[:, :k]
            pd = np.take_along_axis(d2, part, 1)
            order = np.argsort(pd, axis=1, kind="stable")
            idx[a:a + chunk] = np.take_along_axis(part, order, 1)
            dist[a:a + chunk] = np.take_along_axis(pd, order, 1)
        return idx, dist / self.unary_scale

    def pairwise(self, idx: np.ndarray, scale: float = 1.0):
        """``scale`` × p(i, j) between the candidates of frames t and t + 1, as a function t -> (K, K) (what
        :func:`crf_decode` takes). idx (T, K)"""
        pose = pose_part(self.states)
        sq = (pose ** 2).sum(1)
        w = scale / self.pair_scale

        def step(t: int) -> np.ndarray:
            a, b = self.succ[idx[t]], idx[t + 1]      # where the training motion went after i; the candidates j
            d2 = sq[a][:, None] + sq[b][None, :] - 2.0 * pose[a] @ pose[b].T
            return w * np.maximum(d2, 0.0)

        return step

    def predict(self, psi: np.ndarray, cfg: PathPoseConfig | None = None,
                exclude: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """PathPose on one take. ψ (T, F) -> (z (T, S): the chosen training frames' states, their indices (T,))"""
        cfg = cfg or self.cfg
        idx, unary = self.candidates(self.describe(psi), cfg.candidates, exclude)
        path = crf_decode(unary, self.pairwise(idx, cfg.smoothness))
        chosen = idx[np.arange(len(idx)), path]
        return self.states[chosen].copy(), chosen


def _mean_pair_sq(x: np.ndarray, rng: np.random.Generator, n: int = 4096) -> float:
    a, b = rng.integers(0, len(x), n), rng.integers(0, len(x), n)
    return float(max(((x[a] - x[b]) ** 2).sum(1).mean(), 1e-12))


def fit_bank(seqs: Sequence[Sequence_], cfg: PathPoseConfig = PathPoseConfig(), seed: int = 0,
             meta: dict | None = None) -> PathPoseBank:
    """The bank of every frame of the training takes (ψ (T, F), z (T, S)) each."""
    if not seqs:
        raise ValueError("no training takes")
    psi_all = np.concatenate([p for p, _ in seqs]).astype(np.float64)
    psi_mean, psi_std = psi_all.mean(0), np.maximum(psi_all.std(0), 1e-6)
    raw = np.concatenate([motion_descriptors((p - psi_mean) / psi_std, cfg.offsets) for p, _ in seqs])
    desc_mean = raw.mean(0)
    _, _, vt = np.linalg.svd(raw - desc_mean, full_matrices=False)
    proj = vt[:min(cfg.pca_dim, vt.shape[0])].T
    desc = (raw - desc_mean) @ proj
    states = np.concatenate([z for _, z in seqs]).astype(np.float64)
    starts = np.cumsum([0] + [len(z) for _, z in seqs])
    succ = np.arange(len(states)) + 1
    succ[starts[1:] - 1] = starts[1:] - 1
    rng = np.random.default_rng(seed)
    return PathPoseBank(cfg, psi_mean, psi_std, desc_mean, proj, desc, states, succ,
                        _mean_pair_sq(desc, rng), _mean_pair_sq(pose_part(states), rng), dict(meta or {}))


def take_groups(names: Sequence[str], people: Sequence[str], folds: int = 4) -> list[list[int]]:
    """Validation folds over takes: one per person where there are at most ``folds`` people, else the people
    dealt round-robin (sorted) into ``folds`` groups; one person's takes are never split. -> lists of take
    indices"""
    persons = sorted(set(people))
    if len(persons) < 2:  # one person: the takes themselves
        return [[i] for i in range(len(names))][:folds] if len(names) > 1 else []
    groups = [[] for _ in range(min(folds, len(persons)))]
    for j, p in enumerate(persons):
        groups[j % len(groups)].extend(i for i, q in enumerate(people) if q == p)
    return groups


def select_config(seqs: Sequence[Sequence_], people: Sequence[str], names: Sequence[str], frame_errors,
                  cfg: PathPoseConfig = PathPoseConfig(), candidates: Sequence[int] = (32, 64, 128, 256),
                  smoothness: Sequence[float] = (0.0, 3.0, 10.0, 30.0, 100.0),
                  seed: int = 0) -> tuple[PathPoseConfig, list[dict]]:
    """K and λ by leave-takes-out validation (:func:`take_groups`): for each fold the bank of the other takes
    retrieves for the fold's takes, scored by ``frame_errors(i, z_hat) -> (T,)`` (take i's per-frame error of
    the estimate z_hat: the caller's metric, E_pose of the integrated estimate in ``egopose train pathpose``),
    averaged over all frames. Returns the best config and the table (one row per K, λ)."""
    groups = take_groups(names, people)
    if not groups:
        return cfg, []
    errs = {(k, lam): [] for k in candidates for lam in smoothness}
    for g in groups:
        rest = [s for i, s in enumerate(seqs) if i not in g]
        bank = fit_bank(rest, cfg, seed)
        for i in g:
            desc = bank.describe(seqs[i][0])
            for k in candidates:
                idx, unary = bank.candidates(desc, k)
                for lam in smoothness:
                    path = crf_decode(unary, bank.pairwise(idx, lam))
                    errs[(k, lam)].append(np.asarray(frame_errors(i, bank.states[idx[np.arange(len(idx)), path]])))
    table = [{"candidates": k, "smoothness": lam, "E_pose": float(np.concatenate(v).mean())}
             for (k, lam), v in errs.items()]
    best = min(table, key=lambda r: r["E_pose"])
    return dataclasses.replace(cfg, candidates=best["candidates"], smoothness=best["smoothness"]), table


# ---- files ------------------------------------------------------------------------------------------------
_ARRAYS = ("psi_mean", "psi_std", "desc_mean", "proj", "desc", "states", "succ")


def save_pathpose(directory: str | Path, bank: PathPoseBank) -> Path:
    """Write ``DIR/pathpose.json`` and ``DIR/pathpose.npz`` together (atomically, the folder at once)."""
    from safetensors.numpy import save

    directory = Path(directory)
    data = save({k: np.ascontiguousarray(getattr(bank, k), np.int64 if k == "succ" else np.float32) for k in _ARRAYS})
    with atomic_dir(directory) as tmp:
        write_bytes(tmp / BANK_FILE, data)
        write_json(tmp / CONFIG_FILE, {**bank.meta, "format": FORMAT, "config": bank.cfg.to_dict(),
                                       "unary_scale": bank.unary_scale, "pair_scale": bank.pair_scale,
                                       "frames": int(len(bank.states)), "bank_sha256": sha256_hex(data)})
    return directory


def load_pathpose(directory: str | Path) -> PathPoseBank:
    """A saved bank; a missing, damaged or foreign folder is an :class:`InputError` naming the file."""
    directory = Path(directory)
    cfg_file, bank_file = directory / CONFIG_FILE, directory / BANK_FILE
    meta = read_json(cfg_file)
    with reading(cfg_file, "not a PathPose model"):
        if meta.get("format") != FORMAT:
            raise ValueError(f"format {meta.get('format')!r}, expected {FORMAT!r}")
        c = meta.pop("config")
        cfg = PathPoseConfig(offsets=tuple(int(o) for o in c["offsets"]), pca_dim=int(c["pca_dim"]),
                             candidates=int(c["candidates"]), smoothness=float(c["smoothness"]))
        scales = float(meta.pop("unary_scale")), float(meta.pop("pair_scale"))
        sha = str(meta.pop("bank_sha256"))
    arr = read_tensors(bank_file, "numpy", sha256=sha)
    with reading(bank_file, "not a PathPose bank"):
        a = {k: arr[k] for k in _ARRAYS}
        n, f = len(a["states"]), len(a["psi_mean"])
        shapes_ok = (a["psi_std"].shape == (f,) and a["desc_mean"].shape == (f * len(cfg.offsets),)
                     and a["proj"].shape[0] == f * len(cfg.offsets) and a["desc"].shape == (n, a["proj"].shape[1])
                     and a["succ"].shape == (n,) and a["states"].ndim == 2 and n > 0)
        if not shapes_ok:
            raise ValueError("array shapes do not fit together")
        if a["succ"].min() < 0 or a["succ"].max() >= n:
            raise ValueError("successor index out of range")
    a = {k: (v.astype(np.int64) if k == "succ" else v.astype(np.float64)) for k, v in a.items()}
    meta.pop("frames", None)
    return PathPoseBank(cfg, *(a[k] for k in _ARRAYS), *scales, meta)


def check_encoder(bank: PathPoseBank, encoder_sha256: str, where: str | Path) -> None:
    """A bank retrieves by ψ of one encoder: an :class:`InputError` naming ``where`` if ``encoder_sha256`` (the
    estimation model's) is another."""
    if bank.meta.get("encoder_sha256") != encoder_sha256:
        raise InputError(Path(where) / CONFIG_FILE,
                         f"built on the ψ of encoder {str(bank.meta.get('encoder_sha256'))[:12]}…, but the estimation "
                         f"model reads encoder {encoder_sha256[:12]}…; rebuild it with 'egopose train pathpose --encoder "
                         "<the model>/encoder'")
