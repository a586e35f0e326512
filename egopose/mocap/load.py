"""One entry point for every mocap format: a file in, a canonical :class:`Motion` and its roles out."""

from __future__ import annotations

from pathlib import Path

from egopose.errors import InputError
from egopose.mocap.canonical import canonicalize
from egopose.mocap.motion import Motion
from egopose.mocap.naming import Roles, find_roles, leaf_forearms, load_mapping


def _raw_motion(path: Path) -> list[Motion]:
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        from egopose.mocap.bvh import bvh_to_motion, read_bvh

        return [bvh_to_motion(read_bvh(path))]
    if suffix == ".amc":
        from egopose.mocap.asf_amc import load_amc_motion

        return [load_amc_motion(path)]
    if suffix == ".bin":
        from egopose.mocap.epmocap import load_epmocap_motions

        return load_epmocap_motions(path)
    raise InputError(path, f"unknown mocap format {suffix!r}: expected .bvh, .amc (with its .asf) or an "
                     "EPMOCAP1 .bin")


def load_motions(path: str | Path, mapping: str | Path | dict | None = None) -> list[tuple[Motion, Roles]]:
    """Read every take in ``path`` and bring it into the canonical world (z up, metres, facing +x at rest)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    spec = mapping if isinstance(mapping, dict) else load_mapping(mapping)
    out = []
    for raw in _raw_motion(path):
        raw = raw.with_end_joints(leaf_forearms(raw.names, raw.parents, spec))  # rigs without hand joints
        roles = find_roles(raw.names, raw.parents, raw.rest_pos, raw.source, spec)
        unit = spec.get("unit", raw.meta.get("unit_m"))
        out.append((canonicalize(raw, roles, unit=unit, up=spec.get("up", raw.meta.get("up"))), roles))
    return out
