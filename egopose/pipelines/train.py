"""Jobs of ``egopose train`` (tracker, regressor, estimator, forecaster) and ``egopose features train-encoder``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from egopose.errors import InputError
from egopose.io import atomic_dir, check_output_path
from egopose.pipelines.common import Echo, open_dataset


def train_encoder(dataset: str | Path, out: str | Path, family: str = "lab", width: int = 16, epochs: int = 10,
                  samples: int = 4096, seed: int = 0, held_out: str | None = None, progress: bool = True,
                  scenes: int = 1, echo: Echo = print, leave_out: list[str] | tuple[str, ...] = ()):
    """``egopose features train-encoder``: the flow CNN from scratch on the motion pretext task (``scenes``:
    on every train take's first that many scenes; ``leave_out``: people none of whose takes it sees)."""
    from tqdm import tqdm

    from egopose.features.cache import train_encoder_for_dataset
    from egopose.features.cnn import EncoderConfig, EncoderTrainConfig

    check_output_path(out, "dir", "--out")

    def report(rec: dict) -> None:
        val = f", val {rec['val_mse']:.3f}" if "val_mse" in rec else ""
        tqdm.write(f"epoch {rec['epoch']}: loss {rec['loss']:.3f}{val}")

    takes = None
    if held_out is not None or leave_out:
        from egopose.data.protocols import training_takes

        ds = open_dataset(dataset, progress=progress)
        takes = [n for n in training_takes(ds, held_out) if ds.entry(n)["subject"] not in set(leave_out)]
    trained = train_encoder_for_dataset(
        dataset, out, family, EncoderConfig(width=width),
        EncoderTrainConfig(epochs=epochs, samples_per_epoch=samples, seed=seed), callback=report, progress=progress,
        train_takes=takes, scenes=scenes)
    echo(f"wrote {Path(out) / 'encoder.safetensors'} and {Path(out) / 'encoder.json'} "
         f"(sha256 {trained.weights_sha256[:12]})")
    return trained


# ---- training ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PPORun:
    """The PPO run options shared by ``train tracker`` and ``train estimator`` (see their ``--help``)."""

    iterations: int = 1000
    steps: int = 50_000
    workers: int = 2
    envs: int = 16
    seed: int = 0
    minutes: float | None = None
    ray_address: str | None = None
    action_std: float | None = None
    smooth_temporal: float = 0.0
    smooth_spatial: float = 0.0
    action_l2: float = 0.0
    desired_kl: float = 0.0
    epochs: int | None = None
    minibatch: int | None = None
    policy_lr: float | None = None
    overlap: bool = False
    torch_threads: int | None = None      # the learner process's torch threads (None: torch's default)
    keep_normalizer: bool = False         # a warm start keeps the source's z-filter (count uncapped)

    def set_threads(self) -> None:
        """Apply ``torch_threads`` to this process (a process setting, not part of the run's config)."""
        if self.torch_threads is not None:
            import torch

            if self.torch_threads < 1:
                raise ValueError(f"--torch-threads must be at least 1, not {self.torch_threads}")
            torch.set_num_threads(self.torch_threads)

    def trainer_fields(self) -> dict:
        """:class:`~egopose.rl.trainer.PPOTrainConfig` fields of these options."""
        import dataclasses

        from egopose.rl.ppo import PPOConfig

        ppo = dataclasses.replace(PPOConfig(), smooth_temporal=self.smooth_temporal,
                                  smooth_spatial=self.smooth_spatial, action_l2=self.action_l2,
                                  desired_kl=self.desired_kl)
        for k in ("epochs", "minibatch", "policy_lr"):
            if getattr(self, k) is not None:
                ppo = dataclasses.replace(ppo, **{k: getattr(self, k)})
        if self.action_std is not None:
            ppo = dataclasses.replace(ppo, action_std=self.action_std)
        return dict(iterations=self.iterations, steps_per_iter=self.steps, num_workers=self.workers,
                    envs_per_worker=self.envs, seed=self.seed, ppo=ppo,
                    time_limit_s=None if self.minutes is None else 60 * self.minutes, ray_address=self.ray_address,
                    overlap=self.overlap, keep_normalizer=self.keep_normalizer)


def _trained(rows: list[dict], where: str, echo: Echo) -> None:
    last = rows[-1] if rows else {}
    echo(f"trained to iteration {last.get('iteration', '?')} ({last.get('samples', 0)} samples); wrote {where}")


def train_tracker(out: str | Path, data: str | Path | None = None, run: PPORun = PPORun(), progress: bool = True,
                  held_out: Sequence[str] = (), pose_half_angle: bool = False, gains: str = "builder",
                  residual_force: float = 0.0, joint_ranges: str = "none", self_collision: bool = False,
                  init_noise: float = 0.0, person_balance: float = 0.0, velocity_target: bool = False,
                  init_from: str | Path | None = None, velocity_target_step: bool = False,
                  pd_interpolate: bool = False, echo: Echo = print) -> list[dict]:
    """``egopose train tracker``: PPO tracking policy on the single-subject train takes of every subject
    but ``held_out``; resumes from ``out/checkpoint``. ``pose_half_angle``, ``gains``, ``residual_force``,
    ``joint_ranges``, ``self_collision``, ``init_noise``, ``velocity_target``, ``velocity_target_step`` (implies
    ``velocity_target``), ``pd_interpolate``: see :class:`~egopose.sim.env.EnvConfig`;
    ``person_balance``: episodes drawn to even out people (:func:`~egopose.data.protocols.person_balance_weights`;
    0: ∝ frames); ``init_from``: a tracker run or checkpoint folder to warm-start from
    (:func:`~egopose.rl.estimation.warm_start`; e.g. a paper-mode tracker into residual force control)."""
    import dataclasses

    from egopose.rl.tracking import TRACKING_ENV, single_subject_takes
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    check_output_path(out, "dir", "--out")
    ds = open_dataset(data, progress=progress)
    missing = set(held_out) - set(ds.subjects)
    if missing:
        raise InputError(ds.path, f"--held-out names subjects this dataset does not have: {', '.join(sorted(missing))}")
    takes = [n for n in single_subject_takes(ds, "train") if ds.entry(n)["subject"] not in set(held_out)]
    env = dataclasses.replace(TRACKING_ENV, pose_half_angle=pose_half_angle, gains=gains,
                              residual_force=residual_force, joint_ranges=joint_ranges, self_collision=self_collision,
                              init_noise=init_noise, velocity_target=velocity_target or velocity_target_step,
                              velocity_target_step=velocity_target_step, pd_interpolate=pd_interpolate)
    weights = None
    if person_balance > 0:
        from egopose.data.protocols import person_balance_weights

        weights = person_balance_weights(ds, takes, person_balance)
    if init_from is not None:
        _check_tracker_source(init_from, env)
    cfg = PPOTrainConfig(dataset=str(ds.path), takes=tuple(takes), out=str(out), env=env, take_weights=weights,
                         init_from=None if init_from is None else str(init_from), **run.trainer_fields())
    run.set_threads()
    rows = Trainer(cfg, progress=progress).train()
    _trained(rows, f"{out}/checkpoint and {out}/train_log.csv", echo)
    return rows


def _check_tracker_source(source: str | Path, env) -> None:
    """A tracker's warm start needs a tracker source of the same observation and PD law: one clear error
    naming the source's config otherwise."""
    from egopose.rl.checkpoint import CONFIG_FILE, checkpoint_dir, read_config

    ck = checkpoint_dir(source)
    src = read_config(ck)
    senv = src.get("env", {})
    if src.get("guides") is not None or not senv.get("obs_reference", True):
        raise InputError(ck / CONFIG_FILE, "cannot warm-start a tracker: the source is not a tracking policy")
    if bool(senv.get("velocity_target", False)) != env.velocity_target:
        raise InputError(ck / CONFIG_FILE, "cannot warm-start: the source was trained "
                         + ("with" if senv.get("velocity_target", False) else "without")
                         + " --velocity-target, this run " + ("has" if env.velocity_target else "has not"))
    if float(senv.get("residual_force", 0.0)) > 0 and env.residual_force <= 0:
        raise InputError(ck / CONFIG_FILE, "cannot warm-start a paper-mode tracker from a residual-force one "
                         "(its wrench outputs would be dropped)")


def _check_residual_force_source(source: str | Path, residual_force: float) -> None:
    """An estimation policy warm-started from a residual-force tracker must push the root with the same S (its
    wrench outputs mean S body weights per unit): one clear error naming the source's config otherwise."""
    from egopose.rl.checkpoint import CONFIG_FILE, checkpoint_dir, read_config

    ck = checkpoint_dir(source)
    src = float(read_config(ck).get("env", {}).get("residual_force", 0.0))
    if src > 0 and src != residual_force:
        raise InputError(ck / CONFIG_FILE, f"cannot warm-start: the source pushes the root with residual force "
                         f"S = {src:g}, this run has --residual-force {residual_force:g} (give the same S)")


@dataclass(frozen=True)
class RegressorRun:
    """The options of ``egopose train regressor`` beyond its data (see its ``--help``). ``window``/``batch``
    ``None``: 120/16 for F alone, 60/4 end to end (every fragment frame then passes the CNN)."""

    steps: int = 1000
    seed: int = 0
    scenes: int = 1
    window: int | None = None
    batch: int | None = None
    finetune_encoder: bool = False
    scratch_encoder: bool = False
    encoder_width: int = 16
    encoder_lr: float = 1e-4
    eval_every: int = 100
    val_frames: int = 4096
    device: str = "cpu"
    std_floor: float = 0.0
    val_on: str = "state"

    @property
    def end_to_end(self) -> bool:
        """Whether the encoder trains with F (``finetune_encoder`` or ``scratch_encoder``)."""
        return self.finetune_encoder or self.scratch_encoder

    def configs(self):
        """(:class:`~egopose.models.regressor.RegressorTrainConfig`, :class:`~egopose.models.end_to_end.
        EndToEndConfig` or ``None``) of these options, checked."""
        from egopose.models.regressor import RegressorTrainConfig

        for name in ("steps", "window", "batch", "encoder_width", "eval_every", "val_frames"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise InputError(None, f"--{name.replace('_', '-')} must be at least 1, not {v}")
        if self.encoder_lr <= 0:
            raise InputError(None, f"--encoder-lr must be positive, not {self.encoder_lr}")
        if not 0 <= self.std_floor < 10:
            raise InputError(None, f"--std-floor must be in [0, 10), not {self.std_floor}")
        if self.val_on not in ("state", "pose"):
            raise InputError(None, f"--val-on must be 'state' or 'pose', not {self.val_on!r}")
        window, batch = (60, 4) if self.end_to_end else (120, 16)
        cfg = RegressorTrainConfig(steps=self.steps, seed=self.seed, window=self.window or window,
                                   batch=self.batch or batch, std_floor=self.std_floor, val_on=self.val_on)
        if not self.end_to_end:
            return cfg, None
        from egopose.models.end_to_end import EndToEndConfig

        if self.device.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise InputError(None, f"--device {self.device}: no CUDA device on this machine")
        return cfg, EndToEndConfig(encoder_lr=self.encoder_lr, eval_every=self.eval_every,
                                   val_frames=self.val_frames, device=self.device)


def train_regressor(out: str | Path, data: str | Path | None = None, held_out: str | None = None,
                    encoder: str | Path | None = None, run: RegressorRun = RegressorRun(), progress: bool = True,
                    echo: Echo = print) -> dict:
    """``egopose train regressor``: the state regressor F (+ cross-fitted guides) of the estimation model
    folder ``out``; with ``run.finetune_encoder`` / ``run.scratch_encoder`` the flow encoder is trained with
    it, end to end on the cached flow (from ``encoder``'s weights / from scratch)."""
    from tqdm import tqdm

    from egopose.models.estimator import train_regressor_for_dataset

    check_output_path(out, "dir", "--out")
    if run.finetune_encoder and run.scratch_encoder:
        raise InputError(None, "--finetune-encoder starts from --encoder's weights, --scratch-encoder from random "
                         "ones: give one of them")
    if run.scratch_encoder and encoder is not None:
        raise InputError(None, "--scratch-encoder trains a new encoder: leave --encoder out")
    cfg, e2e = run.configs()
    bar = tqdm(desc="train F" + (" + encoder" if e2e else ""), unit="step", disable=not progress)

    def report(r: dict) -> None:
        who = r.get("model") or f"fold {r.get('fold')}"
        bar.update(1)
        bar.set_postfix_str(who)
        if r["step"] % 500 == 0 or r["step"] == cfg.steps:
            tqdm.write(f"{who}: step {r['step']} loss {r['loss']:.2f}")

    ds = open_dataset(data, progress=progress)
    try:
        rec = train_regressor_for_dataset(ds.path, out, held_out, encoder, cfg, callback=report, scenes=run.scenes,
                                          end_to_end=e2e,
                                          scratch_width=run.encoder_width if run.scratch_encoder else None)
    finally:
        bar.close()
    how = "" if e2e is None else (" end to end with a scratch encoder" if run.scratch_encoder
                                  else " end to end with its encoder")
    echo(f"trained F{how} on {', '.join(rec['training_takes'])} ({run.scenes} scene(s) each; held out: subject "
         f"{rec['held_out_subject']}); wrote {out}/regressor, {out}/encoder, {out}/guides_train.npz")
    return rec


def train_guides(out: str | Path, by: str = "person", align_context: bool = False, progress: bool = True,
                 echo: Echo = print) -> dict:
    """``egopose train guides``: rewrite the estimation model ``out``'s training guides from copies of its F
    trained on held-out folds (:func:`~egopose.models.estimator.rewrite_guides`; ``by="person"``: F's outputs as
    on a person it never saw), ``align_context``: their φ in the full F's coordinates. F, the encoder and the
    policy are kept. Returns the ``model.json`` record."""
    from tqdm import tqdm

    from egopose.models.estimator import rewrite_guides

    check_output_path(out, "dir", "--out")
    bar = tqdm(desc=f"guides by {by}", unit="step", disable=not progress)

    def report(r: dict) -> None:
        bar.update(1)
        bar.set_postfix_str(f"{by} {r.get('group', r.get('fold'))} held out")

    try:
        rec = rewrite_guides(out, by, align_context, callback=report)
    finally:
        bar.close()
    old, new = rec["replaced_mse_standardised"], rec["mse_standardised"]
    was = "" if old is None else f" (the replaced guides: {old['all']:.2f} / {old['pose']:.2f})"
    what = {"person": "never saw its person", "take": "never saw the take",
            "piece": "never saw that third of the take"}[by]
    echo(f"wrote {out}/guides_train.npz: every training frame predicted by an F that {what} ({rec['folds']} folds "
         f"of {rec['steps']} steps{', context aligned to F' if align_context else ''}); standardised MSE "
         f"{new['all']:.2f}, pose {new['pose']:.2f}{was}")
    return rec


def train_estimator(out: str | Path, init_from: str | Path | None = None, start_from_estimate: float = 0.0,
                    run: PPORun = PPORun(), progress: bool = True, pose_half_angle: bool = False,
                    velocity_target: bool = False, vgail: bool = False, reward: str = "paper",
                    action_filter: float = 0.0, residual_force: float = 0.0, velocity_target_step: bool = False,
                    pd_interpolate: bool = False, echo: Echo = print) -> list[dict]:
    """``egopose train estimator``: PPO estimation policy of the estimation model folder ``out`` (written by
    :func:`train_regressor`); resumes from ``out/policy/checkpoint``. ``pose_half_angle``, ``velocity_target``,
    ``velocity_target_step`` (implies ``velocity_target``), ``pd_interpolate``: see :class:`~egopose.sim.env.EnvConfig`.
    ``vgail``: the VGAIL baseline instead — torque actions, the reward of a video-conditioned discriminator
    (:mod:`egopose.rl.gail`). ``reward``: a row of the paper's Table 2 (:data:`~egopose.sim.rewards.REWARDS`;
    ``EnvConfig.reward``). ``action_filter``: α of the low-pass on the
    policy's correction (``EnvConfig.action_filter``; inference applies the same filter). ``residual_force``:
    S of residual force control (``EnvConfig.residual_force``; inference applies the wrench too); a warm start
    from a residual-force tracker needs the same S."""
    import dataclasses

    from egopose.data.dataset import Dataset
    from egopose.data.provenance import write_provenance_if_known
    from egopose.models.estimator import check_model_dataset, read_model_meta
    from egopose.rl.estimation import ESTIMATION_ENV
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    model = check_output_path(out, "dir", "--out")
    meta = read_model_meta(model, required=True)
    check_model_dataset(model, meta, Dataset(meta["dataset"]))
    from egopose.sim.rewards import REWARDS

    if reward not in REWARDS:
        raise InputError(None, f"--reward must be one of {', '.join(REWARDS)}, not {reward!r}")
    env = dataclasses.replace(ESTIMATION_ENV, init_from_guide=start_from_estimate, pose_half_angle=pose_half_angle,
                              velocity_target=velocity_target or velocity_target_step,
                              velocity_target_step=velocity_target_step, reward=reward, action_filter=action_filter,
                              residual_force=residual_force, pd_interpolate=pd_interpolate)
    if init_from is not None:
        _check_residual_force_source(init_from, residual_force)
    gail = None
    if vgail:
        from egopose.rl.gail import GailConfig

        if init_from is not None or velocity_target or velocity_target_step or reward != "paper" or action_filter \
                or residual_force or pd_interpolate:
            raise InputError(None, "--vgail trains torques from scratch on its discriminator's reward: no --init-from, "
                             "no --velocity-target, no --reward, no --action-filter, no --residual-force, "
                             "no --pd-interpolate")
        env, gail = dataclasses.replace(env, actuation="torque", residual_action=False), GailConfig()
    cfg = PPOTrainConfig(dataset=meta["dataset"], takes=tuple(meta["training_takes"]), out=str(model / "policy"),
                         guides=str(model / "guides_train.npz"), env=env, gail=gail,
                         **run.trainer_fields(), init_from=None if init_from is None else str(init_from))
    run.set_threads()
    trainer = Trainer(cfg, progress=progress)
    # what the policy saw, for the leak check: its training takes, F (the guides) and the policy it started from
    write_provenance_if_known(model / "policy", "policy", Dataset(meta["dataset"]), list(meta["training_takes"]),
                              [model / "regressor", *([init_from] if init_from is not None else [])])
    rows = trainer.train()
    _trained(rows, f"{model}/policy/checkpoint and {model}/policy/train_log.csv", echo)
    return rows


@dataclass(frozen=True)
class ForecastRun:
    """The options of ``egopose train forecaster`` (see its ``--help``); ``None`` keeps
    :data:`~egopose.rl.forecast_trainer.FORECAST_PPO`'s value."""

    iterations: int = 1000
    steps: int = 4096
    envs: int = 16
    chunk: int = 30
    seed: int = 0
    minutes: float | None = None
    action_std: float | None = None
    desired_kl: float | None = None
    epochs: int | None = None
    minibatch: int | None = None
    policy_lr: float | None = None
    start_from_estimate: float = 0.0      # share of episodes that start in the estimator's state (test-time starts)
    estimator: str | None = None          # the estimation model of those starts (default: the shipped one)
    velocity_target: bool = False         # PD towards the forecast's velocities too (for a velocity-target tracker)
    velocity_target_step: bool = False    # ... towards the forecast step's velocity (a --velocity-target-step tracker)
    residual_force: float = 0.0           # root wrench per unit action, body weights (a residual-force tracker; 0: off)
    head_from: str | None = None          # the forecast half, value and z-filter of this forecasting model
    pretrain_steps: int = 0               # supervised steps of the forecast half before PPO (a fresh run only)
    pretrain_self_frames: int = 0         # ... auto-conditioned on its own forecasts after every 5 true frames
    head_loss: float = 0.0                # weight of the head's regression on the visited states during PPO (0: off)
    pose_half_angle: bool = False         # Eq. 3 on half the rotation angle (the authors' code)
    pose_sharpness: float = 2.0           # k of Eq. 3's exp(−k Σ‖q ⊖ q̂‖²) (the paper: 2)
    ee_sharpness: float = 20.0            # k of Eq. 4's exp(−k Σ‖e − ê‖²) (the paper: 20)
    action_filter: float = 0.0            # α of a low-pass on the PD targets, also in every forecast (0: off)
    action_filter_upper: float | None = None  # ... its α on the trunk, neck, head and arms (None: action_filter's)
    init_noise: float = 0.0               # std (rad) of noise on the hinge angles of the ground-truth starts (0: off)
    decay: bool = True                    # Eq. 7's β = (T − t)/T on the reward (False: every frame weighs 1)
    estimated_start_subjects: tuple[str, ...] | None = None  # whose takes get estimated starts (None: every one)
    person_balance: float = 0.0           # episodes drawn to even out people (0: ∝ frames; person_balance_weights)
    leave_out_takes: tuple[str, ...] = ()  # training takes left out by name (e.g. a pool's copies of test frames)


#: the cached start states of a forecasting model folder (``start_from_estimate`` > 0)
START_STATES_FILE = "start_states.npz"


def forecaster_start_states(model: Path, ds, takes: Sequence[str], psi: list, estimator: Path,
                            progress: bool = True, echo: Echo = print,
                            estimate: Sequence[bool] | None = None) -> list:
    """The estimator's state at the end of the context of every START_STRIDE-th training window of each take
    (:func:`egopose.pipelines.forecast.start_states`: the test-time start), cached in ``model/start_states.npz``
    (reused when it was made by the same estimator for the same takes, ψ and ``estimate``). ``estimate`` (one
    bool per take, default all True): the takes left out get no start state (all rows NaN: their episodes start
    in the ground truth), and the estimator does not run on them. -> [StartStates per take]"""
    import time

    import numpy as np

    from egopose.features.flow import file_sha256
    from egopose.infer.estimate import EstimationModel
    from egopose.infer.forecasters import START_VELOCITY_FRAMES
    from egopose.io import read_npz, write_npz
    from egopose.pipelines.forecast import START_STRIDE, start_states
    from egopose.rl.forecast_trainer import CONTEXT, HORIZON
    from egopose.sim.env import StartStates

    import hashlib

    key = np.array([file_sha256(f) for f in sorted((estimator / "policy").glob("*.safetensors"))
                    + sorted((estimator / "regressor").glob("*.safetensors"))] + list(takes)
                   + [hashlib.sha256(np.ascontiguousarray(p).tobytes()).hexdigest() for p in psi]
                   + [f"velocity over {START_VELOCITY_FRAMES} frames"])
    if estimate is not None:
        if len(estimate) != len(takes):
            raise ValueError(f"estimate: one flag per take ({len(takes)}), got {len(estimate)}")
        if not all(estimate):  # the key of an all-True mask is the key without one (old caches stay valid)
            key = np.append(key, "estimated: " + "".join("1" if e else "0" for e in estimate))
    cache = model / START_STATES_FILE
    model.mkdir(parents=True, exist_ok=True)
    if cache.exists():
        got = read_npz(cache)
        if "key" in got and got["key"].shape == key.shape and (got["key"] == key).all():
            return [StartStates(got[f"qpos{k}"], got[f"qvel{k}"]) for k in range(len(takes))]
        echo(f"{cache}: made by another estimator or for other takes; estimating the start states again")
    est = EstimationModel.load(estimator)
    t0 = time.time()
    out, arrays = [], {"key": key}
    for k, (n, p) in enumerate(zip(takes, psi)):
        q = ds.take(n).qpos
        if estimate is not None and not estimate[k]:
            sq, sv = np.full(q.shape, np.nan), np.full((q.shape[0], est.humanoid.nv), np.nan)
        else:
            sq, sv = start_states(est, p, q, ds.fps, CONTEXT, HORIZON, START_STRIDE, progress, n)
        out.append(StartStates(sq, sv))
        arrays[f"qpos{k}"], arrays[f"qvel{k}"] = sq, sv
    write_npz(cache, **arrays)
    echo(f"estimated the start states of every {START_STRIDE}rd window in {time.time() - t0:.0f} s ({cache})")
    return out


def forecast_env(run: ForecastRun):
    """The forecasting env's config for a run: :data:`~egopose.rl.forecast_trainer.FORECAST_ENV` with the run's
    share of estimated starts, its Eq. 3 variant (half angle, sharpness), Eq. 4's sharpness, its action filter
    (and the upper body's), the noise on its ground-truth starts' hinge angles (the estimated starts are used as
    they are) and whether Eq. 7's decay weighs the reward."""
    import dataclasses

    from egopose.rl.forecast_trainer import FORECAST_ENV

    return dataclasses.replace(FORECAST_ENV, init_from_start=run.start_from_estimate,
                               pose_half_angle=run.pose_half_angle, pose_sharpness=run.pose_sharpness,
                               ee_sharpness=run.ee_sharpness, action_filter=run.action_filter,
                               action_filter_upper=run.action_filter_upper, init_noise=run.init_noise,
                               residual_force=run.residual_force, decay=run.decay)


def head_policy_dir(folder: str | Path) -> Path:
    """The policy folder of a forecasting model folder (``MODEL/policy``), or the folder itself."""
    from egopose.models.forecaster import POLICY_SUBDIR

    folder = Path(folder)
    return folder / POLICY_SUBDIR if (folder / POLICY_SUBDIR).is_dir() else folder


def train_forecaster(out: str | Path, data: str | Path | None = None, held_out: str | None = None,
                     init_from: str | Path | None = None, encoder: str | Path | None = None,
                     run: ForecastRun = ForecastRun(), progress: bool = True, echo: Echo = print) -> list[dict]:
    """``egopose train forecaster``: the forecasting policy (paper Sec. 3.2) with recurrent PPO on the cross-subject
    training takes (every subject's first 80 % but ``held_out``'s), ψ from their lab video with ``encoder``
    (default: the shipped forecasters' ``egopose/pretrained/forecast_encoder``; copied into ``out/encoder``),
    optionally warm-started from a tracker (``init_from``). With ``run.start_from_estimate`` = P, that share of the
    episodes starts in the estimator's state after the context (``run.estimator``, default the shipped one, on its
    own ψ; :func:`forecaster_start_states`) instead of the ground truth — of every take, or with
    ``run.estimated_start_subjects`` of those people's takes only (the others always start in the ground truth).
    ``run.person_balance``: episodes drawn to even out people (:func:`~egopose.data.protocols.person_balance_weights`).
    ``run.leave_out_takes``: training takes dropped by name (a pool's copies of another dataset's test frames).
    Writes ``out/model.json`` and ``out/policy/`` (checkpoint, train_log.csv); resumes from
    ``out/policy/checkpoint``."""
    import dataclasses
    import shutil

    from egopose.data.protocols import held_out_subject, training_takes
    from egopose.features.cnn import MODEL_ENCODER_SUBDIR, read_encoder_meta
    from egopose.features.flow import file_sha256
    from egopose.models.forecaster import MODEL_FILE, POLICY_SUBDIR, read_model_meta, write_model_meta
    from egopose.pretrained import pretrained_dir
    from egopose.rl.forecast_nets import ForecastNetConfig
    from egopose.rl.forecast_trainer import (CONTEXT, FORECAST_PPO, HORIZON, ForecastTrainConfig,
                                             ForecastTrainer, load_training_psi)

    model = check_output_path(out, "dir", "--out")
    ds = open_dataset(data, progress=progress)
    s0 = held_out_subject(ds, held_out)
    takes = training_takes(ds, s0)
    unknown = [n for n in run.leave_out_takes if n not in takes]
    if unknown:
        raise InputError(ds.path, f"--leave-out-takes: {unknown[0]!r} is not a training take of this dataset "
                         f"(held-out subject {s0})")
    left_out = set(run.leave_out_takes)
    takes = [n for n in takes if n not in left_out]
    enc = Path(encoder) if encoder is not None else pretrained_dir("forecast_encoder")
    read_encoder_meta(enc)  # a missing or damaged encoder stops here
    meta = {"dataset": str(ds.path), "held_out_subject": s0, "training_takes": takes, "family": "lab",
            "encoder": MODEL_ENCODER_SUBDIR, "encoder_source": str(enc),
            "encoder_sha256": file_sha256(enc / "encoder.safetensors"),
            "context_frames": CONTEXT, "horizon": HORIZON,
            "init_from": None if init_from is None else str(init_from)}
    if run.leave_out_takes:
        meta.update(left_out_takes=sorted(run.leave_out_takes))
    if not 0.0 <= run.start_from_estimate <= 1.0:
        raise InputError(None, f"--start-from-estimate is a probability, not {run.start_from_estimate}")
    if run.velocity_target_step and not run.velocity_target:
        raise InputError(None, "--velocity-target-step chooses the target velocity of --velocity-target, which is off")
    if run.head_from is not None:
        if init_from is None:
            raise InputError(None, "--head-from completes a warm start from a tracker: give --init-from TRACKER")
        meta.update(head_from=str(run.head_from))
    est_dir = None
    if run.start_from_estimate > 0:
        est_dir = Path(run.estimator) if run.estimator is not None else pretrained_dir("estimator")
        if not (est_dir / "policy" / "policy.safetensors").exists():
            raise InputError(est_dir / "policy" / "policy.safetensors", "missing: not an estimation model folder")
        meta.update(start_from_estimate=run.start_from_estimate, start_estimator=str(est_dir))
    estimate = None
    if run.estimated_start_subjects is not None:
        if est_dir is None:
            raise InputError(None, "--estimated-start-subjects needs --start-from-estimate P > 0")
        train_subjects = {ds.entry(n)["subject"] for n in takes}
        bad = [s for s in run.estimated_start_subjects if s not in train_subjects]
        if bad:
            raise InputError(ds.path, f"--estimated-start-subjects: {bad[0]!r} has no training take here "
                             f"(training subjects: {', '.join(sorted(train_subjects))})")
        chosen = set(run.estimated_start_subjects)
        estimate = [ds.entry(n)["subject"] in chosen for n in takes]
        meta.update(estimated_start_subjects=sorted(chosen))
    weights = None
    if run.person_balance > 0:
        from egopose.data.protocols import person_balance_weights

        weights = person_balance_weights(ds, takes, run.person_balance)
        meta.update(person_balance=run.person_balance)
    if (model / MODEL_FILE).exists():  # a resume must continue the same run
        old = read_model_meta(model)
        for k in ("dataset", "held_out_subject", "training_takes", "encoder_sha256"):
            if old.get(k) != meta[k]:
                raise InputError(model / MODEL_FILE, f"this model was trained with {k} = {old.get(k)!r}, the "
                                 f"command asks for {meta[k]!r}; use another --out")
    ppo = FORECAST_PPO
    for k in ("action_std", "desired_kl", "epochs", "minibatch", "policy_lr"):
        if getattr(run, k) is not None:
            ppo = dataclasses.replace(ppo, **{k: getattr(run, k)})
    cfg = ForecastTrainConfig(dataset=str(ds.path), takes=tuple(takes), out=str(model / POLICY_SUBDIR),
                              encoder=str(enc), iterations=run.iterations, steps_per_iter=run.steps,
                              num_envs=run.envs, chunk=run.chunk, seed=run.seed, ppo=ppo,
                              time_limit_s=None if run.minutes is None else 60 * run.minutes,
                              init_from=None if init_from is None else str(init_from),
                              env=forecast_env(run),
                              head_from=None if run.head_from is None else str(head_policy_dir(run.head_from)),
                              net=ForecastNetConfig(velocity_lead=run.velocity_target and not run.velocity_target_step,
                                                    step_lead=run.velocity_target_step,
                                                    wrench_dim=6 if run.residual_force > 0 else 0),
                              pretrain_steps=run.pretrain_steps, pretrain_self_frames=run.pretrain_self_frames,
                              head_loss=run.head_loss,
                              take_weights=weights)
    psi = load_training_psi(ds, list(takes), enc)  # every take's ψ first: bad input stops here
    starts = None
    if est_dir is not None:  # the estimator's start states come from its own ψ
        same = read_encoder_meta(est_dir / "encoder")["weights_sha256"] == meta["encoder_sha256"]
        est_psi = psi if same else load_training_psi(ds, list(takes), est_dir / "encoder")
        starts = forecaster_start_states(model, ds, takes, est_psi, est_dir, progress, echo, estimate)
    trainer = ForecastTrainer(cfg, psi=psi, progress=progress, start_states=starts)
    if not (model / MODEL_ENCODER_SUBDIR / "encoder.safetensors").exists():  # the model carries its ψ encoder
        model.mkdir(parents=True, exist_ok=True)
        with atomic_dir(model / MODEL_ENCODER_SUBDIR) as tmp:
            for f in ("encoder.safetensors", "encoder.json"):
                shutil.copy2(enc / f, Path(tmp) / f)
    write_model_meta(model, meta)
    rows = trainer.train()
    _trained(rows, f"{model}/model.json, {model}/policy/checkpoint and {model}/policy/train_log.csv", echo)
    return rows
