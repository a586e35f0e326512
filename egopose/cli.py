"""The ``egopose`` command line: it parses arguments and calls one job of :mod:`egopose.pipelines` per command.

Every command prints where it wrote; bad input exits with 2.
"""

from __future__ import annotations

import argparse
import os
import sys

from egopose.errors import InputError, OutputError

DESCRIPTION = """Ego-pose estimation and forecasting as real-time PD control (Yuan & Kitani, ICCV 2019).

Start with 'egopose demo'. Data flows: mocap -> humanoid -> dataset -> (video, features, policy) -> results."""


def _size(s: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` -> (width, height), both positive (an argparse type)."""
    try:
        w, h = (int(x) for x in s.lower().split("x"))
        assert w > 0 and h > 0
        return w, h
    except (ValueError, AssertionError):
        raise argparse.ArgumentTypeError(f"--size must look like 480x360, got {s!r}") from None


def _number(low: float = 0.0, high: float | None = None, positive: bool = False):
    """An argparse type: a finite float in [low, high] (``positive``: > low), else a usage error (exit 2)."""
    import math

    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            v = math.nan
        ok = math.isfinite(v) and (v > low if positive else v >= low) and (high is None or v <= high)
        if not ok:
            want = f"> {low:g}" if positive else f">= {low:g}"
            raise argparse.ArgumentTypeError(f"expected a number {want}" + (f" and <= {high:g}" if high is not None
                                                                             else "") + f", got {s!r}")
        return v

    return parse


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser that also enforces the options that are required but have a deprecated alias
    (argparse's ``required`` cannot see the alias)."""

    def parse_known_args(self, args=None, namespace=None):
        ns, rest = super().parse_known_args(args, namespace)
        for a in self._actions:
            if getattr(a, "required_with_alias", False) and getattr(ns, a.dest, None) is None:
                self.error(f"the following arguments are required: {a.option_strings[0]}")
        return ns, rest


class _DeprecatedAlias(argparse.Action):
    """A hidden old name of an option: it still works, with a warning naming the new one."""

    def __init__(self, option_strings, dest, new: str = "", **kwargs):
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"egopose: warning: {option_string} is deprecated here, use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _add_out(p, help: str, deprecated: str | None = None) -> None:
    """The command's main output, ``--out DIR`` (required); ``deprecated``: its old name, hidden."""
    out = p.add_argument("--out", metavar="DIR", required=deprecated is None, help=help)
    if deprecated:
        out.required_with_alias = True
        p.add_argument(deprecated, dest="out", metavar="DIR", action=_DeprecatedAlias, new="--out",
                       help=argparse.SUPPRESS)


def _add_mapping(p):
    p.add_argument("--mapping", metavar="FILE", help="YAML/JSON joint mapping for rigs the name conventions "
                   "do not cover (keys: joints {source joint: role}, unit, up); see docs/mocap.md")


def _add_ppo_args(p) -> None:
    """The PPO run options shared by ``train tracker`` and ``train estimator`` (:class:`egopose.pipelines.PPORun`)."""
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--steps", type=int, default=50_000, help="samples per iteration (paper: 50k)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--envs", type=int, default=16, help="environments per worker")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--minutes", type=_number(positive=True), help="stop after this much wall time (checkpointed)")
    p.add_argument("--ray-address", metavar="ADDR", help="run rollout workers on this Ray cluster ('local' starts one)")
    p.add_argument("--action-std", type=_number(positive=True), metavar="SIGMA",
                   help="σ of the policy's fixed Gaussian, rad (default: 0.316, σ² = 0.1 as the paper's text reads)")
    p.add_argument("--smooth-temporal", type=_number(), default=0.0, metavar="LAMBDA",
                   help="weight of the action-smoothness term ‖μ(s_t) − μ(s_t+1)‖² in the policy loss (default 0)")
    p.add_argument("--smooth-spatial", type=_number(), default=0.0, metavar="LAMBDA",
                   help="weight of ‖μ(s) − μ(s + ε)‖², ε ~ N(0, 0.05²) on the normalised state (default 0)")
    p.add_argument("--action-l2", type=_number(), default=0.0, metavar="LAMBDA",
                   help="weight of the action-magnitude term ‖μ(s)‖² in the policy loss: shrinks a residual "
                        "policy's correction (default 0)")
    _add_step_control(p, kl="adapt the policy learning rate to this KL per minibatch (rsl_rl's rule; default 0 = "
                      "fixed)", kl_default=0.0, epochs=10, minibatch=2048)
    p.add_argument("--torch-threads", type=int, metavar="N",
                   help="torch threads of the learner (default: torch's, one per core); 1 where two runs or an "
                        "in-process worker share the cores (docs/sim.md: two threads each spin against each other)")
    p.add_argument("--overlap", action="store_true",
                   help="collect the next batch (with the parameters before this update) while the learner updates: "
                        "a one-iteration policy lag; pays when the learner has cores beside the workers' (docs/sim.md)")


def _add_step_control(p, kl: str, kl_default: float | None, epochs: int, minibatch: int) -> None:
    """PPO's step-size options (target KL, epochs, minibatch, policy rate) with each trainer's defaults in the help."""
    p.add_argument("--desired-kl", type=_number(), default=kl_default, metavar="KL", help=kl)
    p.add_argument("--epochs", type=int, help=f"PPO epochs per iteration (default {epochs})")
    p.add_argument("--minibatch", type=int, help=f"PPO minibatch in samples (default {minibatch})")
    p.add_argument("--policy-lr", type=_number(positive=True), help="policy learning rate (default 5e-5; the start with --desired-kl)")


def _ppo_run(args):
    from egopose.pipelines import PPORun

    return PPORun(iterations=args.iterations, steps=args.steps, workers=args.workers, envs=args.envs, seed=args.seed,
                  minutes=args.minutes, ray_address=args.ray_address, action_std=args.action_std,
                  smooth_temporal=args.smooth_temporal, smooth_spatial=args.smooth_spatial, action_l2=args.action_l2,
                  desired_kl=args.desired_kl, epochs=args.epochs, minibatch=args.minibatch, policy_lr=args.policy_lr,
                  overlap=args.overlap, torch_threads=args.torch_threads, keep_normalizer=getattr(args, "keep_normalizer", False))


# ---- the commands: each calls one job ---------------------------------------------------------------------
def cmd_demo(args) -> None:
    from egopose.pipelines import demo

    demo(args.out, args.data, args.frames, args.model, progress=args.progress)


def cmd_humanoid_build(args) -> None:
    from egopose.pipelines import build_humanoid

    build_humanoid(args.bvh, args.out, args.mapping)


def cmd_humanoid_info(args) -> None:
    from egopose.pipelines import humanoid_info

    humanoid_info(args.model)


def cmd_mocap_import(args) -> None:
    from egopose.pipelines import import_mocap

    import_mocap(args.files, args.out, args.humanoid, args.mapping, progress=args.progress)


def cmd_mocap_show(args) -> None:
    from egopose.pipelines import show_mocap

    show_mocap(args.take, args.out, args.data, args.frames, args.size, args.mapping, progress=args.progress)


def cmd_train_tracker(args) -> None:
    from egopose.pipelines import train_tracker

    train_tracker(args.out, args.data, _ppo_run(args), progress=args.progress, held_out=args.held_out or (),
                  pose_half_angle=args.pose_half_angle, gains=args.gains, residual_force=args.residual_force,
                  joint_ranges=args.joint_ranges, self_collision=args.self_collision, init_noise=args.init_noise,
                  person_balance=args.balance_people, velocity_target=args.velocity_target,
                  velocity_target_step=args.velocity_target_step, init_from=args.init_from,
                  pd_interpolate=args.pd_interpolate)


def cmd_train_regressor(args) -> None:
    from egopose.pipelines import RegressorRun, train_regressor

    run = RegressorRun(steps=args.steps, seed=args.seed, scenes=args.scenes, window=args.window, batch=args.batch,
                       finetune_encoder=args.finetune_encoder, scratch_encoder=args.scratch_encoder,
                       encoder_width=args.encoder_width, encoder_lr=args.encoder_lr, eval_every=args.eval_every,
                       val_frames=args.val_frames, device=args.device, std_floor=args.std_floor,
                       val_on=args.val_on)
    train_regressor(args.out, args.data, args.held_out, args.encoder, run, progress=args.progress)


def cmd_train_guides(args) -> None:
    from egopose.pipelines import train_guides

    train_guides(args.out, args.by, args.align_context, progress=args.progress)


def cmd_train_estimator(args) -> None:
    from egopose.pipelines import train_estimator

    train_estimator(args.out, args.init_from, args.start_from_estimate, _ppo_run(args), progress=args.progress,
                    pose_half_angle=args.pose_half_angle, velocity_target=args.velocity_target, vgail=args.vgail,
                    reward=args.reward, action_filter=args.action_filter, residual_force=args.residual_force,
                    velocity_target_step=args.velocity_target_step, pd_interpolate=args.pd_interpolate)


def cmd_train_forecaster(args) -> None:
    from egopose.pipelines import ForecastRun, train_forecaster

    run = ForecastRun(iterations=args.iterations, steps=args.steps, envs=args.envs, chunk=args.chunk, seed=args.seed,
                      minutes=args.minutes, action_std=args.action_std, desired_kl=args.desired_kl, epochs=args.epochs,
                      minibatch=args.minibatch, policy_lr=args.policy_lr,
                      start_from_estimate=args.start_from_estimate, estimator=args.estimator,
                      velocity_target=args.velocity_target, velocity_target_step=args.velocity_target_step,
                      residual_force=args.residual_force, head_from=args.head_from, pretrain_steps=args.pretrain_steps,
                      pretrain_self_frames=args.pretrain_self_frames, head_loss=args.head_loss,
                      pose_half_angle=args.pose_half_angle,
                      pose_sharpness=args.pose_sharpness, ee_sharpness=args.ee_sharpness,
                      action_filter=args.action_filter, action_filter_upper=args.action_filter_upper,
                      init_noise=args.init_noise, decay=not args.no_decay,
                      estimated_start_subjects=None if args.estimated_start_subjects is None
                      else tuple(args.estimated_start_subjects), person_balance=args.balance_people,
                      leave_out_takes=tuple(args.leave_out_takes or ()))
    train_forecaster(args.out, args.data, args.held_out, args.init_from, args.encoder, run, progress=args.progress)


def cmd_train_pathpose(args) -> None:
    from egopose.pipelines import train_pathpose

    train_pathpose(args.out, args.data, args.held_out, args.encoder, args.model, args.seed, progress=args.progress)


def cmd_train_forecast_baseline(args) -> None:
    from egopose.pipelines import train_forecast_baseline

    train_forecast_baseline(args.out, args.method, args.data, args.held_out, args.minutes, args.seed,
                            args.estimator, args.encoder, progress=args.progress)


def cmd_estimate(args) -> None:
    from egopose.pipelines import estimate_video

    estimate_video(args.video, args.out, args.model, args.bvh, args.failsafe, args.kappa, args.fps,
                   progress=args.progress)


def cmd_eval(args) -> None:
    from egopose.pipelines import evaluate, evaluate_forecast

    if args.task == "forecast":
        from egopose.pipelines.forecast import forecaster_dirs

        if args.no_ablation:
            raise InputError(None, "--no-ablation is for --task estimate")
        dirs = forecaster_dirs(args.forecaster_model or [])
        evaluate_forecast(args.out, args.protocol, args.methods, args.start, args.frames, args.model, args.data,
                          model_dirs=dirs, command=args.command_line, progress=args.progress)
        return
    if args.start != "estimate":
        raise InputError(None, "--start is for --task forecast")
    if args.forecaster_model:
        raise InputError(None, "--forecaster-model is for --task forecast")
    if args.pathpose and args.methods and "PathPose" not in args.methods:
        raise InputError(None, "--pathpose given but 'PathPose' is not among --methods")
    if args.vgail and args.methods and "VGAIL" not in args.methods:
        raise InputError(None, "--vgail given but 'VGAIL' is not among --methods")
    evaluate(args.out, args.protocol, args.model, args.data, args.frames, ablation=not args.no_ablation,
             command=args.command_line, methods=args.methods, progress=args.progress, pathpose=args.pathpose,
             vgail=args.vgail)


def cmd_forecast(args) -> None:
    from egopose.pipelines import forecast_video

    forecast_video(args.video, args.at, args.out, args.bvh, args.method, args.model, args.estimator, args.mp4,
                   args.truth, args.data, args.fps, progress=args.progress)


def cmd_stream(args) -> None:
    from egopose.pipelines import stream_video

    stream_video(args.source, args.out, args.npz, args.mp4, args.camera, args.lookahead, args.forecaster,
                 args.forecast_every, args.horizon, args.forecast_worker, args.failsafe, args.kappa, args.fps,
                 args.realtime, args.queue, args.backend, args.view, args.port, args.idle_timeout, args.model,
                 args.frames)


def cmd_view(args) -> None:
    from egopose.pipelines import view_result

    view_result(args.result, args.truth, args.video, args.data, args.port, args.seconds, args.model)


def cmd_video_render(args) -> None:
    from egopose.pipelines import render_video

    render_video(args.dataset, args.family, args.seed, args.size, args.side_size, args.takes, args.out,
                 progress=args.progress, parts=args.part or (), mirrored=args.mirrored, ego_only=args.ego_only,
                 workers=args.workers, resume=args.resume, scenes=args.scenes)


def cmd_video_import(args) -> None:
    from egopose.pipelines import import_videos

    import_videos(args.videos, args.out, args.size, args.fps, progress=args.progress)


def cmd_video_show(args) -> None:
    from egopose.pipelines import show_video

    show_video(args.take, args.out, args.data, args.frames, args.seed, progress=args.progress)


def cmd_features_compute(args) -> None:
    from egopose.pipelines import compute_features

    compute_features(args.dataset, args.family, args.encoder, progress=args.progress, scenes=args.scenes,
                     flow_only=args.flow_only, workers=args.workers)


def cmd_features_train_encoder(args) -> None:
    from egopose.pipelines import train_encoder

    train_encoder(args.dataset, args.out, args.family, args.width, args.epochs, args.samples, args.seed,
                  args.held_out, progress=args.progress, scenes=args.scenes, leave_out=args.leave_out)


def cmd_data_build(args) -> None:
    from egopose.pipelines import build_data

    build_data(args.bvh, args.out, args.stitch, args.mapping, progress=args.progress, mirror=args.mirror,
               workers=args.workers, strict=args.strict, cache=not args.no_cache, level_feet=args.level_feet)


def cmd_data_info(args) -> None:
    from egopose.pipelines import data_info

    data_info(args.dir, progress=args.progress)


# ---- the parser: one function per command group ---------------------------------------------------------
def _group(sub, name: str, help: str):
    """A command with actions (``egopose NAME ACTION ...``): the subparsers its actions are added to."""
    return sub.add_parser(name, help=help).add_subparsers(dest="action", metavar="ACTION", required=True)


def _demo_parser(sub) -> None:
    p = sub.add_parser("demo", help="estimate held-out takes from egocentric video with the pretrained model",
                       description="The main job, end to end on the embedded data (CMU clips from envpool-assets): "
                       "build the dataset, render one take beside its source skeleton and its egocentric video in a "
                       "lab and a wild scene (contact sheet), then render the egocentric video of the held-out "
                       "subject's takes, estimate their motion with the pretrained model (egopose/pretrained/estimator), print "
                       "the metrics table (Ours, PoseReg, fail-safe ablations) and write an mp4 of the estimate "
                       "beside the ground truth and the egocentric video; then the forecasting table (ERD, acLSTM, "
                       "the hold-start-pose reference, and ours when egopose/pretrained/forecaster exists) on every "
                       "1 s window of the held-out takes (with --frames N: their first max(N, 120) frames), "
                       "forecast.md/.csv and a video of one forecast (past solid, forecast translucent).")
    p.add_argument("--out", default="egopose-demo", help="folder for the demo's outputs (default: ./egopose-demo)")
    p.add_argument("--data", help="dataset folder (default: $EGOPOSE_HOME/datasets/cmu-embedded)")
    p.add_argument("--frames", type=int, help="use only the first N frames of each take (default: all)")
    p.add_argument("--model", metavar="DIR", help="estimation model (default: the shipped egopose/pretrained/estimator)")
    p.set_defaults(func=cmd_demo)


def _humanoid_parser(sub) -> None:
    hum = _group(sub, "humanoid", "build or inspect MuJoCo humanoids")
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


def _mocap_parser(sub) -> None:
    moc = _group(sub, "mocap", "import or show motion capture")
    p = moc.add_parser("import", help="retarget mocap files onto the humanoid",
                       description="Read BVH, CMU ASF/AMC or EPMOCAP1 files, retarget every take onto the humanoid "
                       "(30 Hz qpos, feet on the floor, qvel by finite differences) and write a dataset folder.")
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="mocap files: .bvh, .amc (beside its .asf) or EPMOCAP1 .bin")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--humanoid", metavar="FILE", help="target MJCF (default: the shipped CMU humanoid)")
    _add_mapping(p)
    p.set_defaults(func=cmd_mocap_import)
    p = moc.add_parser("show", help="render a take beside its source skeleton (mp4 + PNG strip)",
                       description="Render the humanoid playing TAKE (a take name in the dataset, or a mocap file) "
                       "with the source skeleton's joints beside it: FILE.mp4 and FILE.png (a strip of frames).")
    p.add_argument("take", metavar="TAKE", help="a take name of the dataset, or a mocap file (.bvh, .amc, .bin)")
    p.add_argument("--out", required=True, metavar="FILE", help="output path; .mp4 and .png are written")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--frames", type=int, help="render only the first N frames")
    p.add_argument("--size", default="480x360", type=_size, help="WIDTHxHEIGHT (default 480x360)")
    _add_mapping(p)
    p.set_defaults(func=cmd_mocap_show)


def _add_pose_half_angle(p, velocity_target: bool = True) -> None:
    """--pose-half-angle, and (unless the sub-command defines its own) --velocity-target."""
    p.add_argument("--pose-half-angle", action="store_true",
                   help="Eq. 3 on half the rotation angle (the authors' code; the paper-scale trackers train with it)")
    if not velocity_target:
        return
    p.add_argument("--velocity-target", action="store_true",
                   help="PD control with a target velocity (not in the paper): tau = kp(a - q) + kd(v* - qdot), v* "
                        "the next reference frame's hinge velocities (tracking) or F's estimate of them "
                        "(estimation); the paper's Eq. 1 damps towards rest, so joints trail a moving target by "
                        "(kd/kp) qdot (docs/sim.md)")
    p.add_argument("--velocity-target-step", action="store_true",
                   help="--velocity-target with v* the velocity of the step into the target frame (the current "
                        "frame's, reference or F's) instead of the target frame's own onward velocity, which drives "
                        "the humanoid a frame ahead (docs/sim.md); implies --velocity-target")
    p.add_argument("--pd-interpolate", action="store_true",
                   help="move the PD targets linearly over each policy step's physics substeps, from the last step's "
                        "to this one's (not in the paper, which holds them for the step; docs/sim.md, 'The floor "
                        "under the hinge target')")


def _add_balance_people(p) -> None:
    p.add_argument("--balance-people", type=_number(0.0, 1.0), default=0.0, metavar="ALPHA",
                   help="even out the people episodes start with: person p's share ∝ frames_p^(1-ALPHA) (default 0: "
                   "∝ frames, so a large pool dominates; 1: every person the same share)")


def _train_parser(sub) -> None:
    tr = _group(sub, "train", "train policies")
    p = tr.add_parser("tracker", help="PPO tracking policy on reference motion (state + next reference frame)",
                      description="Train the motion-imitation tracking policy with PPO on the dataset's training takes "
                      "(single-subject 80 % parts), locally with worker processes or on a Ray cluster. Resumes "
                      "from OUT/checkpoint when it exists.")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--held-out", nargs="+", metavar="SUBJECT", help="subjects never trained on (cross-subject test people)")
    _add_pose_half_angle(p)
    p.add_argument("--gains", choices=("builder", "authors"), default="builder",
                   help="PD gains and torque limits: the humanoid's own or the authors' released ones")
    p.add_argument("--init-noise", type=_number(), default=0.0, metavar="RAD",
                   help="std of Gaussian noise on every hinge angle of an episode's start state (default 0: the "
                   "reference state, the paper's)")
    _add_balance_people(p)
    p.add_argument("--residual-force", type=_number(), default=0.0, metavar="S",
                   help="residual force control (not in the paper): a root wrench of S body weights per unit action "
                   "(default 0 = off, the paper's mode)")
    p.add_argument("--joint-ranges", choices=("none", "data"), default="none",
                   help="hinge ranges: the builder's (knees and elbows only; default) or also the ranges of the "
                   "training mocap's angles stored beside the humanoid (data)")
    p.add_argument("--self-collision", action="store_true",
                   help="the humanoid's bodies collide with each other, not only with the floor")
    p.add_argument("--init-from", metavar="DIR",
                   help="warm start from another tracker's run or checkpoint folder (same observation; with "
                   "--residual-force from a tracker without it, the wrench's outputs start at zero, so the "
                   "warm-started policy acts exactly as its source); ignored when OUT/checkpoint exists")
    p.add_argument("--keep-normalizer", action="store_true",
                   help="with --init-from: keep the source's z-filter as it is (its count uncapped)")
    _add_ppo_args(p)
    p.set_defaults(func=cmd_train_tracker)
    p = tr.add_parser("regressor", help="state regressor F (BiLSTM + MLP on psi) for an estimation model",
                      description="Train the state regressor F (paper Sec. 3.1) on the lab video of the training takes "
                      "(every subject's first 80 %, the --held-out subject left out), with MSE; also trains 3 "
                      "cross-fitted copies whose outputs on the training takes become the estimation policy's "
                      "training guides. Writes OUT/encoder, OUT/regressor, OUT/guides_train.npz, "
                      "OUT/model.json. Needs rendered video and a flow encoder (egopose video render; "
                      "egopose features train-encoder). The cross-fitted copies' held-out thirds of the training "
                      "takes pick the number of steps. With --finetune-encoder or --scratch-encoder the flow CNN "
                      "is trained with F end to end on the cached optical flow and OUT/encoder is the new one.")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    _add_out(p, "estimation model folder to write", deprecated="--model")
    p.add_argument("--held-out", metavar="SUBJECT", help="subject left out of training (default: 16 when present)")
    p.add_argument("--encoder", metavar="DIR", help="flow encoder, frozen (or, with --finetune-encoder, the start) "
                   "(default: DATASET/features/encoder)")
    p.add_argument("--steps", type=int, default=1000, help="Adam steps at most per regressor (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenes", type=int, default=1, metavar="N",
                   help="pool the first N lab scenes of every training take (egopose video render --scenes N; "
                   "default 1: the original scene only; the protocols always score the original)")
    p.add_argument("--window", type=int, metavar="FRAMES",
                   help="frames scored per training fragment (default 120; 60 end to end)")
    p.add_argument("--batch", type=int, metavar="N", help="fragments per step (default 16; 4 end to end)")
    p.add_argument("--val-on", choices=["state", "pose"], default="state",
                   help="what picks F's best step on the held-out takes: every state dimension (default) or the "
                   "pose ones only (root tilt and hinge angles, what E_pose scores; rare velocity spikes at take "
                   "joins otherwise dominate the sum)")
    p.add_argument("--std-floor", type=_number(), default=0.0, metavar="FRACTION",
                   help="standardise no state dimension by less than FRACTION × the median std of its block "
                   "(hinge angles, hinge velocities, ...): a pool of mixed rigs has near-still dimensions that "
                   "otherwise dominate the loss (docs/dataset.md; default 0: off)")
    e2e = p.add_argument_group("end to end (the flow encoder trained with F on the cached optical flow: "
                               "'egopose features compute DATASET --flow-only' first)")
    e2e.add_argument("--finetune-encoder", action="store_true",
                     help="train --encoder's weights (e.g. the motion-pretext ones) together with F")
    e2e.add_argument("--scratch-encoder", action="store_true",
                     help="train a randomly initialised encoder together with F (no --encoder)")
    e2e.add_argument("--encoder-width", type=int, default=16, metavar="W",
                     help="with --scratch-encoder: base width (default 16)")
    e2e.add_argument("--encoder-lr", type=_number(positive=True), default=1e-4, metavar="LR",
                     help="the encoder's learning rate (default 1e-4; "
                     "F's is 1e-3)")
    e2e.add_argument("--eval-every", type=int, default=100, metavar="STEPS",
                     help="steps between validations (default 100)")
    e2e.add_argument("--val-frames", type=int, default=4096, metavar="N",
                     help="held-out frames encoded per validation, at most (default 4096)")
    e2e.add_argument("--device", default="cpu", metavar="DEV", help="torch device, e.g. cuda (default cpu)")
    p.set_defaults(func=cmd_train_regressor)
    p = tr.add_parser("guides", help="the estimation policy's training guides as F is on a new person",
                      description="Rewrite the training guides (OUT/guides_train.npz) of the estimation model OUT: "
                      "each training take predicted by an F of the model's own recipe (its steps, seed and "
                      "settings, no step picked on the predicted frames) trained on the other people's takes (--by "
                      "person: F as on a new person), on every other take (--by take) or on the other thirds of "
                      "every take (--by piece: the cross-fit of 'train regressor', whose F has seen the person), on "
                      "the model's encoder; --align-context puts each copy's visual context in the full F's "
                      "coordinates. F, the encoder and the policy are kept; model.json records the scheme and both "
                      "guides' errors. Copy the folder first to keep the old guides. Not for an F trained end to "
                      "end (its encoder saw every take).")
    _add_out(p, "estimation model folder (from 'train regressor'); its guides are replaced")
    p.add_argument("--by", choices=["person", "take", "piece"], default="person",
                   help="what one fold holds out: a person, a take, or a third of every take (train regressor's "
                   "cross-fit, with the full F's steps) (default: person)")
    p.add_argument("--align-context", action="store_true",
                   help="map each copy's visual context phi into the full F's coordinates (a least-squares map "
                   "fitted on the copy's training frames): a copy's BiLSTM has coordinates of its own, unrelated "
                   "to those of the F the policy reads at test time")
    p.set_defaults(func=cmd_train_guides)
    p = tr.add_parser("estimator", help="PPO estimation policy pi(a | z, phi) of an estimation model",
                      description="Train the estimation policy with PPO on the training takes of the estimation model "
                      "OUT (written by 'egopose train regressor --out OUT'): 200-frame episodes from the ground-truth "
                      "state, observation z_t + the regressor's estimate and visual context for the next frame, "
                      "reward Eq. 2-6 against the ground truth. Writes OUT/policy; resumes from "
                      "OUT/policy/checkpoint when it exists.")
    _add_out(p, "estimation model folder (from 'train regressor'); the policy is written into it", deprecated="--model")
    p.add_argument("--init-from", metavar="DIR", help="warm start from a tracking policy (e.g. egopose/pretrained/tracker)")
    p.add_argument("--keep-normalizer", action="store_true",
                   help="with --init-from: keep the source's z-filter as it is (its count uncapped, so it barely "
                        "moves), instead of letting it re-adapt to this task (docs/estimation.md, 'Tenth session')")
    p.add_argument("--start-from-estimate", type=_number(0.0, 1.0), default=0.0, metavar="P",
                   help="probability that an episode starts in the regressor's estimate instead of the ground "
                   "truth (default 0: the paper's ground-truth starts)")
    p.add_argument("--vgail", action="store_true",
                   help="train the VGAIL baseline instead (paper Sec. 4.2; Yuan & Kitani 2018): joint torques as "
                   "actions (no PD), the reward of a video-conditioned GAIL discriminator instead of Eq. 2 "
                   "(docs/estimation.md, 'VGAIL'); no --init-from (a PD policy does not carry over)")
    from egopose.sim.rewards import REWARDS

    p.add_argument("--reward", choices=REWARDS, default="paper",
                   help="the reward (paper Table 2's ablation rows): Eq. 2 (default), its pose and end-effector "
                   "terms only, its pose term only (the kept weights renormalised to sum 1, as the authors' code "
                   "divides by the weights' sum), or DeepMimic's (Peng et al. 2018: 0.65 pose incl. the root, 0.1 "
                   "joint velocity, 0.15 world end effectors, 0.1 world centre of mass)")
    p.add_argument("--action-filter", type=_number(0.0, 0.99), default=0.0, metavar="ALPHA",
                   help="low-pass the policy's correction, applied_t = ALPHA applied_(t-1) + (1 - ALPHA) a_t, in "
                   "training and at inference (not in the paper; default 0 = off; docs/estimation.md)")
    p.add_argument("--residual-force", type=_number(), default=0.0, metavar="S",
                   help="residual force control (not in the paper): the policy also pushes the root with a wrench "
                   "of S body weights per unit action, in training and at inference (default 0 = off; "
                   "--init-from a residual-force tracker needs the same S)")
    _add_pose_half_angle(p)
    _add_ppo_args(p)
    p.set_defaults(func=cmd_train_estimator)
    p = tr.add_parser("forecaster", help="PPO forecasting policy pi(a | nu, phi) (recurrent, paper Sec. 3.2)",
                      description="Train the forecasting policy with recurrent PPO on the cross-subject training takes "
                      "(every subject's first 80 %, the --held-out subject left out): 120-frame episodes, the first "
                      "30 frames' psi are the context, the humanoid starts in the ground truth of frame 30 and is "
                      "simulated for 90 frames; reward Eq. 2 (weights 0.3, 0.5, 0.1, 0.1) times Eq. 7's decay. "
                      "Writes OUT/model.json and OUT/policy (checkpoint, train_log.csv); resumes from "
                      "OUT/policy/checkpoint. See docs/forecasting.md.")
    p.add_argument("--out", required=True, metavar="DIR", help="forecasting model folder to write")
    p.add_argument("--data", metavar="DIR", help="dataset folder with rendered lab video (default: the embedded dataset)")
    p.add_argument("--held-out", metavar="SUBJECT", help="subject left out of training (default: 16 when present)")
    p.add_argument("--init-from", metavar="DIR", help="warm start the correction network from a tracking policy "
                   "(e.g. checkpoints/tracker-paper-scale/paper), or policy, value and z-filter from a forecasting "
                   "model (e.g. egopose/pretrained/forecaster: continue it on another encoder's psi)")
    p.add_argument("--encoder", metavar="DIR", help="flow encoder for psi, copied into OUT/encoder (default: the "
                   "shipped forecaster's, egopose/pretrained/forecast_encoder)")
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--steps", type=int, default=4096, help="samples per iteration (default 4096; paper: 50k)")
    p.add_argument("--envs", type=int, default=16, help="environments stepped together (default 16)")
    p.add_argument("--chunk", type=int, default=30, help="sequence length of the PPO minibatches (default 30)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--minutes", type=_number(positive=True), help="stop after this much wall time (checkpointed)")
    p.add_argument("--start-from-estimate", type=_number(0.0, 1.0), default=0.0, metavar="P",
                   help="share of the episodes that start in the estimator's state after the context, as at test "
                   "time (default 0: the ground truth of the 30th frame, the paper's); the states of every 3rd "
                   "window are estimated once and cached in OUT/start_states.npz")
    p.add_argument("--estimator", metavar="DIR", help="estimation model of those start states (default: the shipped "
                   "egopose/pretrained/estimator)")
    p.add_argument("--leave-out-takes", nargs="+", metavar="TAKE",
                   help="training takes to leave out by name (e.g. a pool's copies of the protocol dataset's test "
                   "frames; docs/forecasting.md)")
    p.add_argument("--estimated-start-subjects", nargs="+", metavar="SUBJECT",
                   help="only these people's training takes start in the estimator's state (default: every take); "
                   "the others always start in the ground truth (for a pool of rigs the estimator was not made "
                   "for; not in the paper)")
    _add_balance_people(p)
    p.add_argument("--action-std", type=_number(positive=True), metavar="SIGMA", help="σ of the fixed Gaussian, rad (default 0.1)")
    p.add_argument("--velocity-target", action="store_true",
                   help="PD towards the forecast's hinge velocities too, tau = kp(a - q) + kd(v* - v) (not in the "
                   "paper; needed to warm-start from a tracker trained with --velocity-target, e.g. "
                   "checkpoints/tracker-paper-scale/velocity)")
    p.add_argument("--velocity-target-step", action="store_true",
                   help="with --velocity-target: the target velocity is that of the forecast's own step, (q_target "
                   "- q) times the policy rate (needed to warm-start from a tracker trained with "
                   "--velocity-target-step, e.g. checkpoints/tracker-paper-scale/velocity-step; not in the paper)")
    p.add_argument("--residual-force", type=_number(), default=0.0, metavar="S",
                   help="the policy also outputs a root wrench, S body weights per unit (residual force control, not "
                   "in the paper; S as the --init-from tracker's, e.g. 0.5 for checkpoints/tracker-paper-scale/"
                   "rfc-step; default 0 = off)")
    p.add_argument("--head-from", metavar="DIR",
                   help="with --init-from TRACKER: take the forecast half (context and state LSTMs, the next-target "
                   "head), the value and the z-filter from this forecasting model (e.g. egopose/pretrained/"
                   "forecaster), T from the tracker folded into that z-filter (not in the paper)")
    p.add_argument("--pretrain-steps", type=int, default=0, metavar="N",
                   help="before PPO, fit the forecast half (the next-target head and its LSTMs) by regression on the "
                   "training takes for N steps (not in the paper; default 0; a fresh run only; log "
                   "OUT/policy/pretrain_log.csv)")
    p.add_argument("--pretrain-self-frames", type=int, default=0, metavar="K",
                   help="auto-condition that fit as acLSTM: after every 5 ground-truth inputs, K of its own forecasts "
                   "(default 0: teacher-forced)")
    p.add_argument("--head-loss", type=_number(), default=0.0, metavar="W",
                   help="keep that regression on during PPO: W times the mean squared error of the forecast target "
                   "against the reference's next state, on the states the rollouts visit (not in the paper; "
                   "default 0 = off; logged as head_mse either way)")
    _add_pose_half_angle(p, velocity_target=False)
    p.add_argument("--pose-sharpness", type=_number(positive=True), default=2.0, metavar="K",
                   help="k of Eq. 3's pose reward exp(-k sum ||q - q_ref||^2) (default 2, the paper's; smaller is a "
                   "wider kernel, closer to the L2 pose error the evaluation measures; not in the paper)")
    p.add_argument("--ee-sharpness", type=_number(positive=True), default=20.0, metavar="K",
                   help="k of Eq. 4's end-effector reward exp(-k sum ||e - e_ref||^2) (default 20, the paper's; "
                   "smaller is a wider kernel; not in the paper)")
    p.add_argument("--action-filter", type=_number(0.0, 0.99), default=0.0, metavar="ALPHA",
                   help="low-pass the policy's PD targets, applied_t = ALPHA applied_(t-1) + (1 - ALPHA) a_t, in "
                   "training and in every forecast (not in the paper; default 0 = off; docs/forecasting.md)")
    p.add_argument("--action-filter-upper", type=_number(0.0, 0.99), default=None, metavar="ALPHA",
                   help="that low-pass's ALPHA on the trunk, neck, head and arm hinges alone, the legs keeping "
                   "--action-filter's (default: the same; not in the paper; docs/forecasting.md)")
    p.add_argument("--init-noise", type=_number(), default=0.0, metavar="RAD",
                   help="std of Gaussian noise on every hinge angle of the episodes that start in the ground-truth "
                   "state (default 0: the paper's start; the estimated starts of --start-from-estimate are used as "
                   "they are; not in the paper)")
    p.add_argument("--no-decay", action="store_true",
                   help="train without Eq. 7's decay: every forecast frame's reward weighs 1, not (T - t)/T, so the "
                   "late frames (2-3 s) count as much as the first (not in the paper; docs/forecasting.md)")
    _add_step_control(p, kl="adaptive policy learning rate target (default 0.01)", kl_default=None, epochs=5,
                      minibatch=1024)
    p.set_defaults(func=cmd_train_forecaster)
    p = tr.add_parser("pathpose", help="PathPose estimation baseline: a CRF over retrieved training poses (Table 1)",
                      description="Build the PathPose bank (docs/estimation.md, 'PathPose'): every frame of the "
                      "cross-subject training takes (every subject but --held-out: their first 80 %, lab video) with "
                      "its motion descriptor (psi at t-10, t-5, t, t+5, t+10, PCA to 64) and state; at test time each "
                      "frame retrieves its K nearest training frames and a chain CRF (unary: descriptor distance; "
                      "pairwise: distance to where the training motion went next) picks one per frame by Viterbi. K "
                      "and the pairwise weight are chosen by leave-people-out validation on the training takes. Writes "
                      "OUT/pathpose.json and OUT/pathpose.safetensors; 2-4 min on one core, almost all of it the validation.")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--held-out", metavar="SUBJECT", help="subject never used (default: --model's)")
    p.add_argument("--model", metavar="DIR", help="the estimation model whose encoder's psi the bank reads "
                   "(default: the shipped egopose/pretrained/estimator)")
    p.add_argument("--encoder", metavar="DIR", help="flow encoder for psi (default: --model's; it must be the one "
                   "of the estimation model PathPose is scored beside)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_train_pathpose)
    p = tr.add_parser("forecast-baseline", help="ERD or acLSTM forecasting baseline (paper Table 1, 3)",
                      description="Train a kinematic forecasting baseline (docs/forecasting.md, 'Baselines and "
                      "evaluation') on the cross-subject training takes (every subject but --held-out: their first "
                      "80 %, lab video): windows of 120 frames, the psi of 30 past frames and the start state in, 90 "
                      "frames of pose out. ERD: encoder MLP, LSTM, decoder MLP, teacher-forced with noisy inputs; "
                      "acLSTM: 2-layer LSTM, auto-conditioned (5 ground-truth / 5 own inputs). The free-running "
                      "validation loss on the last 15 % of the long training takes picks the checkpoint. Writes "
                      "OUT/baseline.json, OUT/baseline.safetensors and OUT/encoder (the psi encoder, copied).")
    p.add_argument("--method", required=True, choices=["erd", "aclstm"])
    p.add_argument("--out", required=True, metavar="DIR", help="model folder to write")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--held-out", metavar="SUBJECT", help="subject never trained on (default: the estimation model's)")
    p.add_argument("--minutes", type=_number(positive=True), default=6.0, help="wall-time budget of the training steps (default 6, on one core; estimating the start states takes 2-3 min more)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--estimator", metavar="DIR", help="estimation model of the training windows' start states "
                   "(default: the shipped egopose/pretrained/estimator)")
    p.add_argument("--encoder", metavar="DIR", help="flow encoder for psi, copied into OUT/encoder (default: "
                   "--estimator's)")
    p.set_defaults(func=cmd_train_forecast_baseline)


def _estimate_parser(sub) -> None:
    p = sub.add_parser("estimate", help="estimate the wearer's 3D motion from an egocentric video",
                       description="Estimate the camera wearer's pose sequence from egocentric VIDEO: optical flow, CNN "
                       "features, the state regressor F, then the estimation policy under physics with the value "
                       "fail-safe (paper Sec. 3.3). VIDEO is a video file (mp4/avi/mov/..., resampled to 30 fps), a "
                       "rendered or imported take folder (with ego.npy), or an ego.npy. Writes OUT (.npz: qpos, "
                       "joint positions, the regressor's estimate, values, resets) and optionally a BVH.")
    p.add_argument("video", metavar="VIDEO", help="a video file, a rendered or imported take folder, or an ego.npy")
    p.add_argument("--model", metavar="DIR", help="estimation model folder (default: the shipped egopose/pretrained/estimator)")
    p.add_argument("--out", required=True, metavar="FILE", help="result .npz")
    p.add_argument("--bvh", metavar="FILE", help="also write the estimate as BVH (cm, Y up)")
    p.add_argument("--failsafe", choices=["value", "none", "fallen"], default="value",
                   help="value: reset when V(s) < kappa * running mean (default); none; fallen: reset once fallen")
    p.add_argument("--kappa", type=float, default=0.6, help="fail-safe threshold (default 0.6)")
    p.add_argument("--fps", type=float, help="the video file's true frame rate, overriding its metadata")
    p.set_defaults(func=cmd_estimate)


def _eval_parser(sub) -> None:
    p = sub.add_parser("eval", help="estimation or forecasting tables (paper Table 1, 3) on a protocol of the dataset",
                       description="--task estimate (default): run the estimation model on a protocol's test takes "
                       "and write OUT/estimation.md, "
                       "OUT/estimation.csv, OUT/estimation_per_take.csv and a per-joint error plot per protocol: Ours, "
                       "PoseReg, the fail-safe ablations (no fail-safe, naive reset), PD on F without the policy, and "
                       "the streaming modes of 'egopose stream' (look-ahead 10 and 0). Protocols "
                       "(egopose/data/protocols.py): single-subject (training subjects' last 20 %), cross-subject "
                       "(the held-out subject), wild (both, rendered in outdoor scenes with camera effects). --task "
                       "forecast: every 1 s window of each test take (start s = 30, 60, ...), each method forecasts 3 s "
                       "from the 30 past frames' psi and the start state at s - 1; writes OUT/forecast.md, "
                       "OUT/forecast.csv, OUT/forecast_per_window.csv, OUT/forecast_horizons.md/.csv/.png (Table 3), "
                       "OUT/forecast_horizons_per_window.csv "
                       "and per-joint plots (docs/forecasting.md).")
    p.add_argument("--task", choices=["estimate", "forecast"], default="estimate")
    p.add_argument("--protocol", nargs="+", choices=["single-subject", "cross-subject", "wild"],
                   default=["single-subject", "cross-subject", "wild"])
    p.add_argument("--model", metavar="DIR", help="estimation model folder (default: the shipped egopose/pretrained/estimator)")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset, with its video)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--frames", type=int, help="score only the first N frames of each take (quick runs)")
    p.add_argument("--no-ablation", action="store_true", help="only Ours, PoseReg, PathPose and VGAIL")
    p.add_argument("--vgail", metavar="DIR", help="VGAIL's estimation model (egopose train estimator --vgail; default: "
                   "the shipped egopose/pretrained/vgail)")
    p.add_argument("--pathpose", metavar="DIR", help="PathPose's bank (egopose train pathpose; default: the shipped "
                   "egopose/pretrained/pathpose, on the shipped estimator's psi; for another --model its row is left out "
                   "unless this is given)")
    p.add_argument("--methods", nargs="+", metavar="NAME",
                   help="only these methods (names as in the tables, quoted: 'Ours', 'PoseReg', 'PathPose', 'VGAIL', 'Ours (no fail-safe)', "
                        "'Ours (naive reset)', 'PD on F, no policy', 'Ours, streaming (look-ahead 10)', "
                        "'Ours, streaming (causal, look-ahead 0)'; default: all); with --task forecast: ours, erd, "
                        "aclstm, hold (default: the shipped ones and hold, the zero-velocity reference)")
    p.add_argument("--start", choices=["estimate", "truth"], default="estimate",
                   help="--task forecast: the start state at s - 1 from the estimator on the 30 context frames "
                        "(default, the paper's protocol) or the ground truth")
    p.add_argument("--forecaster-model", nargs="+", metavar="DIR",
                   help="--task forecast: trained forecasting model folders (egopose train forecaster / "
                        "forecast-baseline) scored instead of the shipped model of the same method")
    p.set_defaults(func=cmd_eval)


def _forecast_parser(sub) -> None:
    p = sub.add_parser("forecast", help="forecast the wearer's next 3 s of motion from an egocentric video",
                       description="Estimate the frames of VIDEO before --at seconds (the estimation model, value "
                       "fail-safe), then forecast the next 3 s (90 frames) from the last 30 frames' psi and the "
                       "estimate's last state with --method. Writes OUT (.npz: past (a, nq) estimate, forecast "
                       "(90, nq), fps, method, fell_at (-1: stayed up), at_frame, resets, source[, truth]); "
                       "optionally a BVH of the past estimate followed by the forecast and a Fig. 1-style mp4 (past "
                       "solid, forecast translucent, the ground truth beside it with --truth).")
    p.add_argument("video", metavar="VIDEO", help="a video file, a rendered or imported take folder, or an ego.npy")
    p.add_argument("--at", type=float, required=True, metavar="SECONDS",
                   help="where the forecast starts (at least 1 s into the video)")
    p.add_argument("--out", required=True, metavar="FILE", help="result .npz")
    p.add_argument("--bvh", metavar="FILE", help="also write past estimate + forecast as BVH (cm, Y up)")
    p.add_argument("--mp4", metavar="FILE", help="also render the Fig. 1-style video")
    p.add_argument("--method", choices=["ours", "erd", "aclstm"],
                   help="forecasting method (default: ours, the forecasting policy, when it is shipped, else erd)")
    p.add_argument("--model", metavar="DIR", help="the method's model folder (default: the shipped one)")
    p.add_argument("--estimator", metavar="DIR", help="estimation model (default: the shipped egopose/pretrained/estimator)")
    p.add_argument("--truth", metavar="TAKE", help="a dataset take whose ground truth the mp4 shows beside")
    p.add_argument("--data", metavar="DIR", help="dataset for --truth (default: the embedded dataset)")
    p.add_argument("--fps", type=float, help="the video file's true frame rate, overriding its metadata")
    p.set_defaults(func=cmd_forecast)


def _stream_parser(sub) -> None:
    p = sub.add_parser("stream", help="real-time estimation (and forecasts) from a video, camera or frame folder",
                       description="Estimate the wearer's motion frame by frame as the video comes in (paper Sec. 3.3, "
                       "real time): optical flow, the flow CNN, the state regressor's BiLSTM with a fixed look-ahead "
                       "(the backward direction over the next --lookahead frames only), the estimation policy under "
                       "physics with the value fail-safe; every --forecast-every frames a --horizon-frame forecast on "
                       "a separate worker (skipped, and counted, while the previous one still runs). SOURCE: a video "
                       "file, an .npy or take folder, or a folder that image files are written into (ends at a file "
                       "named END or after --idle-timeout s); or --camera N. Live sources drop (and count) frames "
                       "that arrive while processing is behind. Writes JSON lines (--out), and at the end an npz "
                       "(--npz, readable by 'egopose view') and an mp4 (--mp4). See docs/stream.md.")
    p.add_argument("source", nargs="?", metavar="SOURCE", help="a video file, an .npy, a take folder, or a folder "
                   "image files are written into")
    p.add_argument("--camera", type=int, metavar="N", help="read camera N (OpenCV) instead of SOURCE")
    p.add_argument("--model", metavar="DIR",
                   help="estimation model folder (default: the shipped egopose/pretrained/estimator)")
    p.add_argument("--out", metavar="FILE", help="JSON lines, one per frame and forecast, as they come ('-': stdout)")
    p.add_argument("--npz", metavar="FILE", help="the whole result at the end (egopose estimate's format + forecasts)")
    p.add_argument("--mp4", metavar="FILE", help="at the end, an mp4 of the egocentric input beside the estimate")
    p.add_argument("--lookahead", type=int, default=10, metavar="L",
                   help="frames after t that the BiLSTM's backward direction reads (default 10, the paper's; 0: "
                        "fully causal). Latency: L + 1 frames plus processing")
    p.add_argument("--forecaster", choices=["rollforward", "hold", "policy", "none"], default="rollforward",
                   help="forecaster: policy = the forecasting policy (egopose/pretrained/forecaster); rollforward = the estimation "
                        "policy continuing under physics with its last context; hold = PD holding the last pose")
    p.add_argument("--forecast-every", type=int, default=9, metavar="N", help="frames between forecasts (default 9: 0.3 s)")
    p.add_argument("--horizon", type=int, default=90, metavar="N", help="forecast length in frames (default 90: 3 s)")
    p.add_argument("--forecast-worker", choices=["thread", "process"], default="thread",
                   help="where forecasts run: a thread (default) or a child process (no shared interpreter lock)")
    p.add_argument("--failsafe", choices=["value", "none", "fallen"], default="value")
    p.add_argument("--kappa", type=float, default=0.6, help="fail-safe threshold (default 0.6)")
    p.add_argument("--fps", type=float, help="a video file's true frame rate, overriding its metadata")
    p.add_argument("--realtime", nargs="?", type=float, const=30.0, default=0.0, metavar="FPS",
                   help="play a file at FPS (default 30) as a live source: frames are dropped when processing "
                        "falls behind")
    p.add_argument("--queue", type=int, default=4, metavar="N", help="frames a live source may queue (default 4)")
    p.add_argument("--backend", choices=["auto", "torch", "onnx"], default="auto",
                   help="auto: the CNN in ONNX Runtime when installed, else PyTorch; torch: the reference; onnx: "
                        "CNN and policy in ONNX Runtime")
    p.add_argument("--frames", type=int, metavar="N", help="stop after N frames")
    p.add_argument("--idle-timeout", type=float, default=5.0, metavar="S",
                   help="a folder source ends after S seconds without a new frame (default 5)")
    p.add_argument("--view", action="store_true", help="live 3D viewer in the browser (egopose view's)")
    p.add_argument("--port", type=int, default=8080, help="viewer port (default 8080)")
    p.set_defaults(func=cmd_stream)


def _view_parser(sub) -> None:
    p = sub.add_parser("view", help="interactive 3D viewer of an estimate or forecast (browser, viser)",
                       description="Serve an interactive 3D view of RESULT (an npz of 'egopose estimate' or 'egopose "
                       "stream'): the estimated humanoid, its forecasts (translucent), the ground truth and the "
                       "egocentric frames, with a timeline to scrub and play. Open the printed address in a browser.")
    p.add_argument("result", metavar="RESULT", help="a result .npz of 'egopose estimate' or 'egopose stream'")
    p.add_argument("--truth", metavar="TAKE", help="ground truth: a dataset take name (or an npz with qpos)")
    p.add_argument("--video", metavar="SRC", help="egocentric frames (video, .npy, take folder; default: the truth "
                   "take's lab video, else the result's source when readable)")
    p.add_argument("--data", metavar="DIR", help="dataset for --truth (default: the embedded dataset)")
    p.add_argument("--model", metavar="DIR", help="estimation model (its humanoid; default: the shipped one)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--seconds", type=float, help="serve for this long, then exit (default: until interrupted)")
    p.set_defaults(func=cmd_view)


def _video_parser(sub) -> None:
    vid = _group(sub, "video", "render egocentric video, import real video, contact sheets")
    p = vid.add_parser("render", help="render a dataset's takes: egocentric frames, side view, 2D keypoints",
                       description="Play every take (or --takes) back kinematically at 30 fps in a seeded procedural "
                       "scene and render the head-mounted camera (ego.npy + ego.mp4), a side view (side.mp4) and the "
                       "side view's 2D keypoints (keypoints.npy, 15 OpenPose BODY_25 joints) into "
                       "DATASET/video/<family>/<take>/. 'lab': indoor rooms; 'wild': outdoor scenes with camera "
                       "noise, motion blur, mounting wobble and exposure shifts.")
    p.add_argument("dataset", nargs="?", metavar="DATASET", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--family", choices=["lab", "wild", "both"], default="both", help="scene family (default both)")
    p.add_argument("--seed", type=int, default=0, help="base seed; each take's is derived from it and its name")
    p.add_argument("--size", default="128x128", type=_size, help="egocentric WIDTHxHEIGHT (default 128x128)")
    p.add_argument("--side-size", default="160x120", type=_size, help="side view WIDTHxHEIGHT (default 160x120)")
    p.add_argument("--takes", nargs="+", metavar="NAME", help="only these takes")
    p.add_argument("--out", metavar="DIR", help="output root (default: DATASET/video)")
    p.add_argument("--part", nargs="+", choices=["train", "test"], help="only takes of these split parts")
    p.add_argument("--mirrored", action="store_true", help="with --part: mirrored takes too (default: originals only)")
    p.add_argument("--ego-only", action="store_true", help="no side view and no mp4s (training video: ego.npy, "
                   "keypoints)")
    p.add_argument("--workers", type=int, default=1, help="rendering processes (default 1)")
    p.add_argument("--resume", action="store_true", help="skip takes already rendered with the same seed")
    p.add_argument("--scenes", type=int, default=1, metavar="N",
                   help="render each take in N seeded scenes per family: the first exactly the single-scene render "
                   "(<family>/), the others in <family>-1/, <family>-2/, ... (training variety; default 1)")
    p.set_defaults(func=cmd_video_render)
    p = vid.add_parser("import", help="import real videos as egocentric frames (30 fps)",
                       description="Decode videos (any container/codec FFmpeg reads), resample them to 30 fps "
                       "(nearest frame in time), centre-crop to the target aspect and resize; write "
                       "DIR/<file stem>/ego.npy + meta.json. Every file is checked before anything is written. "
                       "A video whose frame rate is missing or cannot be trusted is refused unless --fps is given.")
    p.add_argument("videos", nargs="+", metavar="VIDEO", help="video files (any container and codec FFmpeg reads)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--size", default="128x128", type=_size, help="output WIDTHxHEIGHT (default 128x128)")
    p.add_argument("--fps", type=float, metavar="F", help="the input's true frame rate (overrides its metadata)")
    p.set_defaults(func=cmd_video_import)
    p = vid.add_parser("show", help="contact sheet of a take: frames, optical flow, side view with keypoints",
                       description="Write a PNG: for the lab and the wild rendering of TAKE, egocentric frames, their "
                       "optical flow (hue = direction, brightness = magnitude) and the side view with its 2D "
                       "keypoints. Renders the take first if it has not been. TAKE may also be a rendered or "
                       "imported take folder (then only that one is shown).")
    p.add_argument("take", metavar="TAKE", help="a take name of the dataset, or a rendered or imported take folder")
    p.add_argument("--out", required=True, metavar="FILE", help="PNG to write")
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.add_argument("--frames", type=int, default=6, help="columns (default 6)")
    p.add_argument("--seed", type=int, default=0, help="base seed when the take must be rendered first")
    p.set_defaults(func=cmd_video_show)


def _features_parser(sub) -> None:
    fea = _group(sub, "features", "optical flow and CNN features psi of egocentric video")
    p = fea.add_parser("compute", help="precompute flow and psi (T, 128) for every rendered take (cached)",
                       description="Compute optical flow and the flow encoder's features psi for every take with "
                       "DATASET/video/<family>/<take>/ego.npy; cached beside it (flow_*.npy, psi_*.npy) and "
                       "reused until the frames, the flow config or the encoder change.")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder with rendered or imported video")
    p.add_argument("--family", choices=["lab", "wild"], help="only this video family (default: both)")
    p.add_argument("--encoder", metavar="DIR", help="flow encoder folder (default: DATASET/features/encoder)")
    p.add_argument("--scenes", type=int, default=1, metavar="N",
                   help="also the extra scenes <family>-1/ ... <family>-(N-1)/ (egopose video render --scenes N)")
    p.add_argument("--flow-only", action="store_true",
                   help="only the optical flow (what 'train regressor --finetune-encoder/--scratch-encoder' reads); "
                   "no encoder needed (flow config: --encoder's when given, else the default)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="takes in N processes, one torch thread each (default 1; same files either way)")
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
                   "estimation model's cross-subject protocol; see egopose/data/protocols.py)")
    p.add_argument("--leave-out", nargs="+", default=[], metavar="SUBJECT",
                   help="more people left out of training entirely (e.g. F's validation and second test people)")
    p.add_argument("--scenes", type=int, default=1, metavar="N",
                   help="train on the first N scenes of every train take (validation: the original scene)")
    p.set_defaults(func=cmd_features_train_encoder)


def _data_parser(sub) -> None:
    dat = _group(sub, "data", "build or inspect datasets")
    p = dat.add_parser("build", help="build the embedded dataset, or one from your mocap folders",
                       description="Build a dataset (docs/dataset.md): with no --bvh, the embedded CMU clips of "
                       "envpool-assets (subjects 16, 47, 56, 69, 77), stitched into long takes; with --bvh DIR..., "
                       "every .bvh/.amc under the folders (recursive), one take per clip, retargeted in parallel "
                       "and cached per clip (a killed build continues where it stopped). Subjects come from a "
                       "manifest.csv (file, subject) beside the clips, else from CMU-style file names; mapping "
                       "files (*mapping.yaml) in the folders are used for the rigs whose joints they name.")
    p.add_argument("--bvh", metavar="DIR", nargs="+", help="folders (or files) of your own mocap")
    p.add_argument("--out", metavar="DIR", help="dataset folder (default: $EGOPOSE_HOME/datasets/cmu-embedded)")
    p.add_argument("--stitch", action="store_true", help="with --bvh: stitch each subject's files into long takes")
    p.add_argument("--mirror", action="store_true", help="also add every take's left/right mirror image")
    p.add_argument("--level-feet", action="store_true",
                   help="turn each clip's feet by the constant rotation that puts their soles flat where they stand "
                   "(retargeted feet otherwise stand 18-27 degrees off flat on average; docs/mocap.md)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="retargeting processes (default: all cores)")
    p.add_argument("--strict", action="store_true", help="fail (exit 2, no dataset) if any file cannot be built")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the per-clip cache")
    p.add_argument("--mapping", metavar="FILE", nargs="+", help="joint-name mapping file(s) (YAML/JSON); with "
                   "several, each rig uses the first whose joints it has")
    p.set_defaults(func=cmd_data_build)
    p = dat.add_parser("info", help="print a dataset's takes and splits",
                       description="Print a dataset's subjects, takes, frames and the single-subject (80/20) and "
                       "cross-subject splits. Builds the embedded dataset first if it is asked for and missing.")
    p.add_argument("dir", nargs="?", metavar="DIR", help="dataset folder (default: the embedded dataset)")
    p.set_defaults(func=cmd_data_info)


def build_parser() -> argparse.ArgumentParser:
    """The ``egopose`` parser; each command's arguments come from its group's ``_<group>_parser``."""
    from egopose import __version__

    ap = _Parser(prog="egopose", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"egopose {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in (_demo_parser, _humanoid_parser, _mocap_parser, _train_parser, _estimate_parser, _eval_parser,
                _forecast_parser, _stream_parser, _view_parser, _video_parser, _features_parser, _data_parser):
        add(sub)
    for p in _leaf_parsers(ap):
        p.add_argument("-q", "--quiet", action="store_true",
                       help="no progress bars (they are off anyway when stderr is not a terminal)")
    return ap


def _leaf_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [parser]
    return [leaf for a in subs for p in a.choices.values() for leaf in _leaf_parsers(p)]


def _run(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    args.command_line = "egopose " + " ".join(argv)
    args.progress = not args.quiet and sys.stderr.isatty()
    try:
        args.func(args)
    except InputError as e:  # also OutputError: an output that cannot be written
        print(f"egopose: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        from egopose.io import WRITE_ERRNOS

        if e.errno not in WRITE_ERRNOS:
            raise
        # a write outside egopose.io's atomic writes (TensorBoard, a library's cache): one message all the same
        print(f"egopose: error: {OutputError.from_os_error(e.filename or '?', e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("egopose: interrupted", file=sys.stderr)
        return 130
    return 0


def _discard_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush does not fail on a closed pipe again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout is no real file (captured): nothing to redirect
        pass


def main(argv: list[str] | None = None) -> int:
    """Run ``egopose ARGV``; returns the exit code (0, 2 for bad input, 130 when interrupted). A reader that
    goes away (``egopose humanoid info | head -1``) ends the command quietly, with 0."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        try:
            return _run(argv)
        finally:
            sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at interpreter exit
    except BrokenPipeError:
        _discard_stdout()
        return 0


if __name__ == "__main__":
    sys.exit(main())
