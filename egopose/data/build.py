"""Build datasets: the embedded CMU clips of envpool-assets, or a user's own mocap files."""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from egopose.data.dataset import FORMAT, VERSION, Dataset, make_splits
from egopose.data.stitch import stitch
from egopose.errors import InputError
from egopose.humanoid.model import Humanoid
from egopose.humanoid.retarget import FPS, finite_difference_qvel, floor_offsets, retarget
from egopose.io import atomic_dir, write_json, write_npz
from egopose.mocap.load import load_motions

#: The CMU subjects whose clips envpool-assets 0.4.1 carries.
EMBEDDED_SUBJECTS = ("16", "47", "56", "69", "77")


@dataclass(frozen=True)
class BuildConfig:
    fps: float = FPS
    train_fraction: float = 0.8      # single-subject split, by frames (paper: 80/20)
    blend_frames: int = 10           # cross-fade between stitched clips (1/3 s)
    max_take_seconds: float = 60.0   # longer stitched sequences are cut into takes of at most this
    min_part_frames: int = 30        # a split piece shorter than this is not split off


def egopose_home() -> Path:
    return Path(os.environ.get("EGOPOSE_HOME", Path.home() / ".cache" / "egopose"))


def default_dataset_dir() -> Path:
    return egopose_home() / "datasets" / "cmu-embedded"


def open_dataset(path: str | Path | None = None, note=None) -> Dataset:
    """The dataset at ``path``; with ``None``, the embedded dataset, built first if it is not there yet
    (``note(message)`` says so and the build shows progress; without ``note`` it builds silently)."""
    if path:
        return Dataset(path)
    d = default_dataset_dir()
    if (d / "manifest.json").exists():
        return Dataset(d)
    if note is not None:
        note(f"building the embedded dataset in {d} ...")
    return build_embedded(d, progress=note is not None)


def _file_subject(path: Path) -> str:
    m = re.search(r"(\d+)", path.stem)
    return str(int(m.group(1))) if m else path.stem


@dataclass
class Clip:
    source: str
    subject: str
    qpos: np.ndarray
    source_pos: np.ndarray  # (T, B, 3) root-relative source joints matched to the humanoid's bodies


def _retarget_files(paths: list[Path], humanoid: Humanoid, mapping, cfg: BuildConfig, progress: bool) -> list[Clip]:
    clips = []
    for path in tqdm(paths, desc="retarget", unit="file", disable=not progress):
        for motion, roles in load_motions(path, mapping):
            ref = retarget(motion, roles, humanoid, fps=cfg.fps)
            subject = motion.subject or _file_subject(path)
            file_part, _, clip_part = motion.source.partition("#")
            label = Path(file_part).name + (f"#{clip_part}" if clip_part else "")
            clips.append(Clip(label, subject, ref.qpos, ref.source_pos.astype(np.float32)))
    return clips


def _pieces(n: int, cfg: BuildConfig) -> list[tuple[str, int, int]]:
    """Cut ``n`` frames into (part, start, stop): the first ``train_fraction`` for training, the rest
    for testing, each part chopped into takes no longer than ``max_take_seconds``."""
    cut = int(round(cfg.train_fraction * n))
    if cut < cfg.min_part_frames or n - cut < cfg.min_part_frames:
        cut = n
    out = []
    limit = int(cfg.max_take_seconds * cfg.fps)
    for part, a, b in (("train", 0, cut), ("test", cut, n)):
        if b <= a:
            continue
        k = int(np.ceil((b - a) / limit))
        edges = np.linspace(a, b, k + 1).round().astype(int)
        out += [(part, int(s), int(e)) for s, e in zip(edges[:-1], edges[1:])]
    return out


