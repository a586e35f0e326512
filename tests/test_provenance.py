"""Provenance records and the leak check: a component that saw a test person, directly, through a shared
clip, or through the component it was initialised from, is reported; one without a record too."""

from __future__ import annotations

from egopose.data.provenance import leaks, person_identity, read_provenance, write_provenance


def test_leak_check_finds_direct_inherited_and_unknown(embedded_dataset, tmp_path):
    ds = embedded_dataset
    s16 = [n for n in ds.take_names if ds.entry(n)["subject"] == "16"]
    others = [n for n in ds.take_names if ds.entry(n)["subject"] not in ("16",)]
    people = [person_identity(ds, "16")]
    clean = tmp_path / "clean"
    write_provenance(clean, "tracker", ds, others)
    assert leaks({"tracker": clean}, people) == []
    dirty = tmp_path / "dirty"
    write_provenance(dirty, "tracker", ds, others + s16[:1])
    found = leaks({"tracker": dirty}, people)
    assert len(found) == 1 and "subject 16" in found[0] and s16[0] in found[0]
    child = tmp_path / "child"
    write_provenance(child, "policy", ds, others, parents=[dirty])  # warm-started from the leaky tracker
    found = leaks({"policy": child}, people)
    assert len(found) == 1 and "policy/tracker" in found[0]
    assert read_provenance(child)["parents"][0]["component"] == "tracker"
    missing = leaks({"encoder": tmp_path / "nothing"}, people)
    assert len(missing) == 1 and "unknown" in missing[0]


def test_shared_clip_is_a_leak_under_another_subject_id(embedded_dataset, tmp_path):
    ds = embedded_dataset
    subject, sources = person_identity(ds, "16")
    other = [n for n in ds.take_names if ds.entry(n)["subject"] == "47"]
    write_provenance(tmp_path / "c", "F", ds, other)
    # the same clips relabelled as another person still leak
    assert leaks({"F": tmp_path / "c"}, [("999", sources)]) == []
    _, src47 = person_identity(ds, "47")
    found = leaks({"F": tmp_path / "c"}, [("999", src47)])
    assert found and "clips" in found[0]


def test_saved_run_keeps_the_run_it_was_resumed_from(embedded_dataset, tmp_path):
    """scripts/save_run.py --parent: a run resumed on other data records its earlier run as a parent, so a person
    only the earlier run saw is still found."""
    import importlib.util
    import json
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("save_run", Path(__file__).resolve().parents[1] / "scripts" / "save_run.py")
    save_run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(save_run)
    ds = embedded_dataset
    s16 = [n for n in ds.take_names if ds.entry(n)["subject"] == "16"]
    others = [n for n in ds.take_names if ds.entry(n)["subject"] != "16"]
    earlier = tmp_path / "earlier"
    write_provenance(earlier, "tracker", ds, s16 + others)  # the first data the run trained on had subject 16
    run = tmp_path / "run"
    (run / "checkpoint").mkdir(parents=True)
    (run / "checkpoint" / "config.json").write_text(json.dumps({"dataset": str(ds.path), "takes": others}))
    (run / "checkpoint" / "policy.safetensors").write_bytes(b"weights")
    (run / "train_log.csv").write_text("iteration,samples\n1,100\n")
    people = [person_identity(ds, "16")]
    save_run.save_run(run, tmp_path / "alone")
    assert leaks({"t": tmp_path / "alone"}, people) == []  # the last config alone hides the earlier data
    save_run.save_run(run, tmp_path / "saved", parents=[earlier])
    rec = read_provenance(tmp_path / "saved")
    assert [t["take"] for t in rec["takes"]] == others
    assert rec["parents"][0]["component"] == "tracker"
    found = leaks({"t": tmp_path / "saved"}, people)
    assert len(found) == len(s16) and all("t (tracker/tracker)" in f for f in found)
    assert (tmp_path / "saved" / "checkpoint" / "policy.safetensors").read_bytes() == b"weights"


def test_a_component_started_from_an_unknown_one_gets_no_record(embedded_dataset, tmp_path):
    """``train estimator`` records its policy only when F and the warm start have records; a run's
    ``checkpoint/`` folder is read through the run's record; an unknown parent removes a stale record."""
    from egopose.data.provenance import write_provenance_if_known

    ds = embedded_dataset
    others = [n for n in ds.take_names if ds.entry(n)["subject"] != "16"]
    write_provenance(tmp_path / "run", "tracker", ds, others[:1])
    (tmp_path / "run" / "checkpoint").mkdir()
    write_provenance(tmp_path / "F", "regressor", ds, others[1:2])
    rec = write_provenance_if_known(tmp_path / "pol", "policy", ds, others[2:3],
                                    [tmp_path / "F", tmp_path / "run" / "checkpoint"])
    assert [p["component"] for p in rec["parents"]] == ["regressor", "tracker"]
    assert read_provenance(tmp_path / "pol")["takes"][0]["take"] == others[2]
    assert write_provenance_if_known(tmp_path / "pol", "policy", ds, others[2:3], [tmp_path / "nowhere"]) is None
    assert not (tmp_path / "pol" / "provenance.json").exists()
