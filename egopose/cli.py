"""The ``egopose`` command line. Every subcommand prints where it wrote; bad input exits with 2."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from egopose.errors import InputError

DESCRIPTION = """Ego-pose estimation and forecasting as real-time PD control (Yuan & Kitani, ICCV 2019).

Start with 'egopose demo'. Data flows: mocap -> humanoid -> dataset -> (video, features, policy) -> results."""


def _add_mapping(p):
    p.add_argument("--mapping", metavar="FILE", help="YAML/JSON joint mapping for rigs the name conventions "
                   "do not cover (keys: joints {source joint: role}, unit, up); see docs/mocap.md")


def _add_ppo_args(p) -> None:
    """The PPO run options shared by ``train tracker`` and ``train estimator``."""
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--steps", type=int, default=50_000, help="samples per iteration (paper: 50k)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--envs", type=int, default=16, help="environments per worker")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--minutes", type=float, help="stop after this much wall time (checkpointed)")
    p.add_argument("--ray-address", metavar="ADDR", help="run rollout workers on this Ray cluster ('local' starts one)")
    p.add_argument("--action-std", type=float, metavar="SIGMA",
                   help="σ of the policy's fixed Gaussian, rad (default: 0.316, σ² = 0.1 as the paper's text reads)")
    p.add_argument("--smooth-temporal", type=float, default=0.0, metavar="LAMBDA",
                   help="weight of the action-smoothness term ‖μ(s_t) − μ(s_t+1)‖² in the policy loss (default 0)")
    p.add_argument("--smooth-spatial", type=float, default=0.0, metavar="LAMBDA",
                   help="weight of ‖μ(s) − μ(s + ε)‖², ε ~ N(0, 0.05²) on the normalised state (default 0)")
    p.add_argument("--action-l2", type=float, default=0.0, metavar="LAMBDA",
                   help="weight of the action-magnitude term ‖μ(s)‖² in the policy loss: shrinks a residual "
                        "policy's correction (default 0)")


def _ppo_kwargs(args) -> dict:
    """TrainConfig fields from :func:`_add_ppo_args`'s options."""
    import dataclasses

    from egopose.rl.ppo import PPOConfig

    ppo = dataclasses.replace(PPOConfig(), smooth_temporal=args.smooth_temporal, smooth_spatial=args.smooth_spatial,
                              action_l2=args.action_l2)
    if args.action_std is not None:
        ppo = dataclasses.replace(ppo, action_std=args.action_std)
    return dict(iterations=args.iterations, steps_per_iter=args.steps, num_workers=args.workers,
                envs_per_worker=args.envs, seed=args.seed, ppo=ppo,
                time_limit_s=None if args.minutes is None else 60 * args.minutes, ray_address=args.ray_address)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="egopose", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    from egopose import __version__

    ap.add_argument("--version", action="version", version=f"egopose {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", help="estimate held-out takes from egocentric video with the pretrained model",
                       description="The main job, end to end on the embedded data (CMU clips from envpool-assets): "
                       "build the dataset, render one take beside its source skeleton and its egocentric video in a "
                       "lab and a wild scene (contact sheet), then render the egocentric video of the held-out "
                       "subject's takes, estimate their motion with the pretrained model (models/estimator), print "
                       "the metrics table (Ours, PoseReg, fail-safe ablations) and write an mp4 of the estimate "
                       "beside the ground truth and the egocentric video.")
    p.add_argument("--out", default="egopose-demo", help="folder for the demo's outputs (default: ./egopose-demo)")
    p.add_argument("--data", help="dataset folder (default: $EGOPOSE_HOME/datasets/cmu-embedded)")
    p.add_argument("--frames", type=int, help="use only the first N frames of each take (default: all)")
    p.add_argument("--model", metavar="DIR", help="estimation model (default: the shipped models/estimator)")
    p.set_defaults(func=cmd_demo)

    hum = sub.add_parser("humanoid", help="build or inspect MuJoCo humanoids").add_subparsers(
        dest="action", metavar="ACTION", required=True)
    p = hum.add_parser("build", help="build an MJCF humanoid from a BVH skeleton",
                       description="Build an MJCF humanoid from a skeleton by the paper's rules (docs/humanoid.md): "
                       "one body per kept joint, free root, 3 hinges per joint (1 at knees and elbows), capsules "
                       "and box feet, PD gains by body group.")
    p.add_argument("--bvh", required=True, metavar="FILE", help="skeleton source: a .bvh (or .amc with its .asf)")
    p.add_argument("--out", required=True, metavar="FILE", help="MJCF file to write")
    _add_mapping(p)
    p.set_defaults(func=cmd_humanoid_build)
    p = hum.add_parser("info", help="print bodies, DoFs, gains and masses",
                       description="Print a humanoid's bodies, DoFs, PD gains, torque limits and masses.")
    p.add_argument("--model", metavar="FILE", help="MJCF file (default: the shipped CMU humanoid)")
    p.set_defaults(func=cmd_humanoid_info)

    moc = sub.add_parser("mocap", help="import or show motion capture").add_subparsers(
        dest="action", metavar="ACTION", required=True)
    p = moc.add_parser("import", help="retarget mocap files onto the humanoid",
                       description="Read BVH, CMU ASF/AMC or EPMOCAP1 files, retarget every take onto the humanoid "
                       "(30 Hz qpos, feet on the floor, qvel by finite differences) and write a dataset folder.")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--humanoid", metavar="FILE", help="target MJCF (default: the shipped CMU humanoid)")
    _add_mapping(p)
    p.set_defaults(func=cmd_mocap_import)
    p = moc.add_parser("show", help="render a take beside its source skeleton (mp4 + PNG strip)",
                       description="Render the humanoid playing TAKE (a take name in the dataset, or a mocap file) "
                       "with the source skeleton's joints beside it: FILE.mp4 and FILE.png (a strip of frames).")
    p.add_argument("take", metavar="TAKE")
    p.add_argument("--out", required=True, metavar="FILE", help="output path; .mp4 and .png are written")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--frames", type=int, help="render only the first N frames")
    p.add_argument("--size", default="480x360", help="WIDTHxHEIGHT (default 480x360)")
    _add_mapping(p)
    p.set_defaults(func=cmd_mocap_show)

    tr = sub.add_parser("train", help="train policies").add_subparsers(dest="action", metavar="ACTION", required=True)
    p = tr.add_parser("tracker", help="PPO tracking policy on reference motion (state + next reference frame)",
                      description="Train the motion-imitation tracking policy with PPO on the dataset's training takes "
                      "(single-subject 80 %% parts), locally with worker processes or on a Ray cluster. Resumes "
                      "from OUT/checkpoint when it exists.")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--out", required=True, metavar="DIR")
    _add_ppo_args(p)
    p.set_defaults(func=cmd_train_tracker)
    p = tr.add_parser("regressor", help="state regressor F (BiLSTM + MLP on psi) for an estimation model",
                      description="Train the state regressor F (paper Sec. 3.1) on the lab video of the training takes "
                      "(every subject's first 80 %%, the --held-out subject left out), with MSE; also trains 3 "
                      "cross-fitted copies whose outputs on the training takes become the estimation policy's "
                      "training guides. Writes MODEL/encoder, MODEL/regressor, MODEL/guides_train.npz, "
                      "MODEL/model.json. Needs rendered video and a flow encoder (egopose video render; "
                      "egopose features train-encoder).")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--model", required=True, metavar="DIR", help="estimation model folder to write")
    p.add_argument("--held-out", metavar="SUBJECT", help="subject left out of training (default: 16 when present)")
    p.add_argument("--encoder", metavar="DIR", help="flow encoder (default: DATASET/features/encoder)")
    p.add_argument("--steps", type=int, default=1000, help="Adam steps at most per regressor (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_train_regressor)
    p = tr.add_parser("estimator", help="PPO estimation policy pi(a | z, phi) of an estimation model",
                      description="Train the estimation policy with PPO on the training takes of MODEL (written by "
                      "'egopose train regressor'): 200-frame episodes from the ground-truth state, observation z_t + "
                      "the regressor's estimate and visual context for the next frame, reward Eq. 2-6 against the "
                      "ground truth. Resumes from MODEL/policy/checkpoint when it exists.")
    p.add_argument("--model", required=True, metavar="DIR")
    p.add_argument("--init-from", metavar="DIR", help="warm start from a tracking policy (e.g. models/tracker)")
    p.add_argument("--start-from-estimate", type=float, default=0.0, metavar="P",
                   help="probability that an episode starts in the regressor's estimate instead of the ground "
                   "truth (default 0: the paper's ground-truth starts)")
    _add_ppo_args(p)
    p.set_defaults(func=cmd_train_estimator)

    p = sub.add_parser("estimate", help="estimate the wearer's 3D motion from an egocentric video",
                       description="Estimate the camera wearer's pose sequence from egocentric VIDEO: optical flow, CNN "
                       "features, the state regressor F, then the estimation policy under physics with the value "
                       "fail-safe (paper Sec. 3.3). VIDEO is a video file (mp4/avi/mov/..., resampled to 30 fps), a "
                       "rendered or imported take folder (with ego.npy), or an ego.npy. Writes OUT (.npz: qpos, "
                       "joint positions, the regressor's estimate, values, resets) and optionally a BVH.")
    p.add_argument("video", metavar="VIDEO")
    p.add_argument("--model", metavar="DIR", help="estimation model folder (default: the shipped models/estimator)")
    p.add_argument("--out", required=True, metavar="FILE", help="result .npz")
    p.add_argument("--bvh", metavar="FILE", help="also write the estimate as BVH (cm, Y up)")
    p.add_argument("--failsafe", choices=["value", "none", "fallen"], default="value",
                   help="value: reset when V(s) < kappa * running mean (default); none; fallen: reset once fallen")
    p.add_argument("--kappa", type=float, default=0.6, help="fail-safe threshold (default 0.6)")
    p.add_argument("--fps", type=float, help="the video file's true frame rate, overriding its metadata")
    p.set_defaults(func=cmd_estimate)
    p = sub.add_parser("eval", help="estimation tables (paper Table 1) on a protocol of the dataset",
                       description="Run the estimation model on a protocol's test takes and write OUT/estimation.md, "
                       "OUT/estimation.csv, OUT/estimation_per_take.csv and a per-joint error plot per protocol: Ours, "
                       "PoseReg, and the fail-safe ablations (no fail-safe, naive reset). Protocols "
                       "(egopose/eval/protocols.py): single-subject (training subjects' last 20 %%), cross-subject "
                       "(the held-out subject), wild (both, rendered in outdoor scenes with camera effects).")
    p.add_argument("--protocol", nargs="+", choices=["single-subject", "cross-subject", "wild"],
                   default=["single-subject", "cross-subject", "wild"])
    p.add_argument("--model", metavar="DIR", help="estimation model folder (default: the shipped models/estimator)")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset, with its video)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--frames", type=int, help="score only the first N frames of each take (quick runs)")
    p.add_argument("--no-ablation", action="store_true", help="only Ours and PoseReg")
    p.set_defaults(func=cmd_eval)

    vid = sub.add_parser("video", help="render egocentric video, import real video, contact sheets").add_subparsers(
        dest="action", metavar="ACTION", required=True)
    p = vid.add_parser("render", help="render a dataset's takes: egocentric frames, side view, 2D keypoints",
                       description="Play every take (or --takes) back kinematically at 30 fps in a seeded procedural "
                       "scene and render the head-mounted camera (ego.npy + ego.mp4), a side view (side.mp4) and the "
                       "side view's 2D keypoints (keypoints.npy, 15 OpenPose BODY_25 joints) into "
                       "DATASET/video/<family>/<take>/. 'lab': indoor rooms; 'wild': outdoor scenes with camera "
                       "noise, motion blur, mounting wobble and exposure shifts.")
    p.add_argument("dataset", nargs="?", metavar="DATASET", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--family", choices=["lab", "wild", "both"], default="both", help="scene family (default both)")
    p.add_argument("--seed", type=int, default=0, help="base seed; each take's is derived from it and its name")
    p.add_argument("--size", default="128x128", help="egocentric WIDTHxHEIGHT (default 128x128)")
    p.add_argument("--side-size", default="160x120", help="side view WIDTHxHEIGHT (default 160x120)")
    p.add_argument("--takes", nargs="+", metavar="NAME", help="only these takes")
    p.add_argument("--out", metavar="DIR", help="output root (default: DATASET/video)")
    p.set_defaults(func=cmd_video_render)
    p = vid.add_parser("import", help="import real videos as egocentric frames (30 fps)",
                       description="Decode videos (any container/codec FFmpeg reads), resample them to 30 fps "
                       "(nearest frame in time), centre-crop to the target aspect and resize; write "
                       "DIR/<file stem>/ego.npy + meta.json. Every file is checked before anything is written. "
                       "A video whose frame rate is missing or cannot be trusted is refused unless --fps is given.")
    p.add_argument("videos", nargs="+", metavar="VIDEO")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--size", default="128x128", help="output WIDTHxHEIGHT (default 128x128)")
    p.add_argument("--fps", type=float, metavar="F", help="the input's true frame rate (overrides its metadata)")
    p.set_defaults(func=cmd_video_import)
    p = vid.add_parser("show", help="contact sheet of a take: frames, optical flow, side view with keypoints",
                       description="Write a PNG: for the lab and the wild rendering of TAKE, egocentric frames, their "
                       "optical flow (hue = direction, brightness = magnitude) and the side view with its 2D "
                       "keypoints. Renders the take first if it has not been. TAKE may also be a rendered or "
                       "imported take folder (then only that one is shown).")
    p.add_argument("take", metavar="TAKE")
    p.add_argument("--out", required=True, metavar="FILE", help="PNG to write")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--frames", type=int, default=6, help="columns (default 6)")
    p.add_argument("--seed", type=int, default=0, help="base seed when the take must be rendered first")
    p.set_defaults(func=cmd_video_show)

    add_features_parser(sub)

    dat = sub.add_parser("data", help="build or inspect datasets").add_subparsers(
        dest="action", metavar="ACTION", required=True)
    p = dat.add_parser("build", help="build the embedded dataset, or one from your BVH folder",
                       description="Build a dataset (docs/dataset.md): with no --bvh, the embedded CMU clips of "
                       "envpool-assets (subjects 16, 47, 56, 69, 77), stitched into long takes; with --bvh DIR, "
                       "every .bvh/.amc in DIR, subject ids from the first number in each file name.")
    p.add_argument("--bvh", metavar="DIR", help="folder of your own mocap files")
    p.add_argument("--out", metavar="DIR", help="dataset folder (default: $EGOPOSE_HOME/datasets/cmu-embedded)")
    p.add_argument("--stitch", action="store_true", help="with --bvh: stitch each subject's files into one take")
    _add_mapping(p)
    p.set_defaults(func=cmd_data_build)
    p = dat.add_parser("info", help="print a dataset's takes and splits",
                       description="Print a dataset's subjects, takes, frames and the single-subject (80/20) and "
                       "cross-subject splits. Builds the embedded dataset first if it is asked for and missing.")
    p.add_argument("dir", nargs="?", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.set_defaults(func=cmd_data_info)
    return ap


def add_features_parser(sub):
    fea = sub.add_parser("features", help="optical flow and CNN features psi of egocentric video").add_subparsers(
        dest="action", metavar="ACTION", required=True)
    p = fea.add_parser("compute", help="precompute flow and psi (T, 128) for every rendered take (cached)",
                       description="Compute optical flow and the flow encoder's features psi for every take with "
                       "DATASET/video/<family>/<take>/ego.npy; cached beside it (flow_*.npy, psi_*.npy) and "
                       "reused until the frames, the flow config or the encoder change.")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder with rendered or imported video")
    p.add_argument("--family", choices=["lab", "wild"], help="only this video family (default: both)")
    p.add_argument("--encoder", metavar="DIR", help="flow encoder folder (default: DATASET/features/encoder)")
    p.set_defaults(func=cmd_features_compute)
    p = fea.add_parser("train-encoder", help="train the flow CNN from scratch on a motion pretext task",
                       description="Train the ResNet-18-style flow encoder to regress the wearer's head and root "
                       "velocities from each frame's flow (single-subject train takes; test takes validate). "
                       "Writes DIR/encoder.safetensors and DIR/encoder.json.")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder with rendered video")
    p.add_argument("--out", metavar="DIR", required=True, help="folder for the encoder")
    p.add_argument("--family", choices=["lab", "wild"], default="lab", help="video family to train on (default lab)")
    p.add_argument("--epochs", type=int, default=10, help="epochs (default 10)")
    p.add_argument("--samples", type=int, default=4096, help="frames drawn per epoch (default 4096)")
    p.add_argument("--width", type=int, default=16, help="base width; 64 is ResNet-18's (default 16)")
    p.add_argument("--seed", type=int, default=0, help="seed for initialisation and sampling (default 0)")
    p.add_argument("--held-out", metavar="SUBJECT", help="leave this subject out of training entirely (the "
                   "estimation model's cross-subject protocol; see egopose/eval/protocols.py)")
    p.set_defaults(func=cmd_features_train_encoder)


def cmd_features_compute(args) -> None:
    from egopose.features.cache import default_encoder_dir, features_for_dataset

    enc = args.encoder or default_encoder_dir(args.dataset)
    out = features_for_dataset(args.dataset, enc, args.family, progress=True)
    print(f"wrote psi for {len(out)} take videos with encoder {enc}: "
          f"{Path(args.dataset) / 'video'}/<family>/<take>/{next(iter(out.values())).name}")


def cmd_features_train_encoder(args) -> None:
    from tqdm import tqdm

    from egopose.features.cache import train_encoder_for_dataset
    from egopose.features.cnn import EncoderConfig, TrainConfig

    def report(rec: dict) -> None:
        val = f", val {rec['val_mse']:.3f}" if "val_mse" in rec else ""
        tqdm.write(f"epoch {rec['epoch']}: loss {rec['loss']:.3f}{val}")

    takes = None
    if args.held_out is not None:
        from egopose.eval.protocols import training_takes

        takes = training_takes(_dataset(args.dataset), args.held_out)
    trained = train_encoder_for_dataset(
        args.dataset, args.out, args.family, EncoderConfig(width=args.width),
        TrainConfig(epochs=args.epochs, samples_per_epoch=args.samples, seed=args.seed), callback=report, progress=True,
        train_takes=takes)
    print(f"wrote {Path(args.out) / 'encoder.safetensors'} and {Path(args.out) / 'encoder.json'} "
          f"(sha256 {trained.weights_sha256[:12]})")


# ---- commands ----------------------------------------------------------------------------------------

def cmd_humanoid_build(args) -> None:
    from egopose.humanoid.builder import build_mjcf
    from egopose.humanoid.model import Humanoid
    from egopose.io import atomic_path
    from egopose.mocap.load import load_motions

    motion, roles = load_motions(args.bvh, args.mapping)[0]
    xml = build_mjcf(motion, roles, model_name=Path(args.out).stem, source_note=f"source skeleton: {args.bvh}")
    with atomic_path(args.out) as tmp:
        tmp.write_text(xml)
        Humanoid.load(tmp)  # refuse to publish a model MuJoCo cannot load
    h = Humanoid.load(args.out)
    print(h.info())
    print(f"\nwrote {args.out}")


def cmd_humanoid_info(args) -> None:
    from egopose.humanoid.model import Humanoid

    print(Humanoid.load(args.model).info())


def cmd_mocap_import(args) -> None:
    from egopose.data.build import build_dataset
    from egopose.humanoid.model import Humanoid

    h = Humanoid.load(args.humanoid)
    ds = build_dataset(args.out, [Path(f) for f in args.files], humanoid=h, mapping=args.mapping,
                       stitch_clips=False, source_label="egopose mocap import")
    print(ds.summary())
    print(f"\nwrote {ds.path}")


def _dataset(path):
    from egopose.data.build import build_embedded, default_dataset_dir
    from egopose.data.dataset import Dataset

    if path:
        return Dataset(path)
    d = default_dataset_dir()
    if not (d / "manifest.json").exists():
        print(f"building the embedded dataset in {d} ...", file=sys.stderr)
        return build_embedded(d)
    return Dataset(d)


def _parse_size(s: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in s.lower().split("x"))
        assert w > 0 and h > 0
        return w, h
    except (ValueError, AssertionError):
        raise InputError(None, f"--size must look like 480x360, got {s!r}") from None


def _show(take: str, out: Path, data, frames, size, mapping=None) -> dict:
    from egopose.humanoid.model import Humanoid
    from egopose.viz.mocap_show import render_take

    h = Humanoid.load()
    p = Path(take)
    if p.suffix.lower() in (".bvh", ".amc", ".bin") or p.exists():
        from egopose.mocap.load import load_motions
        from egopose.mocap.retarget import retarget

        motion, roles = load_motions(p, mapping)[0]
        ref = retarget(motion, roles, h)
        qpos, src, title = ref.qpos, ref.source_pos, p.name
    else:
        ds = _dataset(data)
        if take not in ds.take_names:
            raise InputError(ds.path, f"no take {take!r}; takes: {', '.join(ds.take_names)}")
        t = ds.take(take)
        qpos, src, title = t.qpos, t.source_pos, take
    if frames:
        qpos, src = qpos[:frames], (None if src is None else src[:frames])
    w, hh = _parse_size(size)
    return render_take(h, qpos, source_pos=src, out_mp4=out.with_suffix(".mp4"), out_png=out.with_suffix(".png"),
                       width=w, height=hh, title=title)


def cmd_mocap_show(args) -> None:
    res = _show(args.take, Path(args.out), args.data, args.frames, args.size, args.mapping)
    print(f"wrote {res['mp4']} and {res['png']} ({res['frames']} frames)")


def cmd_data_build(args) -> None:
    from egopose.data.build import build_dataset, build_embedded, default_dataset_dir, mocap_files_in

    if args.bvh:
        if not args.out:
            raise InputError(None, "--out is required with --bvh")
        ds = build_dataset(args.out, mocap_files_in(args.bvh), mapping=args.mapping, stitch_clips=args.stitch,
                           source_label=f"egopose data build --bvh {args.bvh}")
    else:
        ds = build_embedded(args.out or default_dataset_dir())
    print(ds.summary())
    print(f"\nwrote {ds.path}")


def cmd_train_tracker(args) -> None:
    from egopose.rl.tracking import TRACKING_ENV, single_subject_takes
    from egopose.rl.trainer import TrainConfig, Trainer

    ds = _dataset(args.data)
    cfg = TrainConfig(dataset=str(ds.path), takes=tuple(single_subject_takes(ds, "train")), out=args.out,
                      env=TRACKING_ENV, **_ppo_kwargs(args))
    rows = Trainer(cfg).train()
    last = rows[-1] if rows else {}
    print(f"trained to iteration {last.get('iteration', '?')} ({last.get('samples', 0)} samples); "
          f"wrote {args.out}/checkpoint and {args.out}/train_log.csv")


def cmd_train_regressor(args) -> None:
    from tqdm import tqdm

    from egopose.models.estimator import train_regressor_for_dataset
    from egopose.models.regressor import RegressorTrainConfig

    def report(r: dict) -> None:
        if r["step"] % 500 == 0 or r["step"] == args.steps:
            who = r.get("model") or f"fold {r.get('fold')}"
            tqdm.write(f"{who}: step {r['step']} loss {r['loss']:.2f}")

    ds = _dataset(args.data)
    rec = train_regressor_for_dataset(ds.path, args.model, args.held_out, args.encoder,
                                      RegressorTrainConfig(steps=args.steps, seed=args.seed), callback=report)
    print(f"trained F on {', '.join(rec['training_takes'])} (held out: subject {rec['held_out_subject']}); "
          f"wrote {args.model}/regressor, {args.model}/encoder, {args.model}/guides_train.npz")


def cmd_train_estimator(args) -> None:
    import dataclasses
    import json

    from egopose.rl.estimation import ESTIMATION_ENV
    from egopose.rl.trainer import TrainConfig, Trainer

    model = Path(args.model)
    meta_path = model / "model.json"
    if not meta_path.exists():
        raise InputError(meta_path, "missing: train the regressor first ('egopose train regressor --model DIR')")
    meta = json.loads(meta_path.read_text())
    cfg = TrainConfig(dataset=meta["dataset"], takes=tuple(meta["training_takes"]), out=str(model / "policy"),
                      guides=str(model / "guides_train.npz"),
                      env=dataclasses.replace(ESTIMATION_ENV, init_from_guide=args.start_from_estimate),
                      **_ppo_kwargs(args),
                      init_from=args.init_from)
    rows = Trainer(cfg).train()
    last = rows[-1] if rows else {}
    print(f"trained to iteration {last.get('iteration', '?')} ({last.get('samples', 0)} samples); "
          f"wrote {model}/policy/checkpoint and {model}/policy/train_log.csv")


def default_model_dir() -> Path:
    """The pretrained estimation model shipped in the repository."""
    return Path(__file__).resolve().parent.parent / "models" / "estimator"


def _read_frames(path: Path, fps: float | None):
    import numpy as np

    from egopose.features.flow import FRAMES_FILE, load_frames
    from egopose.video.io import import_video

    if not path.exists():
        raise InputError(path, "missing: no such file or folder")
    if path.is_dir():
        if not (path / FRAMES_FILE).exists():
            raise InputError(path, f"a take folder needs {FRAMES_FILE} (render or import the video first)")
        return np.asarray(load_frames(path))
    if path.suffix == ".npy":
        try:
            return np.load(path, mmap_mode="r")
        except (ValueError, OSError) as e:
            raise InputError(path, f"not a readable .npy array ({e})") from None
    return import_video(path, input_fps=fps)


def cmd_estimate(args) -> None:
    from egopose.infer.estimate import EstimationModel, estimate, save_estimate, write_estimate_bvh

    t0 = time.time()
    model = EstimationModel.load(args.model or default_model_dir())
    src = Path(args.video)
    frames = _read_frames(src, args.fps)
    est = estimate(model, frames, mode=args.failsafe, kappa=args.kappa, path=src)
    for w in est.warnings:
        print(f"egopose: warning: {w}", file=sys.stderr)
    save_estimate(args.out, est, model.humanoid, source=str(src))
    msg = f"wrote {args.out} ({len(est.qpos)} frames, {est.num_resets} fail-safe resets, {time.time() - t0:.1f} s)"
    if args.bvh:
        write_estimate_bvh(args.bvh, model.humanoid, est.qpos)
        msg += f" and {args.bvh}"
    print(msg)


def cmd_eval(args) -> None:
    from egopose.eval.experiments import METHODS, plot_per_joint, run_protocol, table_markdown, write_tables
    from egopose.infer.estimate import EstimationModel

    model = EstimationModel.load(args.model or default_model_dir())
    ds = _dataset(args.data)
    _ensure_video(ds, args.protocol, model.meta.get("held_out_subject"))
    methods = ("Ours", "PoseReg") if args.no_ablation else tuple(METHODS)
    out = Path(args.out)
    tables, per_take = {}, {}
    for proto in args.protocol:
        tables[proto], per_take[proto] = run_protocol(model, ds, proto, methods, args.frames, progress=True)
        print(table_markdown(tables[proto], proto))
        plot_per_joint(out / f"per_joint_{proto}.png", per_take[proto], model.humanoid,
                       f"Per-joint error, {proto} protocol")
    info = {"model": str(model.path), "dataset": str(ds.path), "held-out subject": model.meta.get("held_out_subject"),
            "frames per take": args.frames or "all",
            "command": "egopose eval " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "egopose eval"}
    paths = write_tables(out, tables, per_take, info)
    print("wrote " + ", ".join(str(p) for p in paths) + f" and {out}/per_joint_<protocol>.png")


def _ensure_video(ds, protocols, held_out=None) -> None:
    """Render the protocol takes' video (and nothing else) if it is missing."""
    from egopose.eval.protocols import eval_set
    from egopose.video.render import render_dataset

    for proto in protocols:
        es = eval_set(ds, proto, held_out)
        missing = [n for n in es.takes if not (ds.path / "video" / es.family / n / "meta.json").exists()]
        if missing:
            print(f"rendering {es.family} video of {', '.join(missing)} ...", file=sys.stderr)
            render_dataset(ds.path, es.family, seed=0, takes=missing, progress=True)


def cmd_video_render(args) -> None:
    import json

    from egopose.video.render import RenderConfig, render_dataset

    ds = _dataset(args.dataset)
    cfg = RenderConfig(ego_size=_parse_size(args.size), side_size=_parse_size(args.side_size))
    families = ["lab", "wild"] if args.family == "both" else [args.family]
    t0 = time.time()
    for fam in families:
        outs = render_dataset(ds.path, fam, seed=args.seed, takes=args.takes, config=cfg, out_root=args.out)
        for o in outs:
            m = json.loads((o / "meta.json").read_text())
            ms = m["ms_per_frame"]
            print(f"wrote {o} ({m['num_frames']} frames; ego {ms['ego']:.1f} ms/frame, side {ms['side']:.1f} ms/frame)")
    print(f"rendered in {time.time() - t0:.1f} s")


def cmd_video_import(args) -> None:
    import json

    from egopose.video.io import import_videos

    outs = import_videos(args.videos, args.out, size=_parse_size(args.size), input_fps=args.fps)
    for src, o in zip(args.videos, outs):
        m = json.loads((o / "meta.json").read_text())
        print(f"wrote {o} ({m['num_frames']} frames at 30 fps from {m['source_frames']} at {m['source_fps']:g} fps "
              f"of {src})")


def cmd_video_show(args) -> None:
    from egopose.video.render import render_dataset
    from egopose.video.show import contact_sheet

    p = Path(args.take)
    if p.is_dir() and (p / "meta.json").exists():
        out = contact_sheet(p, None, args.out, frames=args.frames)
    else:
        ds = _dataset(args.data)
        if args.take not in ds.take_names:
            raise InputError(ds.path, f"no take {args.take!r}; takes: {', '.join(ds.take_names)}")
        dirs = []
        for fam in ("lab", "wild"):
            d = ds.path / "video" / fam / args.take
            if not (d / "meta.json").exists():
                print(f"rendering {args.take} ({fam}) first ...", file=sys.stderr)
                render_dataset(ds.path, fam, seed=args.seed, takes=[args.take])
            dirs.append(d)
        out = contact_sheet(dirs[0], dirs[1], args.out, frames=args.frames)
    print(f"wrote {out}")


def cmd_data_info(args) -> None:
    print(_dataset(args.dir).summary())


def cmd_demo(args) -> None:
    import numpy as np

    from egopose.data.build import build_embedded, default_dataset_dir
    from egopose.eval.experiments import combine, evaluate_take, plot_per_joint, table_markdown, write_tables
    from egopose.eval.protocols import eval_set
    from egopose.infer.estimate import EstimationModel
    from egopose.video.render import render_dataset
    from egopose.video.show import contact_sheet
    from egopose.viz.estimate_video import render_estimate_video

    t0 = time.time()
    out = Path(args.out)
    ds = build_embedded(args.data or default_dataset_dir())
    print(ds.summary())
    print(f"\nbuilt {ds.path} in {time.time() - t0:.1f} s")
    model = EstimationModel.load(args.model or default_model_dir())
    held = model.meta.get("held_out_subject")
    train = [n for s in ds.subjects for n in ds.split("single-subject", s)["train"]]
    take = min(train, key=lambda n: ds.entry(n)["num_frames"])  # the shortest: a quick look at the data
    res = _show(take, out / f"{take}", str(ds.path), min(args.frames or 150, 150), "480x360")
    print(f"wrote {res['mp4']} and {res['png']} ({res['frames']} frames of take {take} beside its source skeleton)")
    dirs = [render_dataset(ds.path, fam, seed=0, takes=[take], progress=True)[0] for fam in ("lab", "wild")]
    sheet = contact_sheet(dirs[0], dirs[1], out / f"{take}_video.png", frames=6)
    print(f"wrote {dirs[0]} and {dirs[1]} (egocentric video, side view, keypoints) and the contact sheet {sheet}")

    es = eval_set(ds, "cross-subject", held)
    _ensure_video(ds, ["cross-subject"], held)
    print(f"\nestimating the held-out subject {held}'s takes ({', '.join(es.takes)}) from lab video with "
          f"{model.path} ...")
    t1 = time.time()
    results = [evaluate_take(model, ds, n, es.family, frames=args.frames, keep_qpos=True) for n in es.takes]
    frames = sum(r.frames for r in results)
    t_est = time.time() - t1
    table = combine(results)
    print(table_markdown(table, f"cross-subject (subject {held}, {frames} frames; estimated in {t_est:.1f} s, all "
                                f"{len(table)} methods)"))
    write_tables(out, {"cross-subject": table}, {"cross-subject": results},
                 {"model": str(model.path), "dataset": str(ds.path), "held-out subject": held,
                  "frames per take": args.frames or "all", "command": "egopose demo"})
    plot_per_joint(out / "per_joint_cross-subject.png", results, model.humanoid,
                   f"Per-joint error, held-out subject {held}")
    first = results[0]
    ego = np.load(ds.path / "video" / es.family / first.take / "ego.npy", mmap_mode="r")
    mp4 = render_estimate_video(model.humanoid, first.qpos["Ours"], ds.take(first.take).qpos[:first.frames], ego,
                                out / f"{first.take}_estimate.mp4", title="(Ours)", resets=first.resets["Ours"])
    print(f"wrote {out}/estimation.md, {out}/estimation.csv, {out}/per_joint_cross-subject.png and {mp4} "
          "(egocentric input | estimate | ground truth)")
    print(f"demo done in {time.time() - t0:.1f} s")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except InputError as e:
        print(f"egopose: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("egopose: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
