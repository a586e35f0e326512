"""Score candidate estimation models the way the stage table in docs/estimation.md does.

    .venv/bin/python scripts/score_candidates.py runs/s09_it020 runs/s09_it040 [--action-scale 1,0.5]
        [--protocol single-subject cross-subject]

For every model folder (a full model: encoder, regressor, policy; ``scripts/export_model.py`` writes one
from a training run) and every correction scale: Ours (value fail-safe, κ from the model) on each
protocol's test takes, every frame, E_pose / E_key / E_vel / A_accl / N_reset combined over takes by
frames, as one markdown row. Scale 1 is the method; other scales multiply the policy's correction
(``simulate_estimate(action_scale=...)``). Selection used the single-subject protocol (validation) up to the
shipped stage 10; from stage 12 on it uses ``--validation DATA:SUBJECT ...``: every take (no mirrors) of
people that no component of the model saw and that no reported protocol scores (docs/estimation.md: people
7 and 8 of the paper-scale build), lab video, scored as one more column, with PoseReg's score on them beside it.
"""

from __future__ import annotations

import argparse
import time

from egopose.data.dataset import Dataset
from egopose.eval.experiments import combine, evaluate_take, run_protocol
from egopose.infer.estimate import EstimationModel


def _cell(r: dict) -> str:
    n = "–" if r["N_reset"] != r["N_reset"] else f"{r['N_reset']:.0f}"
    return f"{r['E_pose']:.3f} / {r['E_key']:.3f} / {r['E_vel']:.3f} / {r['A_accl']:.3f} / {n}"


def validation_takes(dataset, subject: str) -> list[str]:
    """Every original take (mirrors left out) of ``subject`` in ``dataset``, train and test parts."""
    names = dataset.originals(subject)
    if not names:
        raise SystemExit(f"{dataset.path}: no take of subject {subject!r}")
    return names


def validation_table(model, specs: list[str], modes: dict, frames: int | None) -> dict:
    """Ours (every mode) and PoseReg on the validation people's takes, combined by frames."""
    results = []
    for spec in specs:
        data, _, subject = spec.rpartition(":")
        ds = Dataset(data)
        for n in validation_takes(ds, subject):
            results.append(evaluate_take(model, ds, n, "lab", ("PoseReg", *modes),
                                         frames, modes={"PoseReg": None, **modes}))
    return combine(results)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+", help="model folders")
    ap.add_argument("--protocol", nargs="*", default=["single-subject", "cross-subject"],
                    choices=["single-subject", "cross-subject", "wild"])
    ap.add_argument("--action-scale", default="1", metavar="S,S,...", help="scales of the policy's correction")
    ap.add_argument("--data", help="dataset folder (default: each model's)")
    ap.add_argument("--validation", nargs="*", default=[], metavar="DATA:SUBJECT",
                    help="score every take (no mirrors) of these people too, as a 'validation' column")
    ap.add_argument("--frames", type=int, default=None, help="score only each take's first FRAMES")
    ap.add_argument("--velocity-target", choices=("trained", "on", "off"), default="trained",
                    help="simulate PD with F's velocity as target velocity (on), without it (off), or as the policy "
                         "trained (default); on/off for a policy trained the other way is an inference-time test")
    a = ap.parse_args()
    scales = [float(x) for x in a.action_scale.split(",") if x.strip()]
    modes = {f"scale {s:g}": ("value", s) for s in scales}
    columns = list(a.protocol) + (["validation"] if a.validation else [])
    heads = columns + (["validation, PoseReg"] if a.validation else [])
    print("| model | scale | " + " | ".join(heads) + " |")
    print("|---|---|" + "---|" * len(heads))
    for path in a.models:
        t0 = time.perf_counter()
        model = EstimationModel.load(path)
        if a.velocity_target != "trained":
            import dataclasses

            from egopose.sim.env import EnvConfig

            env = model.policy.env or EnvConfig()
            model.policy.env = dataclasses.replace(env, residual_action=True,
                                                   velocity_target=a.velocity_target == "on")
        ds = Dataset(a.data or model.meta["dataset"])
        tables = {p: run_protocol(model, ds, p, methods=tuple(modes), frames=a.frames, modes=modes)[0]
                  for p in a.protocol}
        if a.validation:
            tables["validation"] = validation_table(model, a.validation, modes, a.frames)
        for name in modes:
            cells = []
            for p in columns:
                r = tables[p][name]
                cells.append(_cell(r))
            if a.validation:
                cells.append(_cell(tables["validation"]["PoseReg"]))
            print(f"| {path} | {name.split()[1]} | " + " | ".join(cells) + " |", flush=True)
        print(f"<!-- {path}: {time.perf_counter() - t0:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