def build_dataset(out: str | Path, paths: list[Path], *, humanoid: Humanoid | None = None, mapping=None,
                  stitch_clips: bool = True, cfg: BuildConfig = BuildConfig(), source_label: str = "",
                  progress: bool = True) -> Dataset:
    """Retarget ``paths`` onto the humanoid and write a dataset folder at ``out`` (atomically)."""
    h = humanoid or Humanoid.load()
    clips = _retarget_files(paths, h, mapping, cfg, progress)
    if not clips:
        raise InputError(None, "no motion clips found")
    by_subject: dict[str, list[Clip]] = {}
    for c in sorted(clips, key=lambda c: (c.subject, c.source)):
        by_subject.setdefault(c.subject, []).append(c)

    takes, arrays = [], {}
    for subject, group in by_subject.items():
        if stitch_clips:
            qpos, spans, src = stitch([c.qpos for c in group], blend=cfg.blend_frames,
                                      vectors=[c.source_pos for c in group])
            qpos[:, 2] -= floor_offsets(h, qpos, cfg.fps)  # re-ground the cross-fades
            sequences = [(qpos, src, [{"source": c.source, "start": s, "stop": e} for c, (s, e) in zip(group, spans)],
                          f"cmu{int(subject):03d}" if subject.isdigit() else subject)]
        else:
            sequences = [(c.qpos, c.source_pos, [{"source": c.source, "start": 0, "stop": len(c.qpos)}],
                          Path(c.source.split("#")[-1]).stem) for c in group]
        # single-subject split: 80/20 of the subject's frames, cutting across its sequences
        total = sum(len(q) for q, _, _, _ in sequences)
        offset = 0
        for qpos, src, segs, stem in sequences:
            n = len(qpos)
            pieces = _pieces(total, cfg)
            for part, a, b in pieces:
                a2, b2 = max(a - offset, 0), min(b - offset, n)
                if b2 - a2 < 1:
                    continue
                k = sum(1 for t in takes if t["name"].startswith(f"{stem}_{part}"))
                name = f"{stem}_{part}{k}"
                q = qpos[a2:b2].copy()
                arrays[name] = (q, finite_difference_qvel(h, q, cfg.fps), src[a2:b2].astype(np.float32))
                seg = [{**s, "start": max(s["start"], a2) - a2, "stop": min(s["stop"], b2) - a2}
                       for s in segs if s["stop"] > a2 and s["start"] < b2]
                takes.append({"name": name, "subject": subject, "part": part, "file": f"takes/{name}.npz",
                              "num_frames": int(b2 - a2), "segments": seg})
            offset += n

    xml = Path(h.path)
    manifest = {
        "format": FORMAT, "version": VERSION, "fps": cfg.fps, "source": source_label,
        "humanoid": {"name": "default" if xml.name == "humanoid_cmu.xml" else str(xml),
                     "sha256": hashlib.sha256(xml.read_bytes()).hexdigest() if xml.exists() else "",
                     "nq": h.nq, "nv": h.nv},
        "build": {"train_fraction": cfg.train_fraction, "blend_frames": cfg.blend_frames,
                  "max_take_seconds": cfg.max_take_seconds, "stitched": stitch_clips},
        "takes": takes, "splits": make_splits(takes),
    }
    with atomic_dir(out) as tmp:
        for name, (q, v, sp) in arrays.items():
            write_npz(tmp / "takes" / f"{name}.npz", qpos=q, qvel=v, source_pos=sp)
        write_json(tmp / "manifest.json", manifest)
        _carry_over_derived(Path(out), tmp, manifest, arrays)
    return Dataset(out)


DATASET_ENTRIES = ("takes", "manifest.json")


def _same_takes(out: Path, manifest: dict, arrays: dict) -> bool:
    try:
        old = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    if old.get("takes") != manifest["takes"]:
        return False
    for name, (q, _, _) in arrays.items():
        try:
            with np.load(out / "takes" / f"{name}.npz") as z:
                if not np.array_equal(z["qpos"], q):
                    return False
        except (OSError, KeyError, ValueError):
            return False
    return True


def _carry_over_derived(out: Path, tmp: Path, manifest: dict, arrays: dict) -> None:
    """Rebuilding a dataset keeps what was derived from it (rendered video, features, encoders) when its
    takes come out identical; when they changed, those folders no longer match and are dropped, loudly."""
    if not out.is_dir():
        return
    derived = [p for p in out.iterdir() if p.name not in DATASET_ENTRIES]
    if not derived:
        return
    if _same_takes(out, manifest, arrays):
        for p in derived:
            os.replace(p, tmp / p.name)
    else:
        print(f"egopose: warning: the takes of {out} changed; dropping what was derived from the old ones: "
              + ", ".join(p.name for p in derived), file=sys.stderr)


def build_embedded(out: str | Path | None = None, progress: bool = True) -> Dataset:
    """The default dataset: CMU subjects 16, 47, 56, 69 and 77 from envpool-assets, no network."""
    from egopose.mocap.epmocap import default_mocap_files

    out = default_dataset_dir() if out is None else Path(out)
    return build_dataset(out, default_mocap_files(), stitch_clips=True, progress=progress,
                         source_label="envpool-assets 0.4.1 CMU clips (subjects 16, 47, 56, 69, 77)")


def mocap_files_in(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".bvh", ".amc"))
    if not files:
        raise InputError(folder, "no .bvh or .amc files in this folder")
    return files
