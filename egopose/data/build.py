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

from egopose.data.clips import (Clip, FileResult, mapping_candidates, mocap_files, retarget_files, subjects_for,
                                summary_table)
from egopose.data.dataset import FORMAT, VERSION, Dataset, make_splits
from egopose.data.stitch import stitch
from egopose.errors import InputError
from egopose.humanoid.model import Humanoid
from egopose.humanoid.retarget import FPS, finite_difference_qvel, floor_offsets
from egopose.io import atomic_dir, read_npz, write_json, write_npz, write_text

#: The CMU subjects whose clips envpool-assets 0.4.1 carries.
EMBEDDED_SUBJECTS = ("16", "47", "56", "69", "77")


@dataclass(frozen=True)
class BuildConfig:
    fps: float = FPS
    train_fraction: float = 0.8      # single-subject split, by frames (paper: 80/20)
    blend_frames: int = 10           # cross-fade between stitched clips (1/3 s)
    max_take_seconds: float = 60.0   # longer stitched sequences are cut into takes of at most this
    min_part_frames: int = 30        # a split piece shorter than this is not split off
    level_feet: bool = False         # stance soles levelled per clip (humanoid.retarget.level_stance_feet)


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


def _pieces(n: int, cfg: BuildConfig) -> list[tuple[str, int, int]]:
    """Cut ``n`` frames into (part, start, stop): the first ``train_fraction`` for training, the rest
    for testing, each part chopped into takes no longer than ``max_take_seconds``."""
    cut = int(round(cfg.train_fraction * n))
    if cut < cfg.min_part_frames or n - cut < cfg.min_part_frames:
        cut = n
    out = []
    for part, a, b in (("train", 0, cut), ("test", cut, n)):
        out += [(part, s, e) for s, e in _chop(a, b, cfg)]
    return out


def _chop(a: int, b: int, cfg: BuildConfig) -> list[tuple[int, int]]:
    """Frames ``a:b`` as takes of at most ``max_take_seconds``, of equal length."""
    if b <= a:
        return []
    k = int(np.ceil((b - a) / int(cfg.max_take_seconds * cfg.fps)))
    edges = np.linspace(a, b, k + 1).round().astype(int)
    return [(int(s), int(e)) for s, e in zip(edges[:-1], edges[1:])]


#: A subject with at least this many unstitched clips is split 80/20 by clips (:func:`clip_parts`); one with
#: fewer by frames, across its clips in order (so that a person with 3 long clips still has a test part).
MIN_CLIPS_TO_SPLIT_BY_CLIP = 5


def clip_parts(n_clips: int, cfg: BuildConfig) -> list[str]:
    """Single-subject split of a subject's unstitched clips (sorted by name): every clip whose running
    share of test clips falls behind ``1 - train_fraction`` goes to test, so that the test fifth is
    spread over the whole list (every motion type, not the last ones alphabetically). A subject with
    fewer than 2 clips has no test part."""
    if n_clips < 2:
        return ["train"] * n_clips
    share = 1.0 - cfg.train_fraction
    n_test = lambda k: int(np.floor(k * share + 1e-9))  # noqa: E731 - test clips among the first k
    return ["test" if n_test(k + 1) > n_test(k) else "train" for k in range(n_clips)]


@dataclass
class BuildReport:
    """What a build read: per-file results and the summary table (markdown)."""

    results: list[FileResult]
    table: str

    @property
    def failures(self) -> list[FileResult]:
        return [r for r in self.results if r.error is not None]


def _source_group(roots: list[Path]):
    def group(r: FileResult) -> str:
        p = Path(r.path)
        for root in roots:
            try:
                rel = p.relative_to(root)
            except ValueError:
                continue
            return str(Path(root.name) / rel.parent) if len(rel.parts) > 1 else root.name
        return p.parent.name
    return group


