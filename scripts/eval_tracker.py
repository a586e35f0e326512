"""Compare the trained tracking policy with the controller that needs no learning, on held-out takes.

    .venv/bin/python scripts/eval_tracker.py --run runs/tracker [--data DIR] [--out docs]

Held-out takes: every subject's single-subject test part (the last 20 % of its frames). Episodes start at
fixed frames spread over each take and run up to 200 steps or a fall. The no-learning controller sets the
PD targets to the next reference pose (the tracking policy's zero action). Writes a markdown table and
the training reward curve (PNG).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/tracker")
    ap.add_argument("--data")
    ap.add_argument("--out", default="docs")
    ap.add_argument("--episodes-per-take", type=int, default=6)
    args = ap.parse_args()
    from egopose.humanoid.model import Humanoid
    from egopose.pipelines import open_dataset
    from egopose.rl.checkpoint import load_policy
    from egopose.rl.tracking import TRACKING_ENV, evaluate, single_subject_takes
    from egopose.sim.reference import load_references

    ds = open_dataset(args.data)
    h = Humanoid.load()
    refs = load_references(ds, single_subject_takes(ds, "test"), h)
    run = Path(args.run)
    tracker = load_policy(run)  # a training run, or egopose/pretrained/tracker
    policy, state = tracker.act, tracker.state
    res = {
        "no learning (PD targets = next reference pose)": evaluate(h, refs, lambda o: np.zeros((len(o), h.num_hinges)),
                                                                   TRACKING_ENV, args.episodes_per_take),
        f"PPO tracking policy (iteration {state['iteration']}, {state['samples'] / 1e6:.2f}M samples)":
            evaluate(h, refs, policy, TRACKING_ENV, args.episodes_per_take),
    }
    lines = ["| controller | reward / step | mean episode length (steps) | E_pose, hinges (rad) | falls / min |",
             "| --- | --- | --- | --- | --- |"]
    for name, r in res.items():
        lines.append(f"| {name} | {r['reward']:.3f} | {r['episode_len']:.1f} | {r['E_pose_hinges']:.3f} | "
                     f"{r['falls_per_min']:.1f} |")
    table = "\n".join(lines)
    print(table)
    out = Path(args.out)
    log = run / "train_log.csv"
    if log.exists():
        from egopose.viz.training_curve import plot_training_curve

        plot_training_curve(log, out / "tracker_reward_curve.png",
                            "PPO tracking policy on the embedded dataset's training takes")
    from egopose.io import write_text

    write_text(out / "tracker_eval.md", f"Held-out takes: {', '.join(r.name for r in refs)}; "
               f"{args.episodes_per_take} episodes per take, up to 200 steps.\n\n{table}\n")
    print(f"wrote {out / 'tracker_eval.md'} and {out / 'tracker_reward_curve.png'}")


if __name__ == "__main__":
    main()
