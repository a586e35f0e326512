"""Score candidate estimation models the way the stage table in docs/estimation.md does.

    .venv/bin/python scripts/score_candidates.py runs/s09_it020 runs/s09_it040 [--action-scale 1,0.5]
        [--protocol single-subject cross-subject]

For every model folder (a full model: encoder, regressor, policy; ``scripts/export_model.py`` writes one
from a training run) and every correction scale: Ours (value fail-safe, κ from the model) on each
protocol's test takes, every frame, E_pose / E_key / E_vel / A_accl / N_reset combined over takes by
frames, as one markdown row. Scale 1 is the method; other scales multiply the policy's correction
(``simulate_estimate(action_scale=...)``). Selection uses the single-subject protocol (validation).
"""

from __future__ import annotations

import argparse
import time

from egopose.data.dataset import Dataset
from egopose.eval.experiments import run_protocol
from egopose.infer.estimate import EstimationModel


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+", help="model folders")
    ap.add_argument("--protocol", nargs="+", default=["single-subject", "cross-subject"],
                    choices=["single-subject", "cross-subject", "wild"])
    ap.add_argument("--action-scale", default="1", metavar="S,S,...", help="scales of the policy's correction")
    ap.add_argument("--data", help="dataset folder (default: each model's)")
    a = ap.parse_args()
    scales = [float(x) for x in a.action_scale.split(",") if x.strip()]
    modes = {f"scale {s:g}": ("value", s) for s in scales}
    print("| model | scale | " + " | ".join(a.protocol) + " |")
    print("|---|---|" + "---|" * len(a.protocol))
    for path in a.models:
        t0 = time.perf_counter()
        model = EstimationModel.load(path)
        ds = Dataset(a.data or model.meta["dataset"])
        tables = {p: run_protocol(model, ds, p, methods=tuple(modes), modes=modes)[0] for p in a.protocol}
        for name in modes:
            cells = []
            for p in a.protocol:
                r = tables[p][name]
                cells.append(f"{r['E_pose']:.3f} / {r['E_key']:.3f} / {r['E_vel']:.3f} / {r['A_accl']:.3f} / "
                             f"{r['N_reset']:.0f}")
            print(f"| {path} | {name.split()[1]} | " + " | ".join(cells) + " |", flush=True)
        print(f"<!-- {path}: {time.perf_counter() - t0:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
