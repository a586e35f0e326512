"""Where a tracker's hinge pose error goes: per hinge, and in time.

    .venv/bin/python scripts/tracker_error_by_joint.py --run checkpoints/tracker-paper-scale/velocity \
        --held-out runs/data/embedded-level:16 runs/data/paper-scale-v6:131 [--episodes-per-take 10] [--top 12]

The episodes of ``scripts/eval_tracker.py`` (the deterministic policy, fixed starts, up to 200 steps; the
no-learning controller first; ``--velocity-laws`` adds it under both target-velocity laws, ``--pd-interpolate`` under
the step's with its PD targets moved within the step). Per controller: hinge E_pose against the reference frame the step is scored on (f)
and against the frames before and after it (f − 1, f + 1: a humanoid that trails or leads its reference by a frame
is nearer one of them), then the hinges with the largest share of the mean squared error, each with its RMS error
and its mean (bias), all in radians.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", nargs="*", default=[], help="training runs or model folders")
    ap.add_argument("--held-out", nargs="+", required=True, metavar="DATASET:SUBJECT")
    ap.add_argument("--episodes-per-take", type=int, default=10)
    ap.add_argument("--top", type=int, default=12, help="hinges listed per controller")
    ap.add_argument("--velocity-laws", action="store_true",
                    help="also the no-learning controller under PD with a target velocity: the target frame's onward "
                         "velocity (--velocity-target) and the step's own (--velocity-target-step)")
    ap.add_argument("--pd-interpolate", action="store_true",
                    help="also the no-learning controller under the step's velocity with its PD targets moved within "
                         "the step (EnvConfig.pd_interpolate)")
    args = ap.parse_args()
    from egopose.humanoid.model import Humanoid
    from egopose.rl.checkpoint import load_policy
    from egopose.rl.tracking import TRACKING_ENV, env_config_of, evaluate, held_out_references

    h = Humanoid.load()
    refs = held_out_references([tuple(x.rsplit(":", 1)) for x in args.held_out], h)
    names = [x.name for x in h.hinges]
    controllers = [("no learning (PD targets = next reference pose)", lambda o: np.zeros((len(o), h.num_hinges)),
                    TRACKING_ENV)]
    if args.velocity_laws:
        controllers += [(f"no learning, PD with {what} as target velocity", controllers[0][1],
                         dataclasses.replace(TRACKING_ENV, velocity_target=True, velocity_target_step=step))
                        for what, step in (("the target frame's onward velocity", False), ("the step's velocity", True))]
    if args.pd_interpolate:
        controllers.append(("no learning, PD with the step's velocity, targets moved within the step",
                            controllers[0][1], dataclasses.replace(TRACKING_ENV, velocity_target=True,
                                                                   velocity_target_step=True, pd_interpolate=True)))
    for run in map(Path, args.run):
        tracker = load_policy(run)
        controllers.append((f"{run.name} (it {tracker.state['iteration']})", tracker.act, env_config_of(tracker.config)))
    print(f"Held-out: {', '.join(args.held_out)} ({len(refs)} takes); {args.episodes_per_take} episodes per take, up to "
          "200 steps.\n")
    for name, act, cfg in controllers:
        errors = {-1: [], 0: [], 1: []}
        r = evaluate(h, refs, act, dataclasses.replace(cfg, init_noise=0.0), args.episodes_per_take, errors=errors)
        e = {d: np.asarray(v) for d, v in errors.items()}
        near = "  ".join(f"f{d:+d}: {np.linalg.norm(x, axis=1).mean():.3f}" for d, x in e.items())
        ms, bias = (e[0] ** 2).mean(axis=0), e[0].mean(axis=0)
        print(f"## {name}: {r['steps']} steps, {r['falls_per_min']:.1f} falls / min\n\nhinge E_pose against frame {near}"
              f"\n\n| hinge | share of the squared error | RMS | mean |\n| --- | --- | --- | --- |")
        for i in np.argsort(-ms)[:args.top]:
            print(f"| {names[i]} | {ms[i] / ms.sum():.2f} | {np.sqrt(ms[i]):.3f} | {bias[i]:+.3f} |")
        print()


if __name__ == "__main__":
    main()
