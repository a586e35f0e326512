"""Shared fixtures. The development mocap lives in ../shared/data (beside the repository), never in it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_BVH = REPO.parent / "shared" / "data" / "bvh"
BVH_FILES = ["cmu_01_01.bvh", "cmu_131_01.bvh", "cmu_131_02.bvh", "cmu_131_03.bvh"]


@pytest.fixture(scope="session")
def bvh_dir() -> Path:
    if not SHARED_BVH.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"CI must have the shared mocap at {SHARED_BVH}")
        pytest.skip(f"shared mocap not found at {SHARED_BVH}")
    return SHARED_BVH


@pytest.fixture(scope="session")
def humanoid():
    from egopose.humanoid.model import Humanoid

    return Humanoid.load()


@pytest.fixture(scope="session")
def embedded_motions():
    """All envpool-assets clips as (canonical Motion, Roles)."""
    from egopose.mocap.epmocap import default_mocap_files
    from egopose.mocap.load import load_motions

    out = []
    for f in default_mocap_files():
        out += load_motions(f)
    return out


@pytest.fixture(scope="session")
def embedded_refs(embedded_motions, humanoid):
    from egopose.humanoid.retarget import retarget

    return [(m, retarget(m, r, humanoid)) for m, r in embedded_motions]


@pytest.fixture(scope="session")
def bvh_refs(bvh_dir, humanoid):
    from egopose.mocap.load import load_motions
    from egopose.humanoid.retarget import retarget

    out = {}
    for name in BVH_FILES:
        m, r = load_motions(bvh_dir / name)[0]
        out[name] = (m, r, retarget(m, r, humanoid))
    return out


@pytest.fixture(scope="session")
def embedded_dataset(tmp_path_factory):
    from egopose.data.build import build_embedded

    return build_embedded(tmp_path_factory.mktemp("embedded") / "cmu", progress=False)
