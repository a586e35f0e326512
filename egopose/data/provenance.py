"""What each trained component saw, and the check that a protocol's test people are not among it.

Every shipped component (tracker, flow encoder, state regressor F, estimation policy) carries a
``provenance.json`` beside its weights: per training take, its dataset-independent identity — the
subject id (CMU subject numbers are the same person in every dataset built from CMU clips; the Bandai
clips are one pool, ``bandai``) and the source clips that fill it (file names, with the clip id of an
EPMOCAP file). A component warm-started from another lists that one's provenance too, so the record is
transitive. :func:`leaks` compares these records with the people a protocol tests on; a component
without a record cannot be shown clean and counts as a leak.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from egopose.errors import InputError
from egopose.io import write_json

PROVENANCE_FILE = "provenance.json"
FORMAT = "egopose-provenance"


@dataclass(frozen=True)
class Person:
    """One test person: a subject of a dataset folder."""

    dataset: str
    subject: str


def _source_files(segments: list[dict]) -> list[str]:
    return sorted({Path(s["source"]).name for s in segments})


def take_records(dataset, names: list[str]) -> list[dict]:
    """Dataset-independent identity of takes: name, subject, source clips (and what a mirror copies)."""
    out = []
    for n in names:
        e = dataset.entry(n)
        out.append({"take": n, "subject": e["subject"], "sources": _source_files(e.get("segments", [])),
                    **({"mirror_of": e["mirror_of"]} if "mirror_of" in e else {})})
    return out


def write_provenance(folder: str | Path, component: str, dataset, takes: list[str],
                     parents: list[str | Path] = ()) -> dict:
    """Write ``folder/provenance.json`` for a component trained on ``takes`` of ``dataset``; ``parents``:
    component folders it was initialised from (their records are copied in)."""
    inherited = []
    for p in parents:
        rec = read_provenance(p)
        inherited.append(rec)
    rec = {"format": FORMAT, "version": 1, "component": component, "dataset_source": dataset.manifest.get("source", ""),
           "takes": take_records(dataset, takes), "parents": inherited}
    write_json(Path(folder) / PROVENANCE_FILE, rec)
    return rec


def record_folder(path: str | Path) -> Path:
    """The folder holding the record of the component at ``path``: ``path`` itself, or its parent when ``path`` is
    a run's ``checkpoint/`` (a warm start names either)."""
    path = Path(path)
    return path.parent if not (path / PROVENANCE_FILE).is_file() and (path.parent / PROVENANCE_FILE).is_file() \
        and path.name == "checkpoint" else path


def write_provenance_if_known(folder: str | Path, component: str, dataset, takes: list[str],
                              parents: list[str | Path] = ()) -> dict | None:
    """:func:`write_provenance` when every parent has a record; ``None`` (and nothing written, an old record
    removed) when one has not: a component started from an unknown one stays unknown."""
    parents = [record_folder(p) for p in parents]
    if not all((p / PROVENANCE_FILE).is_file() for p in parents):
        (Path(folder) / PROVENANCE_FILE).unlink(missing_ok=True)
        return None
    return write_provenance(folder, component, dataset, takes, parents)


def read_provenance(folder: str | Path) -> dict:
    """A component folder's record. Raises InputError when it has none or it is damaged."""
    f = Path(folder) / PROVENANCE_FILE
    if not f.is_file():
        raise InputError(Path(folder), f"no {PROVENANCE_FILE}: what this component was trained on is unknown")
    try:
        rec = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f, f"unreadable provenance record: {e}") from None
    if rec.get("format") != FORMAT or not isinstance(rec.get("takes"), list):
        raise InputError(f, f"not an {FORMAT} record")
    return rec


def _all_takes(rec: dict, path: str = "") -> list[tuple[str, dict]]:
    here = f"{path}/{rec.get('component', '?')}" if path else rec.get("component", "?")
    out = [(here, t) for t in rec.get("takes", [])]
    for p in rec.get("parents", []):
        out += _all_takes(p, here)
    return out


def person_identity(dataset, subject: str) -> tuple[str, set[str]]:
    """(subject id, source clip files) of every take of ``subject`` in ``dataset``."""
    names = [n for n in dataset.take_names if dataset.entry(n)["subject"] == subject]
    if not names:
        raise KeyError(f"no subject {subject!r} in {dataset.path}")
    return subject, {s for r in take_records(dataset, names) for s in r["sources"]}


def leaks(components: dict[str, str | Path], people: list[tuple[str, set[str]]]) -> list[str]:
    """Every way a component saw a test person: ``components`` = {label: folder}; ``people`` = output of
    :func:`person_identity`. A take matches a person by subject id or by any shared source clip. Returns
    one message per leak (empty: clean); a component without a record is one message."""
    found = []
    for label, folder in components.items():
        try:
            rec = read_provenance(folder)
        except InputError as e:
            found.append(f"{label}: {e}")
            continue
        for where, t in _all_takes(rec):
            for subject, sources in people:
                shared = sorted(set(t["sources"]) & sources)
                if t["subject"] == subject or shared:
                    why = f"subject {subject}" if t["subject"] == subject else f"clips {', '.join(shared[:3])}"
                    found.append(f"{label} ({where}) trained on take {t['take']}: {why}")
    return found
