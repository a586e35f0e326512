"""The clean protocols' leak test: no component trained on the paper-scale data saw the cross-subject test
people (the embedded dataset's subject 16 and CMU subject 131 of ../shared/data/bvh) in any form — by
subject id, through a shared source clip, or through a component it was initialised from."""

from __future__ import annotations

from pathlib import Path

from egopose.data.provenance import leaks, person_identity
from egopose.pretrained import pretrained_dir

REPO = Path(__file__).resolve().parents[1]
#: Saved training runs (resumable checkpoints) and components of the paper-scale models, each with a record.
CHECKPOINTS = REPO / "checkpoints"


def _test_people(embedded_dataset, bvh_dir):
    return [person_identity(embedded_dataset, "16"),
            ("131", {p.name for p in bvh_dir.glob("cmu_131_*.bvh")})]


def test_paper_scale_components_never_saw_the_test_people(embedded_dataset, bvh_dir):
    comps = {f"{p.parent.name}/{p.name}": p for p in sorted(CHECKPOINTS.glob("*/*")) if (p / "provenance.json").exists()}
    assert comps, "no saved component with a provenance record under checkpoints/"
    # estimation model folders: each of their components has its own record (the policy's names F and its tracker)
    models = [p for p in sorted(CHECKPOINTS.glob("*/*")) if (p / "policy" / "provenance.json").exists()]
    assert models, "no estimation model folder with a recorded policy under checkpoints/"
    for m in models:
        comps |= {f"{m.name}/{c}": m / c for c in ("encoder", "regressor", "policy")}
    people = _test_people(embedded_dataset, bvh_dir)
    assert people[1][1] == {"cmu_131_01.bvh", "cmu_131_02.bvh", "cmu_131_03.bvh"}
    assert leaks(comps, people) == []


def test_the_shipped_estimator_cannot_be_shown_clean(embedded_dataset, bvh_dir):
    """The shipped estimation model's encoder (pretext-trained on the paper-scale build) and F (the embedded
    training takes) are recorded and clean; its policy continues the wave-1 policy, which predates the records
    and was warm-started from a tracker that trained on subject 16: the check reports it as unknown."""
    d = pretrained_dir("estimator")
    found = leaks({"encoder": d / "encoder", "regressor": d / "regressor", "policy": d / "policy"},
                  _test_people(embedded_dataset, bvh_dir))
    assert len(found) == 1 and "policy" in found[0] and "unknown" in found[0]