def build_dataset(out: str | Path, paths: list[Path], *, humanoid: Humanoid | None = None, mapping=None,
                  stitch_clips: bool = True, cfg: BuildConfig = BuildConfig(), source_label: str = "",
                  progress: bool = True, roots: list[Path] | None = None, workers: int = 1,
                  cache: Path | None | bool = True, strict: bool = False, mirror: bool = False,
                  subjects: dict[Path, str] | None = None, report: list | None = None) -> Dataset:
    """Retarget ``paths`` onto the humanoid and write a dataset folder at ``out`` (atomically).

    Args:
        paths: mocap files. ``roots``: the folders they were found in (subject manifests, mapping files,
            summary groups). ``mapping``: one mapping file used for every file, or a list of candidates
            (each rig uses the first whose joints it has; see :mod:`egopose.data.clips`); ``None``: the
            mapping files found in ``roots`` as candidates.
        workers: retargeting processes. ``cache``: the per-clip cache folder (True: the default under
            ``$EGOPOSE_HOME``, False/None: none). ``strict``: fail when any file fails (after trying all).
        mirror: add the left/right mirror image of every take (``<take>_mirror``, same subject and part).
        report: if a list, the :class:`BuildReport` is appended to it.
    """
    h = humanoid or Humanoid.load()
    roots = [Path(r).resolve() for r in (roots or sorted({Path(p).parent for p in paths}))]
    xml = Path(h.path)
    humanoid_sha = hashlib.sha256(xml.read_bytes()).hexdigest() if xml.exists() else ""
    if mapping is None:
        maps = mapping_candidates(roots)
    elif isinstance(mapping, (list, tuple)):
        maps = mapping_candidates(roots, mapping)
    else:
        maps = [Path(mapping)]
    cache_dir = (egopose_home() / "cache" / "clips") if cache is True else (Path(cache) if cache else None)
    subj = subjects or subjects_for(list(paths), roots)
    results = retarget_files(list(paths), subj, humanoid_xml=None if xml.name == "humanoid_cmu.xml" else str(xml),
                             humanoid_sha=humanoid_sha, mappings=maps, fps=cfg.fps, workers=workers,
                             cache=cache_dir, progress=progress, level_feet=cfg.level_feet,
                             force_mapping=mapping is not None and not isinstance(mapping, (list, tuple)))
    rep = BuildReport(results, summary_table(results, cfg.fps, _source_group(roots)))
    if report is not None:
        report.append(rep)
    if rep.failures and strict:
        if len(rep.failures) == 1:  # one message, as the reader gave it (it names the file and position)
            raise InputError(None, rep.failures[0].error)
        raise InputError(None, f"{len(rep.failures)} of {len(results)} files could not be built (strict):\n"
                         + "\n".join(f"  {r.error}" for r in rep.failures))
    clips = [c for r in results for c in r.clips]
    if not clips:
        raise InputError(None, "no motion clips found" + (
            ":\n" + "\n".join(f"  {r.error}" for r in rep.failures) if rep.failures else ""))
    by_subject: dict[str, list[Clip]] = {}
    for c in sorted(clips, key=lambda c: (c.subject, c.source)):
        by_subject.setdefault(c.subject, []).append(c)

    takes, arrays = [], {}

    def add(name, subject, part, q, src, segs):
        arrays[name] = (q, finite_difference_qvel(h, q, cfg.fps), src.astype(np.float32))
        takes.append({"name": name, "subject": subject, "part": part, "file": f"takes/{name}.npz",
                      "num_frames": int(len(q)), "segments": segs})

    for subject, group in by_subject.items():
        if stitch_clips:
            qpos, spans, src = stitch([c.qpos for c in group], blend=cfg.blend_frames,
                                      vectors=[c.source_pos for c in group])
            qpos[:, 2] -= floor_offsets(h, qpos, cfg.fps)  # re-ground the cross-fades
            stem = f"cmu{int(subject):03d}" if subject.isdigit() else subject
            segs = [{"source": c.source, "start": s, "stop": e} for c, (s, e) in zip(group, spans)]
            counts = {"train": 0, "test": 0}
            for part, a, b in _pieces(len(qpos), cfg):  # single-subject split: 80/20 of the subject's frames
                name = f"{stem}_{part}{counts[part]}"
                counts[part] += 1
                add(name, subject, part, qpos[a:b].copy(), src[a:b],
                    [{**s, "start": max(s["start"], a) - a, "stop": min(s["stop"], b) - a}
                     for s in segs if s["stop"] > a and s["start"] < b])
        elif len(group) >= MIN_CLIPS_TO_SPLIT_BY_CLIP:
            for c, part in zip(group, clip_parts(len(group), cfg)):
                stem = _take_stem(c.source)
                pieces = _chop(0, len(c.qpos), cfg)
                for k, (a, b) in enumerate(pieces):
                    name = stem if len(pieces) == 1 else f"{stem}_{k}"
                    add(name, subject, part, c.qpos[a:b].copy(), c.source_pos[a:b],
                        [{"source": c.source, "start": 0, "stop": b - a, "offset": a}])
        else:  # few clips: cut the subject's frames 80/20 across its clips, in order
            total = sum(len(c.qpos) for c in group)
            offset = 0
            for c in group:
                n = len(c.qpos)
                stem = _take_stem(c.source)
                for part, a, b in _pieces(total, cfg):
                    a2, b2 = max(a - offset, 0), min(b - offset, n)
                    if b2 - a2 < 1:
                        continue
                    k = sum(1 for t in takes if t["name"].startswith(f"{stem}_{part}"))
                    add(f"{stem}_{part}{k}", subject, part, c.qpos[a2:b2].copy(), c.source_pos[a2:b2],
                        [{"source": c.source, "start": 0, "stop": b2 - a2, "offset": a2}])
                offset += n
    _unique_names(takes)
    if mirror:
        from egopose.data.mirror import Mirror

        mir = Mirror(h)
        for t in list(takes):
            q, _, src = arrays[t["name"]]
            add(f"{t['name']}_mirror", t["subject"], t["part"], mir.qpos(q), mir.source_pos(src),
                [{**s, "mirrored": True} for s in t["segments"]])
            takes[-1]["mirror_of"] = t["name"]

    manifest = {
        "format": FORMAT, "version": VERSION, "fps": cfg.fps, "source": source_label,
        "humanoid": {"name": "default" if xml.name == "humanoid_cmu.xml" else str(xml),
                     "sha256": humanoid_sha, "nq": h.nq, "nv": h.nv},
        "build": {"train_fraction": cfg.train_fraction, "blend_frames": cfg.blend_frames,
                  "max_take_seconds": cfg.max_take_seconds, "stitched": stitch_clips,
                  **({"mirrored": True} if mirror else {}), **({"level_feet": True} if cfg.level_feet else {}),
                  **({"files": len(results), "failed": [r.error for r in rep.failures]} if not stitch_clips else {})},
        "takes": takes, "splits": make_splits(takes),
    }
    with atomic_dir(out) as tmp:
        for name, (q, v, sp) in arrays.items():
            write_npz(tmp / "takes" / f"{name}.npz", qpos=q, qvel=v, source_pos=sp)
        write_json(tmp / "manifest.json", manifest)
        if not stitch_clips:
            write_text(tmp / "build_summary.md", rep.table + "\n")
        _carry_over_derived(Path(out), tmp, manifest, arrays)
    return Dataset(out)


