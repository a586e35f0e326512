"""Retarget folders of mocap clips: subjects, mapping files, a per-clip cache, parallel workers, a summary.

A big build (``egopose data build --bvh DIR...``, docs/dataset.md) turns each mocap file into one or more
retargeted clips. The work per file is independent, so it runs on a process pool; each result is cached
under a key made of the file's bytes, the mapping it used, the humanoid's MJCF and the source of the
retargeting code, so a killed build continues where it stopped and a rebuild of unchanged files costs a
lookup. A file that cannot be read is skipped with its reason (or, with ``strict``, fails the build after
every file was tried), and the build reports every failure in one summary.

Subjects: a ``manifest.csv`` with ``file`` and ``subject`` columns in a scanned folder (or above a file
in it) names each clip's person ("CMU 02" → ``"2"``, anything else → its first word, lower case, so the
Bandai clips form one pool ``"bandai"``); failing that, a CMU-style name ``[cmu_]NN_MM`` gives ``NN``;
failing that, the first number in the file name; failing that, the file's stem.

Mapping files: those given explicitly and every ``*mapping.yaml``/``.yml``/``.json`` inside the scanned
folders are candidates; a file uses the first one whose named joints all exist in its rig, and automatic
roles otherwise.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from egopose.errors import InputError
from egopose.io import write_npz

#: Suffixes picked up when scanning folders (an EPMOCAP ``.bin`` is read when named explicitly).
MOCAP_SUFFIXES = (".bvh", ".amc")
MAPPING_GLOBS = ("*mapping.yaml", "*mapping.yml", "*mapping.json")


@dataclass
class Clip:
    """One retargeted clip. ``qpos`` (T, nq) float64; ``source_pos`` (T, B, 3) float32: the source joints
    matched to the humanoid's B bodies, root-relative; ``fk_error`` (T, B) float32 metres."""

    source: str
    subject: str
    qpos: np.ndarray
    source_pos: np.ndarray
    fk_error: np.ndarray | None = None
    motion_subject: str = ""     # the subject the file itself names (EPMOCAP clips), if any


@dataclass
class FileResult:
    """What one mocap file gave: clips, or the reason it gave none."""

    path: str
    clips: list[Clip] = field(default_factory=list)
    error: str | None = None
    cached: bool = False
    mapping: str | None = None


# ---- what to read ------------------------------------------------------------------------------------------
def mocap_files(roots: list[str | Path]) -> list[Path]:
    """Every mocap file under ``roots``: files as given, folders scanned recursively for ``.bvh`` and
    ``.amc``; sorted, duplicates dropped. Raises InputError for a root that does not exist or a folder without mocap files."""
    out: list[Path] = []
    for r in map(Path, roots):
        if r.is_file():
            out.append(r)
            continue
        if not r.is_dir():
            raise InputError(r, "no such file or folder")
        found = sorted(p for p in r.rglob("*") if p.is_file() and p.suffix.lower() in MOCAP_SUFFIXES)
        if not found:
            raise InputError(r, "no .bvh or .amc mocap files in this folder")
        out += found
    return sorted(dict.fromkeys(p.resolve() for p in out))


def mapping_candidates(roots: list[str | Path], explicit: list[str | Path] = ()) -> list[Path]:
    """Explicit mapping files first, then those found in the scanned folders (sorted)."""
    found = [Path(m) for m in explicit]
    for r in map(Path, roots):
        if r.is_dir():
            for g in MAPPING_GLOBS:
                found += sorted(r.rglob(g))
    return list(dict.fromkeys(p.resolve() for p in found))


def normalise_subject(label: str) -> str:
    """"CMU 02" → "2"; "Bandai (one of 3 actors)" → "bandai"; "16" → "16"."""
    label = label.strip()
    m = re.fullmatch(r"(?i)cmu[\s_-]*0*(\d+)", label)
    if m:
        return m.group(1)
    if label.isdigit():
        return str(int(label))
    word = re.split(r"[\s(,;]+", label)[0].lower()
    return word or label


