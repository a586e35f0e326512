"""Hinge ranges from mocap: per hinge, the range that covers a dataset's angles (the "data" joint-range option).

The builder leaves every hinge of a ball joint unlimited (only knees and elbows have anatomical ranges). The
authors' released humanoid sets a hand-chosen range per hinge, but its joints and axes are not ours; here a
range is read off the retargeted mocap instead: per hinge the ``percentiles`` of the angles over the training
takes, widened by ``margin`` on both sides (:func:`hinge_ranges`). The ranges of a humanoid are stored beside
its MJCF as ``<model>.ranges.json`` (:func:`ranges_file`), written by ``scripts/hinge_ranges.py`` and read by
:func:`read_ranges`, which checks that they were computed for exactly this model file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from egopose.errors import InputError

#: Percentiles of each hinge's angles that bound its range (the tails left out are glitch frames).
PERCENTILES = (0.01, 99.99)
#: Added on both sides of the percentile range (rad): 10°.
MARGIN = float(np.deg2rad(10.0))
RANGES_SUFFIX = ".ranges.json"


def hinge_ranges(angles: np.ndarray, percentiles: tuple[float, float] = PERCENTILES,
                 margin: float = MARGIN) -> np.ndarray:
    """Per hinge, ``[percentile lo − margin, percentile hi + margin]`` of its angles (numpy's linear
    interpolation between order statistics: deterministic). Shape: (N, H) -> (H, 2), radians."""
    a = np.asarray(angles, dtype=float)
    if a.ndim != 2 or len(a) == 0 or not np.isfinite(a).all():
        raise ValueError(f"angles must be a finite (frames, hinges) array with frames, got shape {a.shape}")
    lo_p, hi_p = percentiles
    if not 0 <= lo_p < hi_p <= 100 or margin < 0:
        raise ValueError(f"need 0 <= lo < hi <= 100 percentiles and margin >= 0, got {percentiles}, {margin}")
    lo, hi = np.percentile(a, [lo_p, hi_p], axis=0)
    return np.stack([lo - margin, hi + margin], axis=1)


def outside(angles: np.ndarray, ranges: np.ndarray, hinges: np.ndarray | None = None) -> np.ndarray:
    """Per frame, whether any hinge (of ``hinges``, default all) is outside its range. (N, H), (H, 2) -> (N,)"""
    a = np.asarray(angles, dtype=float)
    out = (a < ranges[:, 0]) | (a > ranges[:, 1])
    return (out if hinges is None else out[:, hinges]).any(axis=1)


def ranges_file(model_path: str | Path) -> Path:
    """Where the ranges of the humanoid in ``model_path`` are stored: ``humanoid_cmu.xml`` ->
    ``humanoid_cmu.ranges.json`` beside it."""
    p = Path(model_path)
    return p.with_name(p.stem + RANGES_SUFFIX)


def write_ranges(path: str | Path, hinge_names: list[str], ranges: np.ndarray, model_sha256: str,
                 provenance: dict) -> None:
    """Store ``ranges`` (H, 2) by hinge name, with the model file's sha256 and where they came from."""
    from egopose.io import write_json

    if len(hinge_names) != len(ranges):
        raise ValueError(f"{len(hinge_names)} hinge names for {len(ranges)} ranges")
    write_json(path, {"model_sha256": model_sha256, **provenance,
                      "ranges_rad": {n: [round(float(lo), 6), round(float(hi), 6)]
                                     for n, (lo, hi) in zip(hinge_names, ranges)}})


def read_ranges(model_path: str | Path, hinge_names: list[str]) -> np.ndarray:
    """The stored ranges of the humanoid in ``model_path``, in ``hinge_names``' order. Shape: (H, 2)

    Raises:
        InputError: naming the ranges file when it is missing, damaged, computed for another model file
            (its sha256 differs) or lacks a hinge.
    """
    from egopose.humanoid.builder import file_sha256
    from egopose.io import read_json, reading

    path = ranges_file(model_path)
    if not path.exists():
        raise InputError(path, "missing: this humanoid has no data joint ranges (write them with "
                         "scripts/hinge_ranges.py)")
    doc = read_json(path)
    if doc.get("model_sha256") != file_sha256(model_path):
        raise InputError(path, f"computed for another model file than {model_path} (sha256 differs): "
                         "rerun scripts/hinge_ranges.py")
    with reading(path, "ranges_rad must map every hinge to [lo, hi] with lo < hi"):
        table = doc["ranges_rad"]
        r = np.array([table[n] for n in hinge_names], dtype=float).reshape(len(hinge_names), 2)
        if not (np.isfinite(r).all() and (r[:, 0] < r[:, 1]).all()):
            raise ValueError("not lo < hi")
    return r
