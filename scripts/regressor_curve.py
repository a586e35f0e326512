"""F's learning curve on the paper-scale data: held-out error against minutes of training video.

    .venv/bin/python scripts/regressor_curve.py --data runs/data/paper-scale --out docs/results/regressor \
        [--minutes 2 10 30] [--test-people EMBEDDED:16 paper-scale:131] [--val-subjects 7 8] [--workers 2] \
        [--scenes 3] [--end-to-end [--scratch-encoder WIDTH] [--encoder-lr 1e-4] [--device cuda]]

Training pool: the single-subject train takes (originals, not mirrors) of every subject of DATA except the
test and validation people, in one seeded random order; each budget trains on the longest prefix within
its minutes (so budgets are nested). Validation people (from the training pool's dataset) pick F's best
step; the test people are never seen. The flow encoder is the shipped one (its training takes: the
embedded dataset's subjects 47, 56, 69, 77). Every take is rendered once in its own seeded lab scene
(ego frames only) and featurised; both are cached, so a rerun resumes. Prints and writes the table of
:mod:`egopose.eval.regressor` per budget and test set, and saves the largest budget's F (+ provenance).

``--scenes N``: the training takes in N seeded lab scenes each (scene 0 is the one above; validation and
test takes keep scene 0 only, so the numbers stay comparable). ``--end-to-end``: the flow encoder is trained
with F on the cached flow (:mod:`egopose.models.end_to_end`; from ``--encoder``'s weights, or from a random
encoder with ``--scratch-encoder``), and the largest budget's encoder is saved beside its F.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the training pool's dataset (paper-scale build)")
    ap.add_argument("--out", required=True, help="folder for regressor_curve.md and the largest F")
    ap.add_argument("--minutes", type=float, nargs="+", default=[2, 10, 30])
    ap.add_argument("--test-people", nargs="+", metavar="DATASET:SUBJECT",
                    default=[f"{Path.home() / '.cache/egopose/datasets/cmu-embedded'}:16"])
    ap.add_argument("--val-subjects", nargs="+", default=["7", "8"])
    ap.add_argument("--exclude-subjects", nargs="+", default=[], metavar="SUBJECT",
                    help="people left out of the training pool (e.g. bandai: a pool of the CMU people only)")
    ap.add_argument("--single-subject-minutes", type=float, default=3.0,
                    help="minutes of the training people's test takes scored as the single-subject set")
    ap.add_argument("--encoder", help="flow encoder folder (default: the shipped estimator's)")
    ap.add_argument("--workers", type=int, default=1, help="processes for rendering and (frozen encoder) ψ")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=1, help="lab scenes per training take (default 1)")
    ap.add_argument("--end-to-end", action="store_true", help="train the encoder with F on the cached flow")
    ap.add_argument("--scratch-encoder", type=int, metavar="WIDTH", help="with --end-to-end: a random encoder")
    ap.add_argument("--encoder-lr", type=float, default=1e-4)
    ap.add_argument("--steps", type=int, help="Adam steps at most per budget (default: 1500-6000 by minutes)")
    ap.add_argument("--window", type=int, help="frames scored per fragment (default 120; 60 end to end)")
    ap.add_argument("--batch", type=int, help="fragments per step (default 16; 4 end to end)")
    ap.add_argument("--val-frames", type=int, default=4096, help="end to end: validation frames per evaluation")
    ap.add_argument("--device", default="cpu", help="end to end: torch device")
    ap.add_argument("--first-subjects", nargs="+", default=[], metavar="SUBJECT",
                    help="these people's training takes come first in the seeded order (every budget starts with them)")
    ap.add_argument("--motion-inputs", action="store_true",
                    help="frozen encoder only: F reads the encoder's ten pretext predictions (head and root motion) "
                         "instead of ψ")
    ap.add_argument("--mirrors", action="store_true",
                    help="also train on the left/right mirror of every training take (minutes count the originals)")
    ap.add_argument("--align-subjects", nargs="+", default=[], metavar="SUBJECT",
                    help="shift these training people's upper-body hinge targets by the median offset from the rest "
                         "of the pool (egopose.models.conventions: a rig's arm convention)")
    ap.add_argument("--context", choices=["bilstm", "window"], default="bilstm",
                    help="F's visual context (RegressorConfig.context): the paper's BiLSTM or a window of ±W frames")
    ap.add_argument("--half-window", type=int, default=10, help="W of --context window")
    ap.add_argument("--val-on", choices=["state", "pose"], default="state",
                    help="what picks F's best step on the validation people (RegressorTrainConfig.val_on)")
    ap.add_argument("--std-floor", type=float, default=0.0,
                    help="no state dimension standardised by less than this × its block's median std (0: off)")
    args = ap.parse_args()
    if args.scratch_encoder and not args.end_to_end:
        ap.error("--scratch-encoder is for --end-to-end")

    from egopose.data.dataset import Dataset
    from egopose.data.protocols import prefix_within, shuffled_takes
    from egopose.data.provenance import write_provenance
    from egopose.models.conventions import convention_offset, upper_body_state_dims
    from egopose.eval.regressor import LOWER_BODY, pose_groups, score_regressor, score_table
    from egopose.sim.features import StateLayout
    from egopose.data.dataset import check_scenes
    from egopose.features.cache import features_for_dirs, features_for_take
    from egopose.features.cnn import EncoderConfig, load_encoder, save_encoder
    from egopose.features.flow import flow_for_take
    from egopose.models.end_to_end import EndToEndConfig, predict, scratch_encoder, train_end_to_end
    from egopose.humanoid.model import Humanoid
    from egopose.io import write_text
    from egopose.models.regressor import RegressorConfig, RegressorTrainConfig, save_regressor, train_regressor
    from egopose.pretrained import pretrained_dir
    from egopose.sim.features import state_vector
    from egopose.video.render import RenderConfig, render_dataset

    h = Humanoid.load()
    ds = Dataset(args.data)
    tests = [(Dataset(d), s) for d, s in (x.rsplit(":", 1) for x in args.test_people)]
    held = {s for _, s in tests}  # by subject id in every dataset: the embedded 16 is the BVH 16 too
    val_subjects = set(args.val_subjects)
    left_out = held | val_subjects | set(args.exclude_subjects)  # nobody here trains F or counts as its training people
    originals = ds.originals()
    rng = np.random.default_rng(args.seed)
    pool = shuffled_takes(ds, "train", left_out, rng)
    pool = sorted(pool, key=lambda n: ds.entry(n)["subject"] not in args.first_subjects)  # stable: order kept within
    train_sets = {m: prefix_within(ds, pool, int(m * 60 * ds.fps)) for m in args.minutes}
    val = [n for n in originals if ds.entry(n)["subject"] in val_subjects]
    single = prefix_within(ds, shuffled_takes(ds, "test", left_out, rng), int(args.single_subject_minutes * 60 * ds.fps))

    if args.motion_inputs and args.end_to_end:
        raise SystemExit("--motion-inputs needs a frozen encoder (not --end-to-end)")
    cfg = RenderConfig(side=False, mp4=False)
    scenes = check_scenes(args.scenes)
    mirror_of = {ds.entry(n)["mirror_of"]: n for n in ds.take_names if "mirror_of" in ds.entry(n)}

    def mirrors_of(takes: list[str]) -> list[str]:  # the mirrors trained on beside ``takes`` (none without --mirrors)
        return [mirror_of[n] for n in takes if n in mirror_of] if args.mirrors else []

    mirrors = mirrors_of(train_sets[max(args.minutes)])
    needed = sorted(set(train_sets[max(args.minutes)]) | set(val) | set(single) | set(mirrors))
    t0 = time.time()
    render_dataset(ds.path, "lab", takes=needed, config=cfg, workers=args.workers, resume=True)
    for k in range(1, scenes):
        render_dataset(ds.path, "lab", takes=train_sets[max(args.minutes)], config=cfg, workers=args.workers,
                       resume=True, scene=k)
    for d, s in tests:
        render_dataset(d.path, "lab", takes=d.originals(s), config=cfg, resume=True)
    t_render = time.time() - t0
    if args.scratch_encoder:
        enc = scratch_encoder(EncoderConfig(width=args.scratch_encoder), seed=args.seed)
    else:
        enc = load_encoder(args.encoder or pretrained_dir("estimator") / "encoder")

    def seq(d, n, k=0):  # (ψ or, end to end, the cached flow; z) of scene k of take n
        t, v = d.take(n), d.scene_dirs("lab", n, k + 1)[k]
        x = flow_for_take(v, enc.flow, mmap=True) if args.end_to_end else features_for_take(v, enc)
        if args.motion_inputs:
            x = enc.motion_from_features(x)
        return x, state_vector(t.qpos, t.qvel)

    t0 = time.time()
    if args.workers > 1 and not args.end_to_end:  # ψ of every take first, in parallel (cached per take)
        enc_dir = Path(args.encoder or pretrained_dir("estimator") / "encoder")
        features_for_dirs([ds.scene_dirs("lab", n, 1)[0] for n in needed]
                          + [d.scene_dirs("lab", n, 1)[0] for d, s in tests for n in d.originals(s)],
                          enc_dir, workers=args.workers, progress=True)
    cache = {n: seq(ds, n) for n in needed}
    extra = {(n, k): seq(ds, n, k) for n in train_sets[max(args.minutes)] for k in range(1, scenes)}
    test_sets = {"single-subject (training people's test takes)": [cache[n] for n in single]}
    for d, s in tests:
        test_sets[f"cross-subject {d.path.name}:{s}"] = [seq(d, n) for n in d.originals(s)]
    t_feat = time.time() - t0

    rows, lines = {}, []
    best = None
    window, batch = (60, 4) if args.end_to_end else (120, 16)
    for m in args.minutes:
        names = list(train_sets[m])
        frames = sum(ds.entry(n)["num_frames"] for n in names)
        names += mirrors_of(train_sets[m])
        seqs = [cache[n] for n in names] + [extra[(n, k)] for n in train_sets[m] for k in range(1, scenes)]
        owners = names + [n for n in train_sets[m] for k in range(1, scenes)]
        if args.align_subjects:  # one rig's arms onto the rest of the pool's convention
            src = [i for i, n in enumerate(owners) if ds.entry(n)["subject"] in args.align_subjects]
            ref = [i for i, n in enumerate(owners) if ds.entry(n)["subject"] not in args.align_subjects]
            dims = upper_body_state_dims(pose_groups(h), StateLayout(h.num_hinges), LOWER_BODY)
            offset = convention_offset([seqs[i][1] for i in ref], [seqs[i][1] for i in src], dims)
            seqs = [(x, z + offset) if i in set(src) else (x, z) for i, (x, z) in enumerate(seqs)]
            print(f"{m:g} min: {len(src)} of {len(seqs)} sequences shifted; largest |offset| "
                  f"{np.abs(offset).max():.3f} rad", flush=True)
        steps = args.steps or int(min(6000, max(1500, 1500 * m / 2)))
        rcfg = RegressorTrainConfig(steps=steps, seed=args.seed, window=args.window or window, batch=args.batch or batch,
                                    std_floor=args.std_floor, val_on=args.val_on)
        t0 = time.time()

        def progress(rec: dict, m=m, t0=t0) -> None:  # one line per validation: a long run shows where it is
            print(f"{m:g} min: step {rec['step']}, loss {rec['loss']:.3f}"
                  + (f", validation {rec['val']:.3f}" if "val" in rec else "") + f", {time.time() - t0:.0f} s",
                  flush=True)

        mcfg = RegressorConfig(feature_dim=enc.config.feature_dim if args.end_to_end else seqs[0][0].shape[1],
                               state_dim=seqs[0][1].shape[1], context=args.context, half_window=args.half_window)
        if args.end_to_end:
            enc_m, tr = train_end_to_end(seqs, enc, rcfg, EndToEndConfig(encoder_lr=args.encoder_lr, eval_every=250,
                                                                         val_frames=args.val_frames, device=args.device),
                                         val=[cache[n] for n in val], callback=progress, model_cfg=mcfg)
            run = lambda x: predict(enc_m, tr, x)[0]
        else:
            enc_m, tr = None, train_regressor(seqs, rcfg, mcfg, val=[cache[n] for n in val], eval_every=250,
                                              callback=progress)
            run = lambda x: tr.predict(x)[0]
        t_train = time.time() - t0
        mean_state = np.concatenate([z for _, z in seqs]).mean(0)
        scene_note = f" × {scenes} scenes" if scenes > 1 else ""
        for label, items in test_sets.items():
            pred = [run(p) for p, _ in items]
            rows[f"{m:g} min ({frames} frames, {len(train_sets[m])} takes{scene_note}) → {label}"] = score_regressor(
                pred, [z for _, z in items], mean_state, h, ds.fps)
        lines.append(f"- {m:g} min: {len(train_sets[m])} takes, {frames} frames, {scenes} scene(s) each"
                     + (", + mirrors" if args.mirrors else "")
                     + (f", {', '.join(args.align_subjects)} aligned" if args.align_subjects else "")
                     + f", {steps} steps at most, trained in {t_train:.0f} s")
        best = (m, tr, train_sets[m], enc_m)
    table = score_table(rows)
    head = (f"F's learning curve (`scripts/regressor_curve.py`): training people = {ds.path.name} minus "
            f"{', '.join(sorted(left_out))}; validation subjects {', '.join(sorted(val_subjects))}; "
            + ("encoder trained end to end with F; " if args.end_to_end else "frozen encoder; ")
            + ("F reads the encoder's ten pretext predictions, not ψ; " if args.motion_inputs else "")
            + (f"window context ±{args.half_window}; " if args.context == "window" else "")
            + (f"best step by pose error; " if args.val_on == "pose" else "") +
            f"rendering {t_render:.0f} s, features {t_feat:.0f} s on this machine (2 cores, shared with training).\n\n"
            + "\n".join(lines))
    print(head + "\n\n" + table)
    out = Path(args.out)
    write_text(out / "regressor_curve.md", head + "\n\n" + table + "\n")
    m, tr, takes, enc_m = best
    takes = list(takes) + mirrors_of(takes)
    info = {"dataset": str(ds.path), "takes": takes, "held_out": sorted(held),
            "validation_subjects": sorted(val_subjects), "minutes": m, "scenes": scenes}
    save_regressor(out / "regressor", tr, info)
    write_provenance(out / "regressor", "regressor", ds, list(takes) + val)
    if enc_m is not None:
        save_encoder(out / "encoder", enc_m, {**info, "end_to_end": {"start": "scratch" if args.scratch_encoder
                                                                     else str(args.encoder or "shipped")}})
        start = None if args.scratch_encoder else Path(args.encoder or pretrained_dir("estimator") / "encoder")
        if start is None or (start / "provenance.json").exists():  # an unknown start stays unknown
            write_provenance(out / "encoder", "encoder", ds, list(takes) + val, parents=[start] if start else [])
    print(f"wrote {out / 'regressor_curve.md'} and {out / 'regressor'}" + (f" and {out / 'encoder'}" if enc_m else ""))


if __name__ == "__main__":
    main()
