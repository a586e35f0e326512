"""The dataset format: a folder with ``manifest.json`` and one ``.npz`` of arrays per take.

::

    DATASET/
      manifest.json        format, version, fps, humanoid (path + sha256), takes, splits
      takes/<take>.npz     qpos (T, nq) float64, qvel (T, nv) float64,
                           source_pos (T, B, 3) float32: the source joints matched to the B humanoid
                           bodies, relative to the root, in world axes (for checking and viewing)

Egocentric video of the takes lives in ``DATASET/video/<family>/<take>/`` (:meth:`Dataset.video_dir`;
written by :mod:`egopose.video.render`, read by :mod:`egopose.features`). A take rendered in more than one
seeded scene of a family keeps its first scene there and scene ``k`` >= 1 in ``<family>-<k>``
(:func:`scene_family`: ``lab``, ``lab-1``, ``lab-2``, ...).

Take entries in the manifest: ``name``, ``subject``, ``file``, ``num_frames``, ``segments`` (which
source clip fills which frames, transitions included). Splits (the paper's protocols, Sec. 5):
``single_subject[subject] = {"train": [...], "test": [...]}`` (80/20 by frames, per subject) and
``cross_subject[subject] = {"train": [...], "test": [...]}`` (test on that subject, train on the rest).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egopose.errors import InputError
from egopose.io import read_npz

FORMAT = "egopose-dataset"
VERSION = 1
#: the folder of a dataset that holds its rendered video, one ``<family>/<take>/`` folder per take
VIDEO_DIR = "video"


def scene_family(family: str, scene: int) -> str:
    """The video folder name of scene ``scene`` of ``family``: ``family`` itself for scene 0 (the one every
    protocol scores), ``<family>-<scene>`` for the others (``lab-1``, ``lab-2``, ...). The one owner of that
    naming."""
    if not isinstance(scene, int) or scene < 0:
        raise InputError(None, f"scene index must be an integer >= 0, not {scene!r}")
    return family if scene == 0 else f"{family}-{scene}"


def check_scenes(scenes: int, option: str = "--scenes") -> int:
    """``scenes`` (how many seeded scenes per take), checked: an integer >= 1."""
    if not isinstance(scenes, int) or isinstance(scenes, bool) or scenes < 1:
        raise InputError(None, f"{option} must be at least 1 (scene 1 is the original scene), not {scenes!r}")
    return scenes


def video_root(dataset_path: str | Path) -> Path:
    """``DATASET/video``, also for a folder that has video but no manifest (yet)."""
    return Path(dataset_path) / VIDEO_DIR


@dataclass
class Take:
    name: str
    subject: str
    qpos: np.ndarray
    qvel: np.ndarray
    segments: list[dict]
    source_pos: np.ndarray | None = None  # (T, B, 3) matched source joints, root-relative (for checks/views)

    @property
    def num_frames(self) -> int:
        return self.qpos.shape[0]


class Dataset:
    """A built dataset on disk. ``Dataset(path).take(name)`` loads a take's arrays."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        mf = self.path / "manifest.json"
        if not mf.exists():
            raise InputError(self.path, "not an egopose dataset (no manifest.json); build one with "
                             "'egopose data build'")
        try:
            self.manifest = json.loads(mf.read_text())
        except json.JSONDecodeError as e:
            raise InputError(mf, f"corrupt manifest: {e.msg}", line=e.lineno) from None
        if self.manifest.get("format") != FORMAT:
            raise InputError(mf, f"not an {FORMAT} manifest")
        if self.manifest.get("version") != VERSION:
            raise InputError(mf, f"dataset version {self.manifest.get('version')} (this egopose reads {VERSION})")

    @property
    def fps(self) -> float:
        return float(self.manifest["fps"])

    @property
    def video_root(self) -> Path:
        """``DATASET/video``: one folder per video family (``lab``, ``wild``)."""
        return video_root(self.path)

    def video_dir(self, family: str, take: str) -> Path:
        """``DATASET/video/<family>/<take>``: the take's rendered (or imported) egocentric video."""
        return self.video_root / family / take

    def scene_dirs(self, family: str, take: str, scenes: int = 1) -> list[Path]:
        """The video folders of a take's first ``scenes`` scenes of ``family`` (see :func:`scene_family`)."""
        return [self.video_dir(scene_family(family, k), take) for k in range(check_scenes(scenes))]

    @property
    def take_names(self) -> list[str]:
        return [t["name"] for t in self.manifest["takes"]]

    @property
    def subjects(self) -> list[str]:
        return sorted({t["subject"] for t in self.manifest["takes"]}, key=_subject_key)

    def originals(self, subject: str | None = None, names=None) -> list[str]:
        """The takes (of ``names``, default all; of ``subject`` when given) that are not left/right mirror images
        of another take (:mod:`egopose.data.mirror` marks those with ``mirror_of``), in manifest order."""
        keep = None if names is None else set(names)
        return [t["name"] for t in self.manifest["takes"] if "mirror_of" not in t
                and (subject is None or t["subject"] == subject) and (keep is None or t["name"] in keep)]

    def entry(self, name: str) -> dict:
        for t in self.manifest["takes"]:
            if t["name"] == name:
                return t
        raise InputError(self.path / "manifest.json", f"no take {name!r}; takes: {name_list(self.take_names)}")

    def take(self, name: str) -> Take:
        """A take's arrays, checked: a damaged file, missing arrays or ones that do not fit are an
        :class:`InputError` naming the file."""
        e = self.entry(name)
        f = self.path / e["file"]
        if not f.exists():
            raise InputError(f, "take file listed in the manifest is missing")
        z = read_npz(f)
        for k in ("qpos", "qvel"):
            if k not in z:
                raise InputError(f, f"not a take file: no {k} array")
        take = Take(name, e["subject"], z["qpos"], z["qvel"], e.get("segments", []), z.get("source_pos"))
        if (take.qpos.ndim != 2 or take.qvel.ndim != 2 or len(take.qvel) != len(take.qpos) or len(take.qpos) < 2
                or not np.isfinite(take.qpos).all() or not np.isfinite(take.qvel).all()):
            raise InputError(f, f"qpos {take.qpos.shape} and qvel {take.qvel.shape} must be finite (T >= 2, n) arrays "
                             "of one length")
        return take

    def split(self, protocol: str, subject: str) -> dict[str, list[str]]:
        key = protocol.replace("-", "_")
        try:
            return self.manifest["splits"][key][subject]
        except KeyError:
            raise InputError(self.path / "manifest.json", f"no {protocol} split for subject {subject!r}") from None

    def summary(self) -> str:
        rows = [f"dataset {self.path}  ({self.manifest.get('source', '')})",
                f"{len(self.take_names)} takes, {sum(t['num_frames'] for t in self.manifest['takes'])} frames at "
                f"{self.fps:g} fps, humanoid {self.manifest['humanoid']['name']}", "",
                f"{'subject':>8} {'takes':>6} {'frames':>7} {'seconds':>8} {'train/test frames (single-subject)':>36}"]
        for s in self.subjects:
            takes = [t for t in self.manifest["takes"] if t["subject"] == s]
            n = sum(t["num_frames"] for t in takes)
            sp = self.manifest["splits"]["single_subject"][s]
            tr = sum(self.entry(x)["num_frames"] for x in sp["train"])
            te = sum(self.entry(x)["num_frames"] for x in sp["test"])
            rows.append(f"{s:>8} {len(takes):>6} {n:>7} {n / self.fps:>8.1f} {f'{tr}/{te}':>36}")
        rows.append("")
        rows.append("cross-subject: " + "; ".join(
            f"test {s}: {len(self.manifest['splits']['cross_subject'][s]['train'])} train takes"
            for s in self.subjects))
        return "\n".join(rows)


def name_list(names: list[str], limit: int = 10) -> str:
    """``names`` for a message: all of them, or the first ``limit`` and how many more."""
    head = ", ".join(names[:limit])
    return head if len(names) <= limit else f"{head}, ... ({len(names) - limit} more; 'egopose data info' lists them)"


def _subject_key(s: str):
    return (0, int(s)) if s.isdigit() else (1, s)


def make_splits(takes: list[dict]) -> dict:
    subjects = sorted({t["subject"] for t in takes}, key=_subject_key)
    single, cross = {}, {}
    for s in subjects:
        own = [t["name"] for t in takes if t["subject"] == s]
        single[s] = {"train": [n for n in own if _part(n, takes) == "train"],
                     "test": [n for n in own if _part(n, takes) == "test"]}
        cross[s] = {"train": [t["name"] for t in takes if t["subject"] != s], "test": own}
    return {"single_subject": single, "cross_subject": cross}


def _part(name: str, takes: list[dict]) -> str:
    return next(t["part"] for t in takes if t["name"] == name)