def _manifest_subjects(roots: list[Path]) -> dict[Path, str]:
    out: dict[Path, str] = {}
    for r in roots:
        base = r if r.is_dir() else r.parent
        for mf in [base / "manifest.csv", *[p / "manifest.csv" for p in base.parents]]:
            if not mf.is_file():
                continue
            try:
                with mf.open(newline="") as f:
                    rows = list(csv.DictReader(f))
            except (OSError, UnicodeDecodeError, csv.Error):
                continue
            if not rows or "file" not in rows[0] or "subject" not in rows[0]:
                continue
            for row in rows:
                out.setdefault((mf.parent / row["file"]).resolve(), normalise_subject(row["subject"]))
            break
    return out


def file_subject(path: Path) -> str:
    """The subject a file name gives: ``[cmu_]NN_MM`` → NN, else the first number, else the stem."""
    m = re.match(r"(?i)(?:cmu_?)?(\d+)_\d+", path.stem)
    if m:
        return str(int(m.group(1)))
    m = re.search(r"(\d+)", path.stem)
    return str(int(m.group(1))) if m else path.stem


def subjects_for(paths: list[Path], roots: list[str | Path]) -> dict[Path, str]:
    """Subject id per file (see the module docstring)."""
    listed = _manifest_subjects([Path(r).resolve() for r in roots])
    return {p: listed.get(p.resolve(), file_subject(p)) for p in paths}


# ---- the cache key -----------------------------------------------------------------------------------------
def code_digest() -> str:
    """sha256 of the source files that decide a retargeted clip (readers, canonical frame, roles, retarget)."""
    import egopose

    root = Path(egopose.__file__).parent
    files = sorted((root / "mocap").glob("*.py")) + sorted((root / "humanoid").glob("*.py")) + [root / "geometry.py"]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def clip_key(path: Path, mapping: dict | None, humanoid_sha: str, code: str) -> str:
    h = hashlib.sha256()
    h.update(path.read_bytes())
    h.update(json.dumps(mapping or {}, sort_keys=True).encode())
    h.update(humanoid_sha.encode())
    h.update(code.encode())
    return h.hexdigest()


def _save(cache: Path, key: str, res: FileResult) -> None:
    arrays = {}
    meta = {"clips": [], "mapping": res.mapping}
    for k, c in enumerate(res.clips):
        arrays[f"qpos{k}"] = c.qpos
        arrays[f"source_pos{k}"] = c.source_pos
        arrays[f"fk_error{k}"] = c.fk_error
        meta["clips"].append({"source": c.source, "motion_subject": c.motion_subject})
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    write_npz(cache / f"{key}.npz", **arrays)


def _load(cache: Path, key: str, subject: str, path: Path) -> FileResult | None:
    f = cache / f"{key}.npz"
    if not f.is_file():
        return None
    try:
        with np.load(f) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            clips = [Clip(c["source"], c["motion_subject"] or subject, z[f"qpos{k}"], z[f"source_pos{k}"],
                          z[f"fk_error{k}"], c["motion_subject"]) for k, c in enumerate(meta["clips"])]
    except (OSError, KeyError, ValueError):
        return None  # a damaged cache entry is recomputed
    return FileResult(str(path), clips, cached=True, mapping=meta.get("mapping"))


# ---- the work ----------------------------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(humanoid_xml: str | None, fps: float, level_feet: bool = False) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from egopose.humanoid.model import Humanoid

    _WORKER["humanoid"] = Humanoid.load(humanoid_xml) if humanoid_xml else Humanoid.load()
    _WORKER["fps"] = fps
    _WORKER["level_feet"] = level_feet


def _pick_mapping(path: Path, mappings: list[tuple[str, dict]], force: bool = False):
    """The first candidate mapping whose joints all exist in the file's rig, as (name, spec) or (None, None);
    with ``force``, the first mapping whatever the rig (its errors are the file's)."""
    if force and mappings:
        return mappings[0]
    if not mappings or path.suffix.lower() != ".bvh":
        return None, None
    from egopose.mocap.bvh import bvh_joint_names

    names = bvh_joint_names(path)  # the hierarchy only: load_motions parses the whole file once, after
    for name, spec in mappings:
        if set(spec.get("joints", {})) <= names:
            return name, spec
    return None, None


