"""Keep a PPO run so that a later session resumes it exactly: its whole checkpoint (optimiser moments and
RNG states included), its training log and a provenance record of the takes it trained on.

    .venv/bin/python scripts/save_run.py runs/long/paper checkpoints/tracker-paper-scale/paper
    .venv/bin/python scripts/save_run.py runs/long/balanced checkpoints/tracker-paper-scale/balanced \
        --parent checkpoints/tracker-paper-scale/noise

``--parent``: the saved run this one was resumed from when the data changed on the way (the checkpoint's config
names only the last dataset's takes); its record goes in as a parent, so the leak check sees both.

Resume with the run's own command and ``--out`` pointing at a copy of DST (``cp -r DST runs/long/paper``):
the trainer finds ``checkpoint/`` and goes on from its iteration. The record (``provenance.json``) says
which people the run saw, for the leak check of the clean protocols (``egopose/data/provenance.py``).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from egopose.data.dataset import Dataset
from egopose.data.provenance import write_provenance
from egopose.io import atomic_dir
from egopose.rl.checkpoint import CHECKPOINT_SUBDIR, read_config


def save_run(src: Path, dst: Path, component: str = "tracker", parents: list[Path] = ()) -> None:
    ck = src / CHECKPOINT_SUBDIR
    cfg = read_config(ck)
    ds = Dataset(cfg["dataset"])
    with atomic_dir(dst) as tmp:
        shutil.copytree(ck, tmp / CHECKPOINT_SUBDIR)
        shutil.copy2(src / "train_log.csv", tmp / "train_log.csv")
        write_provenance(tmp, component, ds, list(cfg["takes"]), parents=list(parents))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", type=Path, help="a PPO run folder (with checkpoint/ and train_log.csv)")
    ap.add_argument("dst", type=Path)
    ap.add_argument("--component", default="tracker")
    ap.add_argument("--parent", type=Path, action="append", default=[], metavar="DIR",
                    help="a saved run (with provenance.json) this run was resumed from on other data; repeatable")
    a = ap.parse_args()
    save_run(a.src, a.dst, a.component, a.parent)
    print(f"wrote {a.dst}")