def _take_stem(source: str) -> str:
    """A take name from a clip's source label: the file stem (and clip id), safe for file names."""
    file_part, _, clip_part = source.partition("#")
    stem = Path(file_part).stem + (f"_{clip_part}" if clip_part else "")
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", stem)


def _unique_names(takes: list[dict]) -> None:
    seen: dict[str, int] = {}
    for t in takes:
        n = t["name"]
        if n in seen:
            seen[n] += 1
            t["name"] = f"{n}_{seen[n]}"
            t["file"] = f"takes/{t['name']}.npz"
        else:
            seen[n] = 0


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
            if not np.array_equal(read_npz(out / "takes" / f"{name}.npz")["qpos"], q):
                return False
        except (InputError, KeyError):  # a damaged take: not the same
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


def build_embedded(out: str | Path | None = None, progress: bool = True, cfg: BuildConfig = BuildConfig()) -> Dataset:
    """The default dataset: CMU subjects 16, 47, 56, 69 and 77 from envpool-assets, no network."""
    from egopose.mocap.epmocap import default_mocap_files

    out = default_dataset_dir() if out is None else Path(out)
    return build_dataset(out, default_mocap_files(), stitch_clips=True, progress=progress, cfg=cfg,
                         source_label="envpool-assets 0.4.1 CMU clips (subjects 16, 47, 56, 69, 77)")


def mocap_files_in(*folders: str | Path) -> list[Path]:
    """Every ``.bvh``/``.amc`` under ``folders`` (recursive); see :func:`egopose.data.clips.mocap_files`."""
    return mocap_files(list(folders))
