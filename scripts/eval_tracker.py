"""Score tracking policies (and the controller that needs no learning) on held-out people.

    .venv/bin/python scripts/eval_tracker.py --run runs/tracker [--run runs/other ...] \
        --held-out ~/.cache/egopose/datasets/cmu-embedded:16 runs/data/paper-scale:131 [--out docs/results/tracker]

Held-out takes: every take of each DATASET:SUBJECT pair (mirrored takes left out). Episodes start at fixed
frames spread over each take and run up to 200 steps or a fall; the policy acts deterministically (its
mean). The no-learning controller sets the PD targets to the next reference pose (the tracking policy's
zero action). Every episode starts in the reference state (a run's training ``init_noise`` is not used).
``--lead L ...`` adds the no-learning controller with L × the reference's hinge velocities on its targets (L = 0.1:
PD with the target velocity). ``--joint-ranges`` and ``--self-collision`` set those env options for every controller (default:
each run's own, the paper's for the no-learning controller), e.g. to score a policy trained without them in a
model with them. Prints and writes a markdown table; with one run, also its training curves (PNG).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", nargs="+", default=["runs/tracker"], help="training runs or model folders")
    ap.add_argument("--held-out", nargs="+", required=True, metavar="DATASET:SUBJECT")
    ap.add_argument("--out", help="folder for tracker_eval.md (and the curves of a single run)")
    ap.add_argument("--episodes-per-take", type=int, default=6)
    ap.add_argument("--every", type=int, default=1, metavar="N",
                    help="only every N-th take of each held-out person (a sample of a large pool; default 1: all)")
    ap.add_argument("--part", choices=("train", "test"),
                    help="only these single-subject takes of each person (test: a validation set from training people)")
    ap.add_argument("--joint-ranges", choices=("none", "data"), help="hinge ranges (default: as each run trained)")
    ap.add_argument("--self-collision", action=argparse.BooleanOptionalAction,
                    help="bodies collide with each other (default: as each run trained)")
    ap.add_argument("--lead", nargs="*", type=float, default=[], metavar="L",
                    help="also score the no-learning controller with PD targets = next reference pose + L x its hinge "
                         "velocities (L = kd/kp = 0.1 is PD with the target velocity, --velocity-target)")
    args = ap.parse_args()
    from egopose.humanoid.model import Humanoid
    from egopose.rl.checkpoint import load_policy
    from egopose.rl.tracking import TRACKING_ENV, combine_results, env_config_of, evaluate, held_out_references

    def env(cfg):
        over = {k: v for k, v in (("joint_ranges", args.joint_ranges), ("self_collision", args.self_collision))
                if v is not None}
        return dataclasses.replace(cfg, init_noise=0.0, **over)  # every episode starts in the reference state

    h = Humanoid.load()
    specs = [tuple(x.rsplit(":", 1)) for x in args.held_out]
    people = [(f"{Path(d).name}:{s}", held_out_references([(d, s)], h, every=args.every, part=args.part))
              for d, s in specs]
    people = [(who, rs) for who, rs in people if rs]   # a person without takes in --part scores nothing
    refs = [r for _, rs in people for r in rs]
    frames = sum(r.num_frames for r in refs)

    def score(policy_fn, cfg):
        """Per person, and all people together (the same episodes: every start is fixed, the policy deterministic)."""
        each = [(who, evaluate(h, rs, policy_fn, cfg, args.episodes_per_take)) for who, rs in people]
        return combine_results([r for _, r in each]), each

    from egopose.sim.features import StateLayout

    rows = [("no learning (PD targets = next reference pose)",
             score(lambda o: np.zeros((len(o), h.num_hinges)), env(TRACKING_ENV)))]
    lay = StateLayout(h.num_hinges)
    ref_vel = slice(lay.size + lay.hinge_vel.start, lay.size + lay.hinge_vel.stop)  # the reference half of obs
    for lead in args.lead:
        rows.append((f"no learning, + {lead:g} s x reference hinge velocity",
                     score(lambda o, lead=lead: lead * o[:, ref_vel], env(TRACKING_ENV))))
    for run in map(Path, args.run):
        tracker = load_policy(run)  # a training run, or egopose/pretrained/tracker
        state = tracker.state
        rows.append((f"{run.name} (it {state['iteration']}, {state['samples'] / 1e6:.2f}M samples)",
                     score(tracker.act, env(env_config_of(tracker.config)))))
    lines = ["| controller | reward / step | mean episode length (steps) | E_pose, hinges (rad) | falls / min | "
             "residual force (body weights) |", "| --- | --- | --- | --- | --- | --- |"]
    for name, (r, _) in rows:
        lines.append(f"| {name} | {r['reward']:.3f} | {r['episode_len']:.1f} | {r['E_pose_hinges']:.3f} | "
                     f"{r['falls_per_min']:.1f} | {r['force_bw']:.3f} |")
    if len(people) > 1:
        lines += ["", "Per person (mean episode length / falls per min / E_pose):", "",
                  "| controller | " + " | ".join(who for who, _ in people) + " |",
                  "| --- |" + " --- |" * len(people)]
        for name, (_, each) in rows:
            lines.append(f"| {name} | " + " | ".join(f"{r['episode_len']:.1f} / {r['falls_per_min']:.1f} / "
                                                    f"{r['E_pose_hinges']:.3f}" for _, r in each) + " |")
    table = "\n".join(lines)
    head = (f"{'Held-out people' if args.part is None else 'People (' + args.part + ' takes)'}: "
            f"{', '.join(f'{Path(d).name}:{s}' for d, s in specs)} ({len(refs)} takes, {frames} frames); "
            f"{args.episodes_per_take} episodes per take, up to 200 steps"
            + (f"; joint ranges {args.joint_ranges}" if args.joint_ranges else "")
            + ("" if args.self_collision is None else f"; self-collision {'on' if args.self_collision else 'off'}")
            + ".")
    print(head + "\n\n" + table)
    if args.out:
        from egopose.io import write_text

        out = Path(args.out)
        write_text(out / "tracker_eval.md", head + "\n\n" + table + "\n")
        if len(args.run) == 1 and (Path(args.run[0]) / "train_log.csv").exists():
            from egopose.viz.training_curve import plot_training_curve

            plot_training_curve(Path(args.run[0]) / "train_log.csv", out / "tracker_reward_curve.png",
                                "PPO tracking policy")
        print(f"wrote {out / 'tracker_eval.md'}")


if __name__ == "__main__":
    main()
