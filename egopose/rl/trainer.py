"""The PPO training loop: collect with a worker pool, update, log to TensorBoard, checkpoint, resume.

Checkpoints: ``OUT/checkpoint/``, replaced atomically, in the format of :mod:`egopose.rl.checkpoint`
(weights, Adam moments, z-filter, iteration, samples, RNG states of the learner and every worker, config,
the log). ``OUT/train_log.csv`` and TensorBoard events in ``OUT/tb`` hold the curves.

Overlapped collection (``PPOTrainConfig.overlap``): right after the batch of iteration k arrives, the workers
start collecting the batch of iteration k + 1 with the parameters of iteration k (those before its update),
while the learner updates on batch k. This changes the algorithm: every batch but the first comes from a
policy one update behind the one it updates (the stored behaviour log-probabilities keep the PPO ratio
correct; the z-filter that normalised the batch is one iteration older too). A checkpoint then holds the
parameters of the collection in flight and the workers' RNG states at its start (``pending.safetensors``), so
that a resume starts the same collection again: a killed overlapped run resumes exactly. It pays where the
learner has cores of its own beside the workers' (a Ray cluster, more cores than workers + learner need);
on a machine whose cores the workers already fill, the update only competes with them (docs/sim.md).

Checkpoint and log are one transaction: the log up to an iteration is saved inside its checkpoint, and
``OUT/train_log.csv`` is rewritten whole (atomically) after it; a resume starts from the newest complete
checkpoint on disk (:func:`~egopose.rl.checkpoint.recover_checkpoint`) and its log, so a run killed at any
point has one row per iteration and the weights of an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from egopose.io import reading
from egopose.rl.gail import GailConfig
from egopose.rl.checkpoint import (CHECKPOINT_SUBDIR, LOG_FILE, STATE_FILE, load_checkpoint, params_from, read_log,
                                   read_pending, recover_checkpoint, save_checkpoint)
from egopose.rl.trainlog import parse_log, read_log_file, render_log, run_iterations
from egopose.rl.networks import GaussianPolicy, ValueNet
from egopose.rl.normalizer import RunningNorm
from egopose.rl.pool import make_pool
from egopose.rl.ppo import PPOConfig, ppo_update
from egopose.rl.rollout import Params, WorkerSpec, next_observations
from egopose.sim.env import EnvConfig
from egopose.sim.rewards import TERMS

#: Logged per-step quantities of the env that are not reward terms (logged without the ``r_`` prefix).
MEASURES = ("force_bw",)
#: the GAIL discriminator's file in a checkpoint
DISCRIMINATOR_FILE = "discriminator.safetensors"


@dataclass(frozen=True)
class PPOTrainConfig:
    """One PPO run: what it trains on, how long, where it writes (``out``), and the PPO settings."""

    dataset: str
    takes: tuple[str, ...]
    out: str
    iterations: int = 100
    steps_per_iter: int = 50_000          # paper: 50k timesteps per iteration
    num_workers: int = 2
    envs_per_worker: int = 16
    seed: int = 0
    checkpoint_every: int = 1
    time_limit_s: float | None = None     # stop (after a checkpoint) when exceeded
    ray_address: str | None = None
    inline: bool = False
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    guides: str | None = None             # per-take video guides (.npz), appended to the observation
    init_from: str | None = None          # warm start: a run or model folder whose obs is a prefix of ours
    keep_normalizer: bool = False         # the warm start keeps the source's z-filter count (it barely moves)
    overlap: bool = False                 # collect batch k + 1 (parameters of iteration k) during update k
    take_weights: tuple[float, ...] | None = None   # per-take episode-start factors (None: ∝ frames)
    gail: GailConfig | None = None        # VGAIL: the reward of a discriminator (needs guides), not Eq. 2's


def config_to_json(cfg: PPOTrainConfig) -> dict:
    return dataclasses.asdict(cfg)


class Trainer:
    def __init__(self, cfg: PPOTrainConfig, progress: bool = True, callback=None):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.progress = progress
        self.callback = callback
        torch.manual_seed(cfg.seed)
        torch.use_deterministic_algorithms(True)
        if cfg.gail is not None and cfg.guides is None:
            raise ValueError("GAIL conditions its discriminator on the video: it needs guides")
        spec = WorkerSpec(cfg.dataset, tuple(cfg.takes), cfg.env, cfg.envs_per_worker, guides=cfg.guides,
                          take_weights=cfg.take_weights, transitions=cfg.gail is not None)
        self.pool = make_pool(spec, cfg.num_workers, cfg.seed, cfg.ray_address, cfg.inline)
        try:
            self._setup()
        except BaseException:
            self.pool.close()
            raise

    def _setup(self) -> None:
        """Networks, optimisers and z-filter; then the resume from the newest complete checkpoint, or the warm
        start."""
        cfg = self.cfg
        from egopose.humanoid.model import Humanoid
        from egopose.sim.features import StateLayout

        h = Humanoid.load()
        obs_dim = StateLayout(h.num_hinges).size * (2 if cfg.env.obs_reference else 1)
        if cfg.guides is not None:
            from egopose.rl.guides import guide_dim

            obs_dim += guide_dim(cfg.guides)
        from egopose.sim.env import RFC_DIM

        act_dim = h.num_hinges + (RFC_DIM if cfg.env.residual_force > 0 else 0)
        self.policy = GaussianPolicy(obs_dim, act_dim, action_var=cfg.ppo.action_std ** 2)
        self.value = ValueNet(obs_dim)
        self.opt_pi = torch.optim.Adam(self.policy.parameters(), lr=cfg.ppo.policy_lr)
        self.opt_v = torch.optim.Adam(self.value.parameters(), lr=cfg.ppo.value_lr)
        self.norm = RunningNorm(obs_dim)
        self.disc = None
        if cfg.gail is not None:
            self._setup_gail(obs_dim)
        self.rng = np.random.default_rng(cfg.seed)
        self.iteration = 0
        self.samples = 0
        self.log_rows: list[dict] = []   # the log, one row per iteration done (saved in every checkpoint)
        # overlap: the parameters of the next collection, the workers' RNG states at its start, and whether the
        # pool runs it already (not after a resume)
        self._next: Params | None = None
        self._next_rng: list[dict] | None = None
        self._started = False
        if recover_checkpoint(self.out) is not None:
            self.load()
        elif cfg.init_from is not None:
            from egopose.rl.estimation import warm_start

            warm_start(self, cfg.init_from)

    def _setup_gail(self, obs_dim: int) -> None:
        """The discriminator, its optimiser and the expert inputs: every training take's mocap state of frame
        t + 1 beside the guide of frame t + 1 (:func:`~egopose.rl.gail.expert_inputs`)."""
        from egopose.data.dataset import Dataset
        from egopose.rl.gail import Discriminator, expert_inputs
        from egopose.rl.guides import load_guides
        from egopose.sim.features import state_vector

        ds = Dataset(self.cfg.dataset)
        takes = [ds.take(n) for n in self.cfg.takes]
        guides = load_guides(self.cfg.guides, list(self.cfg.takes))
        self.expert_x = expert_inputs([state_vector(t.qpos, t.qvel) for t in takes], [g.obs for g in guides])
        self.disc = Discriminator(obs_dim, self.cfg.gail.hidden)
        self.disc.set_statistics(self.expert_x)
        self.opt_d = torch.optim.Adam(self.disc.parameters(), lr=self.cfg.gail.lr)

    # ---- checkpoints ------------------------------------------------------------------------------------
    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"pi": self.opt_pi, "v": self.opt_v, **({"d": self.opt_d} if self.disc is not None else {})}

    def _extra(self) -> dict[str, torch.nn.Module]:
        return {DISCRIMINATOR_FILE: self.disc} if self.disc is not None else {}

    def save(self) -> None:
        """The checkpoint of the iterations done; with a collection in flight (overlap), the workers' RNG states
        at its start and its parameters, so that a resume starts it again."""
        workers = self._next_rng if self._next is not None else self.pool.rng_states()
        save_checkpoint(self.out, self.policy, self.value, self._optimizers(), self.norm,
                        {"iteration": self.iteration, "samples": self.samples,
                         "learner_rng": self.rng.bit_generator.state, "worker_rng": workers,
                         "torch_rng": torch.get_rng_state().tolist(),
                         "policy_lr": self.opt_pi.param_groups[0]["lr"]},
                        config_to_json(self.cfg), log=render_log(self.log_rows), pending=self._next,
                        extra=self._extra())

    def load(self) -> None:
        """Resume from ``OUT/checkpoint``: weights, optimisers, z-filter, RNG states and the log up to its
        iteration (a checkpoint of an older version has no log: ``OUT/train_log.csv`` then, repaired and cut
        to the checkpoint's iteration)."""
        ck = self.out / CHECKPOINT_SUBDIR
        st = load_checkpoint(ck, self.policy, self.value, self._optimizers(), self.norm, self._extra())
        self.policy.log_std.fill_(math.log(self.cfg.ppo.action_std))  # the run's config sets σ, also on resume
        self.iteration, self.samples = st["iteration"], st["samples"]
        self.rng.bit_generator.state = st["learner_rng"]
        workers = st["worker_rng"]
        if len(workers) != self.cfg.num_workers:
            _warn(f"{ck / STATE_FILE} holds the RNG states of {len(workers)} workers, this run has "
                  f"{self.cfg.num_workers}: the resumed run will not repeat an uninterrupted one exactly")
        self.pool.set_rng_states(workers)
        with reading(ck / STATE_FILE, "wrong torch_rng"):
            torch.set_rng_state(torch.tensor(st["torch_rng"], dtype=torch.uint8))
        if self.cfg.ppo.desired_kl > 0 and "policy_lr" in st:  # the adapted rate goes on where it stopped
            for g in self.opt_pi.param_groups:
                g["lr"] = float(st["policy_lr"])
        text = read_log(ck)
        notes: list[str] = []
        rows = (parse_log(text, ck / LOG_FILE, repair=False) if text is not None
                else read_log_file(self.out / LOG_FILE, notes))
        for n in notes:
            _warn(n)
        self.log_rows = [r for r in rows if int(r["iteration"]) <= self.iteration]
        if self.iteration and (not self.log_rows or int(self.log_rows[-1]["iteration"]) != self.iteration):
            _warn(f"{self.out / LOG_FILE} has no row for the checkpoint's iteration {self.iteration}")
        pending = read_pending(ck, self.norm.clip)
        if self.cfg.overlap and pending is not None:
            self._next, self._next_rng, self._started = pending, workers, False
        elif self.cfg.overlap and self.iteration:
            _warn(f"{ck} was written by a run without overlap: this overlapped run collects its first batch with "
                  "the checkpoint's parameters, which an uninterrupted overlapped run would not")
        elif pending is not None:
            _warn(f"{ck} was written by an overlapped run: without overlap, its next batch is collected with the "
                  "checkpoint's parameters (not an exact continuation of that run)")

    # ---- training ----------------------------------------------------------------------------------------
    def params(self, deterministic: bool = False) -> Params:
        return params_from(self.policy.state_dict(), self.value.state_dict(), self.norm.mean, self.norm.var,
                           self.norm.clip, deterministic)

    def learner_batch(self, batches: list[dict]) -> dict[str, np.ndarray]:
        """The update's input: the workers' batches end to end, with each row's next observation
        (:func:`~egopose.rl.rollout.next_observations`)."""
        keys = ("obs", "act", "logp", "adv", "ret", "rew", "has_next")
        out = {k: np.concatenate([b[k] for b in batches]) for k in keys}
        out["obs_next"] = np.concatenate([next_observations(b) for b in batches])
        return out

    def norm_update(self, batch: dict) -> None:
        """The z-filter takes in the raw observations of one worker's batch (their moments)."""
        self.norm.merge(*batch["obs_moments"])

    def _collect(self, per_worker: int) -> list[dict]:
        """This iteration's batches: collected now with the current parameters, or (overlap) the collection
        started last iteration, and the next one started with the current parameters before returning."""
        cfg = self.cfg
        args = (per_worker, cfg.ppo.gamma, cfg.ppo.lam)
        if not cfg.overlap:
            return self.pool.collect(self.params(), *args)
        if self._next is None:  # the first iteration
            self._next, self._next_rng = self.params(), self.pool.rng_states()
        if not self._started:  # the first iteration, or the first after a resume
            self.pool.start_collect(self._next, *args)
        batches = self.pool.finish_collect()
        self._next, self._next_rng = self.params(), self.pool.rng_states()
        self.pool.start_collect(self._next, *args)
        self._started = True
        return batches

    def iterate(self) -> dict:
        cfg = self.cfg
        t0 = time.time()
        per_worker = -(-cfg.steps_per_iter // cfg.num_workers)
        batches = self._collect(per_worker)
        t1 = time.time()
        gail_stats = self._gail_rewards(batches) if self.disc is not None else {}
        batch = self.learner_batch(batches)
        stats = ppo_update(self.policy, self.value, self.opt_pi, self.opt_v, batch, cfg.ppo, self.rng)
        t2 = time.time()
        for b in batches:  # z-filter: the states seen this iteration, used from the next one on
            self.norm_update(b)
        n = sum(b["samples"] for b in batches)
        self.samples += n
        self.iteration += 1
        ep_len = [x for b in batches for x in b["ep_len"]]
        falls = sum(b["falls"] for b in batches)
        row = {"iteration": self.iteration, "samples": self.samples, "reward": float(batch["rew"].mean()),
               **{(k if k in MEASURES else f"r_{k}"): float(np.mean([b["terms"][k] for b in batches]))
                  for k in batches[0]["terms"]},
               "episode_len": float(np.mean(ep_len)) if ep_len else float("nan"),
               "falls_per_min": falls / (n / 30.0 / 60.0), "collect_s": t1 - t0, "update_s": t2 - t1,
               "samples_per_s": n / (t2 - t0), **stats, **gail_stats}
        return row

    def _gail_rewards(self, batches: list[dict]) -> dict:
        """VGAIL: update the discriminator on this iteration's transitions, then put its reward in place of the
        env's in every batch and recompute the advantages (the env's Eq. 2 terms stay in the log)."""
        from egopose.rl.gail import gail_reward, update_discriminator
        from egopose.rl.rollout import recompute_advantages

        g = self.cfg.gail
        stats = update_discriminator(self.disc, self.opt_d, self.expert_x,
                                     np.concatenate([b["gail_x"] for b in batches]), g, self.rng)
        rewards = []
        with torch.no_grad():
            for b in batches:
                r = gail_reward(self.disc(torch.as_tensor(b["gail_x"], dtype=torch.float32)), g.reward_clip)
                b["adv"], b["ret"] = recompute_advantages(b, r, self.cfg.ppo.gamma, self.cfg.ppo.lam)
                b["rew"] = r
                rewards.append(r)
        return {**stats, "gail_reward": float(np.concatenate(rewards).mean())}

    def train(self) -> list[dict]:
        try:
            return run_iterations(self, "ppo", {"reward": ("reward", ".3f"), "len": ("episode_len", ".0f"),
                                                "sps": ("samples_per_s", ".0f")})
        finally:
            self.pool.close()


def _warn(msg: str) -> None:
    print(f"egopose: warning: {msg}", file=sys.stderr)
