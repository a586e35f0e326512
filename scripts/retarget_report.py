"""Print the retargeting accuracy table of docs/mocap.md: joint-position error and floor contact per source.

    .venv/bin/python scripts/retarget_report.py [--bvh-dir ../shared/data/bvh]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
import numpy as np

from egopose.humanoid.builder import build_mjcf
from egopose.humanoid.model import Humanoid
from egopose.mocap.epmocap import default_mocap_files
from egopose.mocap.load import load_motions
from egopose.humanoid.retarget import floor_contact, joint_position_error, retarget


def contact_stats(h: Humanoid, qpos: np.ndarray) -> tuple[float, float]:
    contact, lowest = floor_contact(h, qpos)
    return float(contact.max()), float(lowest.min())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bvh-dir", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh"))
    args = ap.parse_args()
    h = Humanoid.load()
    print(f"{'source':<34}{'onto':<14}{'frames':>7}{'mean cm':>9}{'max cm':>8}{'contact max cm':>16}{'lowest cm':>11}")
    emb = []
    for f in default_mocap_files():
        emb += load_motions(f)
    errs, frames, cmax, low = [], 0, 0.0, 0.0
    for m, r in emb:
        ref = retarget(m, r, h)
        e = joint_position_error(h, ref)
        errs.append(e.ravel())
        frames += ref.num_frames
        c, lo = contact_stats(h, ref.qpos)
        cmax, low = max(cmax, c), min(low, lo)
    e = np.concatenate(errs)
    print(f"{f'envpool clips ({len(emb)})':<34}{'default':<14}{frames:>7}{100 * e.mean():>9.3f}{100 * e.max():>8.2f}"
          f"{100 * cmax:>16.2f}{100 * low:>11.2f}")
    for p in sorted(Path(args.bvh_dir).glob("*.bvh")):
        m, r = load_motions(p)[0]
        own = Humanoid(mujoco.MjModel.from_xml_string(build_mjcf(m, r)))
        for label, target in (("own skeleton", own), ("default", h)):
            ref = retarget(m, r, target)
            e = joint_position_error(target, ref)
            c, lo = contact_stats(target, ref.qpos)
            print(f"{p.name:<34}{label:<14}{ref.num_frames:>7}{100 * e.mean():>9.3f}{100 * e.max():>8.2f}"
                  f"{100 * c:>16.2f}{100 * lo:>11.2f}")


if __name__ == "__main__":
    main()
