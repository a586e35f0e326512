"""Training the forecasting policy (paper Sec. 3.2, 4.4) with recurrent PPO: collect, update, log, checkpoint, resume.

Episodes: 120-frame fragments of the training takes — the first 30 frames are the context (their ψ only), the
humanoid starts in the ground-truth state of the 30th and is simulated for 90 frames; reward Eq. 2 with the
forecasting weights (0.3, 0.5, 0.1, 0.1) times Eq. 7's β = (T − t)/T (:data:`FORECAST_ENV`); a fall ends the
episode. Collection is one process, N envs stepped together (:mod:`egopose.rl.recurrent`).

Logs: ``OUT/train_log.csv`` (reward, each Eq. 2 term, episode length, stays-up share, falls/min, KL, clip fraction,
the first minibatch's ratio deviation, losses, rates) and TensorBoard events in ``OUT/tb``.

Checkpoints use :mod:`egopose.rl.checkpoint`'s format and transaction unchanged (``OUT/checkpoint/``: weights,
Adam moments, z-filter, RNG states of the learner, the collector's env and noise, and torch; the log), so a
run killed at any point resumes to the weights of an uninterrupted one.

Warm start (``init_from``, a tracking run or model folder): the tracker's MLP becomes the policy's T network and
its z-filter's state half our z-filter (:func:`~egopose.rl.forecast_nets.warm_start_from_tracker`); the value
starts fresh (the tracker's value is of the undecayed tracking reward, with the reference as input). From a
*forecasting* run or model folder instead, policy, value and z-filter are copied as they are (the optimiser moments,
RNG states and log start fresh): a forecaster continued on other inputs, e.g. ψ of a retrained flow encoder. A
tracker trained with PD towards a target velocity (``EnvConfig.velocity_target``) needs ``net.velocity_lead``, which
gives the policy that law's ctrl offset for the forecast's hinge velocities (kd/kp of the env's actuators); one
trained towards the velocity of the step into its target (``velocity_target_step``) needs ``net.step_lead``, the
same law on the forecast's own step; one with a residual root force (``residual_force``) needs the same
``env.residual_force`` and ``net.wrench_dim`` = 6. ``head_from`` (a forecasting run, with ``init_from`` a tracker)
takes the *forecast half* — φ's and ν's LSTMs, the head Δ and σ_q (:data:`FORECAST_HALF`) — the value and the
z-filter from that run, and folds the tracker into T through that z-filter: a trained forecaster's targets on
another tracker.
``pretrain_steps`` > 0 fits the forecast half by regression on the training takes before the first PPO iteration
(:mod:`egopose.rl.forecast_pretrain`; log ``OUT/pretrain_log.csv``, then a checkpoint at iteration 0).
``head_loss`` > 0 keeps that regression on during PPO, on the states the rollouts visit (the reference's next state
as the target; :func:`~egopose.rl.recurrent.recurrent_ppo_update`); not in the paper.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from egopose.errors import InputError
from egopose.io import reading
from egopose.rl.checkpoint import (CHECKPOINT_SUBDIR, CONFIG_FILE, LOG_FILE, NORMALIZER_FILE, STATE_FILE,
                                   checkpoint_dir, load_checkpoint, read_config, read_log, read_normalizer,
                                   read_state_dicts, recover_checkpoint, save_checkpoint)
from egopose.rl.forecast_nets import ForecastNetConfig, ForecastPolicy, ForecastValue, warm_start_from_tracker
from egopose.rl.normalizer import RunningNorm
from egopose.rl.ppo import PPOConfig
from egopose.rl.recurrent import ForecastCollector, recurrent_ppo_update
from egopose.rl.trainlog import parse_log, render_log, run_iterations
from egopose.sim.env import EnvConfig
from egopose.sim.rewards import RewardWeights

#: the supervised fit's log in the run folder (``pretrain_steps`` > 0)
PRETRAIN_LOG = "pretrain_log.csv"
#: The forecasting protocol's context and horizon (equal to :mod:`egopose.infer.forecast`'s, which sits above rl).
CONTEXT = 30
HORIZON = 90
#: Forecasting episodes: no reference in the observation, absolute PD targets, Eq. 7's decay, the forecasting
#: weights (w_q, w_e, w_p, w_v) = (0.3, 0.5, 0.1, 0.1), starts after the context.
FORECAST_ENV = EnvConfig(horizon=HORIZON, decay=True, obs_reference=False, residual_action=False,
                         weights=RewardWeights(pose=0.3, end_effector=0.5, root_pose=0.1, root_velocity=0.1),
                         min_start=CONTEXT - 1)
#: the parts of a :class:`ForecastPolicy` that forecast (``head_from`` copies them): φ's LSTM, ν's cell, the head Δ
#: and its per-hinge scale σ_q; the rest (T, σ, the lead's buffers) comes from the tracker and the env
FORECAST_HALF = ("ctx", "cell", "head", "target_scale")
#: PPO for forecasting: the paper's γ, clip and learning rates; σ = 0.1 (the tracker's); an adaptive policy rate,
#: adapted once per update (per-minibatch adaptation climbed and collapsed within every update: docs/forecasting.md).
FORECAST_PPO = PPOConfig(action_std=0.1, epochs=5, minibatch=1024, desired_kl=0.01, kl_adapt="iteration")


@dataclass(frozen=True)
class ForecastTrainConfig:
    """One forecasting PPO run (``out``: its run folder; ``encoder``: the ψ encoder folder, recorded)."""

    dataset: str
    takes: tuple[str, ...]
    out: str
    encoder: str | None = None
    iterations: int = 100
    steps_per_iter: int = 4096
    num_envs: int = 16
    chunk: int = 30                        # sequence length of the minibatches (stored LSTM states at each start)
    seed: int = 0
    checkpoint_every: int = 1
    time_limit_s: float | None = None      # stop (after a checkpoint) when exceeded
    context_frames: int = CONTEXT
    env: EnvConfig = FORECAST_ENV
    ppo: PPOConfig = FORECAST_PPO
    net: ForecastNetConfig = field(default_factory=ForecastNetConfig)
    init_from: str | None = None           # warm start from a tracking policy (see the module docstring)
    head_from: str | None = None           # ... with the forecast half, value and z-filter of a forecasting run
    pretrain_steps: int = 0                # supervised steps of the forecast half before PPO (forecast_pretrain)
    pretrain_self_frames: int = 0          # ... auto-conditioned: own forecasts after every 5 ground-truth inputs
    head_loss: float = 0.0                 # weight of the head's regression on the visited states beside PPO (0: off)
    take_weights: tuple[float, ...] | None = None   # per-take episode-start factors (None: ∝ frames)


def config_from_json(d: dict, path: str | Path | None = None) -> ForecastTrainConfig:
    """The config of its ``dataclasses.asdict`` form (a checkpoint's ``config.json``), validated."""
    with reading(path, "wrong forecasting config"):
        known = {f.name for f in dataclasses.fields(ForecastTrainConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown settings: {', '.join(unknown)}")
        d = dict(d)
        d["takes"] = tuple(d["takes"])
        if d.get("take_weights") is not None:
            d["take_weights"] = tuple(float(w) for w in d["take_weights"])
        d["env"] = EnvConfig.from_dict(d.get("env", {}))
        ppo = d.get("ppo", {})
        bad = set(ppo) - {f.name for f in dataclasses.fields(PPOConfig)}
        if bad:
            raise ValueError(f"unknown ppo settings: {', '.join(sorted(bad))}")
        d["ppo"] = PPOConfig(**ppo)
        d["net"] = ForecastNetConfig.from_dict(d.get("net", {}))
        return ForecastTrainConfig(**d)


def load_training_psi(dataset, takes: list[str], encoder: str | Path, family: str = "lab") -> list[np.ndarray]:
    """ψ (T_k, 128) of each take's ``family`` video with the encoder in ``encoder`` (cached beside the video)."""
    from egopose.features.cache import features_for_take

    out = []
    for n in takes:
        d = dataset.video_dir(family, n)
        if not (d / "ego.npy").exists():
            raise InputError(d, f"no rendered {family} video for take {n}; run 'egopose video render' first")
        psi = features_for_take(d, encoder)
        if len(psi) != dataset.take(n).num_frames:
            raise InputError(d, f"{len(psi)} video frames but {dataset.take(n).num_frames} poses")
        out.append(np.asarray(psi, dtype=np.float32))
    return out


def is_forecasting_config(conf: dict) -> bool:
    """Whether a checkpoint's ``config.json`` is a :class:`ForecastTrainConfig` (not a tracker's)."""
    return "context_frames" in conf and "state_hidden" in conf.get("net", {})


class ForecastTrainer:
    """Recurrent PPO of the forecasting policy. ``psi``: ψ per take (default: computed with ``cfg.encoder``);
    ``start_states``: per take, the states episodes may start in (``cfg.env.init_from_start``: how often; see
    :class:`~egopose.sim.env.StartStates`)."""

    def __init__(self, cfg: ForecastTrainConfig, psi: list[np.ndarray] | None = None, progress: bool = True,
                 callback=None, start_states=None):
        from egopose.data.dataset import Dataset
        from egopose.humanoid.model import Humanoid
        from egopose.sim.env import ImitationBatch
        from egopose.sim.features import StateLayout
        from egopose.sim.reference import load_references

        self.cfg, self.out, self.progress, self.callback = cfg, Path(cfg.out), progress, callback
        torch.manual_seed(cfg.seed)
        torch.use_deterministic_algorithms(True)
        ds = Dataset(cfg.dataset)
        if psi is None:
            if cfg.encoder is None:
                raise ValueError("ForecastTrainer needs psi or cfg.encoder")
            psi = load_training_psi(ds, list(cfg.takes), cfg.encoder)
        h = Humanoid.load()
        self.layout = StateLayout(h.num_hinges)
        self.references = load_references(ds, list(cfg.takes), h)
        self.start_states = start_states
        weights = None if cfg.take_weights is None else np.asarray(cfg.take_weights, dtype=float)
        env = ImitationBatch(h, self.references, cfg.num_envs, cfg.env, seed=cfg.seed, start_states=start_states,
                             take_weights=weights)
        self.collector = ForecastCollector(env, psi, cfg.context_frames, cfg.seed)
        S, H = self.layout.size, h.num_hinges
        self.policy = ForecastPolicy(S, H, self.layout.hinge_pos.start, cfg.net, cfg.ppo.action_std)
        if cfg.net.velocity_lead or cfg.net.step_lead:
            if cfg.env.velocity_target or cfg.env.residual_action:
                raise ValueError("velocity_lead and step_lead are the policy's own target-velocity laws on a plain "
                                 "PD env (env.velocity_target and env.residual_action off)")
            self.policy.lead.copy_(torch.as_tensor(env.kd_over_kp, dtype=torch.float32))
        if cfg.net.step_lead:
            self.policy.step_rate.fill_(1.0 / env.dt)
        if (cfg.net.wrench_dim > 0) != (cfg.env.residual_force > 0):
            raise ValueError("a root wrench in the policy's actions (net.wrench_dim) needs env.residual_force, and "
                             "the reverse")
        if not cfg.head_loss >= 0:
            raise ValueError(f"head_loss must be >= 0, got {cfg.head_loss!r}")
        if cfg.head_from is not None and cfg.init_from is None:
            raise ValueError("head_from completes a warm start from a tracker (init_from)")
        self.value = ForecastValue(S, cfg.net)
        self.opt_pi = torch.optim.Adam(self.policy.parameters(), lr=cfg.ppo.policy_lr)
        self.opt_v = torch.optim.Adam(self.value.parameters(), lr=cfg.ppo.value_lr)
        self.norm = RunningNorm(S)
        self.rng = np.random.default_rng(cfg.seed)
        self.iteration, self.samples = 0, 0
        self.log_rows: list[dict] = []
        self.warm_started_from: str | None = None
        if recover_checkpoint(self.out) is not None:
            self.load()
        else:
            if cfg.init_from is not None:
                self.warm_start(cfg.init_from)
            if cfg.pretrain_steps > 0:
                self.pretrain()

    def pretrain(self) -> list[dict]:
        """The supervised fit of the forecast half (:mod:`egopose.rl.forecast_pretrain`) on the training takes'
        ground truth and start states, logged to ``OUT/pretrain_log.csv``; then a checkpoint at iteration 0, so a
        resumed run does not fit again."""
        from egopose.io import write_text
        from egopose.rl.forecast_pretrain import HeadPretrainConfig, pretrain_forecast_head
        from egopose.sim.features import state_vector

        starts = None
        if self.start_states is not None:
            starts = []
            for ss in self.start_states:
                z, f = np.full((ss.qpos.shape[0], self.layout.size), np.nan), ss.frames()
                z[f] = state_vector(ss.qpos[f], ss.qvel[f])
                starts.append(z)
        pc = HeadPretrainConfig(steps=self.cfg.pretrain_steps, seed=self.cfg.seed,
                                self_frames=self.cfg.pretrain_self_frames,
                                estimated_start=self.cfg.env.init_from_start if starts is not None else 0.0)
        rows = pretrain_forecast_head(self.policy, [r.state for r in self.references], self.collector.psi,
                                      self.norm.mean, self.norm.std, self.norm.clip, self.cfg.context_frames,
                                      self.cfg.env.min_start, pc, starts)
        self.out.mkdir(parents=True, exist_ok=True)
        write_text(self.out / PRETRAIN_LOG, "step,loss,hold_loss\n" + "".join(
            f"{r['step']},{r['loss']:.6g},{r['hold_loss']:.6g}\n" for r in rows))
        self.save()
        return rows

    # ---- warm start, checkpoints ------------------------------------------------------------------------
    def warm_start(self, source: str | Path) -> None:
        """T ← the tracker's MLP, our z-filter ← its state half (count capped so it keeps adapting); or, from a
        forecasting policy, everything but the optimisers (:meth:`_warm_start_from_forecaster`)."""
        ck = checkpoint_dir(source)
        conf = read_config(ck)
        if is_forecasting_config(conf):
            return self._warm_start_from_forecaster(ck, conf)
        env = conf.get("env", {})
        if not (env.get("obs_reference", True) and env.get("residual_action", False)):
            raise InputError(ck / CONFIG_FILE, "cannot warm-start: not a tracking policy (needs obs_reference and "
                             "residual_action)")
        net = self.cfg.net
        vt, vstep = bool(env.get("velocity_target", False)), bool(env.get("velocity_target_step", False))
        if vt != (net.velocity_lead or net.step_lead):
            raise InputError(ck / CONFIG_FILE, "cannot warm-start: the tracker was trained "
                             + ("with" if vt else "without") + " PD towards a target velocity, this forecaster "
                             + ("has" if net.velocity_lead or net.step_lead else "has no")
                             + " velocity lead (egopose train forecaster --velocity-target [--velocity-target-step])")
        if env.get("pd_interpolate", False):
            raise InputError(ck / CONFIG_FILE, "cannot warm-start: the tracker moved its PD targets within the step "
                             "(--pd-interpolate); the forecaster holds them")
        if vt and vstep != net.step_lead:
            raise InputError(ck / CONFIG_FILE, "cannot warm-start: the tracker steers to the velocity of "
                             + ("the step into its target (--velocity-target-step)" if vstep else "its target frame")
                             + ", this forecaster's lead is "
                             + ("its step's" if net.step_lead else "its target's own velocity")
                             + " (egopose train forecaster --velocity-target"
                             + (" --velocity-target-step)" if vstep else ", without --velocity-target-step)"))
        rf = float(env.get("residual_force", 0.0))
        if rf != self.cfg.env.residual_force:
            raise InputError(ck / CONFIG_FILE, f"cannot warm-start: the tracker was trained with a residual root force "
                             f"of {rf} body weights per unit (0: none), this forecaster has "
                             f"{self.cfg.env.residual_force} (egopose train forecaster --residual-force)")
        pol, _ = read_state_dicts(ck)
        nm = read_normalizer(ck)
        S = self.layout.size
        if nm["mean"].size != 2 * S:
            raise InputError(ck / NORMALIZER_FILE, f"cannot warm-start: a z-filter of {nm['mean'].size} inputs, a "
                             f"tracker of this humanoid reads {2 * S}")
        head = None
        if self.cfg.head_from is not None:  # the forecast half's z-filter is the one T is folded into
            hck = checkpoint_dir(self.cfg.head_from)
            head = self._forecaster_weights(hck, read_config(hck), shapes_only=True)
            self.norm.mean, self.norm.var = head[2]["mean"].copy(), head[2]["var"].copy()
            self.norm.count = float(head[2]["count"].ravel()[0])
        else:
            self.norm.mean, self.norm.var = nm["mean"][:S].copy(), nm["var"][:S].copy()
            self.norm.count = float(min(float(nm["count"].ravel()[0]), 2e5))
        from egopose.rl.normalizer import std_from_var

        tstd = torch.as_tensor(std_from_var(nm["var"]))
        with reading(ck / "policy.safetensors", "cannot warm-start"):
            warm_start_from_tracker(self.policy, pol, torch.as_tensor(self.norm.mean), torch.as_tensor(self.norm.std),
                                    torch.as_tensor(nm["mean"]), tstd)
        self.warm_started_from = str(ck)
        if head is not None:
            hpol, hval, _ = head
            keep = {k: v for k, v in hpol.items() if k.split(".")[0] in FORECAST_HALF}
            with reading(hck / "policy.safetensors", "cannot take the forecast half"):
                missing = self.policy.load_state_dict(keep, strict=False).missing_keys
                if any(k.split(".")[0] in FORECAST_HALF for k in missing):
                    raise ValueError(f"missing {', '.join(k for k in missing if k.split('.')[0] in FORECAST_HALF)}")
                self.value.load_state_dict(hval)
            self.warm_started_from = f"{ck} + the forecast half of {hck}"

    def _forecaster_weights(self, ck: Path, conf: dict, shapes_only: bool = False):
        """(policy, value, z-filter) of a forecasting checkpoint, checked: its network config must be this run's
        (``shapes_only``: its sizes — the lead laws and the wrench may differ)."""
        if not is_forecasting_config(conf):
            raise InputError(ck / CONFIG_FILE, "not a forecasting policy")
        theirs = ForecastNetConfig.from_dict(conf["net"])
        if shapes_only:
            keep = ("velocity_lead", "step_lead", "wrench_dim")
            theirs = dataclasses.replace(theirs, **{k: getattr(self.cfg.net, k) for k in keep})
        if theirs != self.cfg.net:
            raise InputError(ck / CONFIG_FILE, "cannot warm-start: the forecasting policy's network config differs "
                             "from this run's")
        pol, val = read_state_dicts(ck)
        nm = read_normalizer(ck)
        if nm["mean"].size != self.layout.size:
            raise InputError(ck / NORMALIZER_FILE, f"cannot warm-start: a z-filter of {nm['mean'].size} inputs, "
                             f"this humanoid's state has {self.layout.size}")
        return pol, val, nm

    def _warm_start_from_forecaster(self, ck: Path, conf: dict) -> None:
        """Policy, value and z-filter ← a forecasting checkpoint's, which must have this run's network config."""
        pol, val, nm = self._forecaster_weights(ck, conf)
        with reading(ck / "policy.safetensors", "cannot warm-start: weights do not fit the forecasting policy"):
            self.policy.load_state_dict(pol)
            self.value.load_state_dict(val)
        self.policy.log_std.fill_(math.log(self.cfg.ppo.action_std))
        self.norm.mean, self.norm.var = nm["mean"].copy(), nm["var"].copy()
        self.norm.count = float(nm["count"].ravel()[0])
        self.warm_started_from = str(ck)

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"pi": self.opt_pi, "v": self.opt_v}

    def save(self) -> None:
        save_checkpoint(self.out, self.policy, self.value, self._optimizers(), self.norm,
                        {"iteration": self.iteration, "samples": self.samples,
                         "learner_rng": self.rng.bit_generator.state, "worker_rng": [self.collector.get_rng_state()],
                         "torch_rng": torch.get_rng_state().tolist(),
                         "policy_lr": self.opt_pi.param_groups[0]["lr"],
                         "warm_started_from": self.warm_started_from},
                        dataclasses.asdict(self.cfg), log=render_log(self.log_rows))

    def load(self) -> None:
        """Resume from ``OUT/checkpoint``: weights, optimisers, z-filter, every RNG state, the log."""
        ck = self.out / CHECKPOINT_SUBDIR
        st = load_checkpoint(ck, self.policy, self.value, self._optimizers(), self.norm)
        self.policy.log_std.fill_(math.log(self.cfg.ppo.action_std))
        self.iteration, self.samples = st["iteration"], st["samples"]
        self.rng.bit_generator.state = st["learner_rng"]
        if len(st["worker_rng"]) != 1:
            raise InputError(ck / STATE_FILE, f"{len(st['worker_rng'])} collector RNG states, a forecasting run has 1")
        self.collector.set_rng_state(st["worker_rng"][0])
        with reading(ck / STATE_FILE, "wrong torch_rng"):
            torch.set_rng_state(torch.tensor(st["torch_rng"], dtype=torch.uint8))
        if self.cfg.ppo.desired_kl > 0 and "policy_lr" in st:
            for g in self.opt_pi.param_groups:
                g["lr"] = float(st["policy_lr"])
        self.warm_started_from = st.get("warm_started_from")
        text = read_log(ck)
        rows = parse_log(text, ck / LOG_FILE, repair=False) if text is not None else []
        self.log_rows = [r for r in rows if int(r["iteration"]) <= self.iteration]

    # ---- training ---------------------------------------------------------------------------------------
    def collect(self) -> dict:
        c = self.cfg
        return self.collector.collect(self.policy, self.value, self.norm.mean, self.norm.std, self.norm.clip,
                                      c.steps_per_iter, c.ppo.gamma, c.ppo.lam, c.chunk)

    def iterate(self) -> dict:
        t0 = time.time()
        batch = self.collect()
        t1 = time.time()
        stats = recurrent_ppo_update(self.policy, self.value, self.opt_pi, self.opt_v, batch, self.cfg.ppo, self.rng,
                                     self.cfg.head_loss)
        t2 = time.time()
        self.norm.update(batch["obs_raw"])  # z-filter: the states seen this iteration, used from the next one on
        n = batch["samples"]
        self.samples += n
        self.iteration += 1
        ep = batch["ep_len"]
        return {"iteration": self.iteration, "samples": self.samples, "reward": float(batch["rew"].mean()),
                **{f"r_{k}": v for k, v in batch["terms"].items()},
                "episode_len": float(np.mean(ep)) if ep else float("nan"),
                "stays_up": float(np.mean(batch["stayed_up"])) if ep else float("nan"),
                "episodes": len(ep), "falls_per_min": batch["falls"] / (n / 30.0 / 60.0),
                "collect_s": t1 - t0, "update_s": t2 - t1, "samples_per_s": n / (t2 - t0), **stats}

    def train(self) -> list[dict]:
        """Iterate to ``cfg.iterations`` (or the time limit): log (``OUT/train_log.csv``, TensorBoard in ``OUT/tb``),
        checkpoint, report each row to ``callback``. Returns this call's rows."""
        return run_iterations(self, "forecast ppo", {"reward": ("reward", ".3f"), "len": ("episode_len", ".0f"),
                                                     "up": ("stays_up", ".2f"), "sps": ("samples_per_s", ".0f")})