def retarget_file(path: Path, subject: str, mappings: list[tuple[str, dict]], cache: Path | None,
                  humanoid_sha: str, code: str, force_mapping: bool = False) -> FileResult:
    """Retarget every clip in one file (in a worker; uses the worker's humanoid). Never raises for bad input."""
    from egopose.mocap.load import load_motions
    from egopose.humanoid.retarget import joint_position_error, retarget

    h, fps = _WORKER["humanoid"], _WORKER["fps"]
    try:
        if not path.is_file():
            raise InputError(path, "file not found")
        mname, spec = _pick_mapping(path, mappings, force_mapping)
        key = clip_key(path, spec, humanoid_sha, code) if cache is not None else None
        if key is not None:
            hit = _load(cache, key, subject, path)
            if hit is not None:
                return hit
        res = FileResult(str(path), mapping=mname)
        for motion, roles in load_motions(path, spec):
            ref = retarget(motion, roles, h, fps=fps, level_feet=_WORKER.get("level_feet", False))
            file_part, _, clip_part = motion.source.partition("#")
            label = Path(file_part).name + (f"#{clip_part}" if clip_part else "")
            res.clips.append(Clip(label, motion.subject or subject, ref.qpos, ref.source_pos.astype(np.float32),
                                  joint_position_error(h, ref).astype(np.float32), motion.subject))
        if not res.clips:
            raise InputError(path, "no motion in this file")
        if key is not None:
            _save(cache, key, res)
        return res
    except InputError as e:
        return FileResult(str(path), error=str(e))
    except (ValueError, IndexError, KeyError, FloatingPointError, np.linalg.LinAlgError) as e:
        return FileResult(str(path), error=f"{path}: cannot retarget: {type(e).__name__}: {e}")


def retarget_files(paths: list[Path], subjects: dict[Path, str], *, humanoid_xml: str | None = None,
                   humanoid_sha: str = "", mappings: list[Path] = (), fps: float = 30.0, workers: int = 1,
                   cache: Path | None = None, progress: bool = True, force_mapping: bool = False,
                   level_feet: bool = False) -> list[FileResult]:
    """Retarget ``paths`` on ``workers`` processes (1: in this process), in the order given. ``force_mapping``:
    every file uses the first mapping (else each the first whose joints its rig has). ``level_feet``: see
    :func:`egopose.humanoid.retarget.level_stance_feet` (part of each clip's cache key)."""
    from egopose.mocap.naming import load_mapping

    specs = [(str(m), load_mapping(m)) for m in mappings]
    code = code_digest() + (":level-feet" if level_feet else "")
    args = [(p, subjects[p], specs, cache, humanoid_sha, code, force_mapping) for p in paths]
    bar = tqdm(total=len(paths), desc="retarget", unit="file", disable=not progress)
    out: list[FileResult] = []
    try:
        if workers <= 1:
            _init_worker(humanoid_xml, fps, level_feet)
            for a in args:
                out.append(retarget_file(*a))
                bar.update(1)
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                     initargs=(humanoid_xml, fps, level_feet)) as ex:
                for r in ex.map(retarget_file, *zip(*args), chunksize=4):
                    out.append(r)
                    bar.update(1)
    finally:
        bar.close()
    return out


def summary_table(results: list[FileResult], fps: float, group_of) -> str:
    """Markdown table per group (``group_of(FileResult) -> str``): files, clips, frames, minutes, people,
    FK error mean / 95th percentile / max (cm); and a row of totals; failures listed below."""
    groups: dict[str, list[FileResult]] = {}
    for r in results:
        groups.setdefault(group_of(r), []).append(r)

    def row(name, rs):
        ok = [r for r in rs if r.error is None]
        clips = [c for r in ok for c in r.clips]
        frames = sum(len(c.qpos) for c in clips)
        err = np.concatenate([c.fk_error.ravel() for c in clips]) if clips else np.zeros(1)
        people = len({c.subject for c in clips})
        return (f"| {name} | {len(rs)} | {len(rs) - len(ok)} | {len(clips)} | {frames} | {frames / fps / 60:.1f} | "
                f"{people} | {100 * err.mean():.2f} | {100 * np.percentile(err, 95):.2f} | {100 * err.max():.1f} |")

    lines = ["| source | files | failed | clips | frames | minutes | people | FK mean (cm) | FK p95 (cm) | FK max (cm) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [row(g, rs) for g, rs in sorted(groups.items())]
    lines.append(row("**all**", results))
    failed = [r for r in results if r.error is not None]
    if failed:
        lines += ["", f"{len(failed)} file(s) skipped:"] + [f"- {r.error}" for r in failed]
    return "\n".join(lines)
