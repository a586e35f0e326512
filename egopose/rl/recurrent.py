"""Recurrent PPO for the forecasting policy: collection that keeps the LSTM states, sequence minibatches, the update.

Collection (:class:`ForecastCollector`) is single-process batched torch: N forecasting episodes
(:class:`~egopose.sim.env.ImitationBatch`, ``obs_reference=False`` — the policy never sees the future reference)
are stepped together; at every step the policy's and the value's LSTM states *before* z_t are stored, so any
stored sequence can be replayed from its first step. Each episode's ψ context (f, D) is stored once; φ is
recomputed from it in the update (the context LSTM is trained by the policy gradient).

Sequences: every env's time line is cut at episode ends and every ``chunk`` steps into segments (truncated
BPTT, rsl_rl-style), each with its stored initial LSTM states, padded to ``chunk`` steps and masked.
Advantages: :func:`egopose.rl.ppo.gae` over each env's time line — a fall zeroes the bootstrap, a truncation
(horizon reached, or the iteration's end) bootstraps from V of the final observation (the value's LSTM advanced
by it, :meth:`~egopose.rl.forecast_nets.ForecastValue.peek`).
"""

from __future__ import annotations

import numpy as np
import torch

from egopose.rl.forecast_nets import ForecastPolicy, ForecastValue, Hidden, head_regression_loss, unroll_cell
from egopose.rl.normalizer import normalize
from egopose.rl.ppo import PPOConfig, adapt_learning_rate, gae, gaussian_kl

_F32 = torch.float32


def context_window(psi: np.ndarray, start: int, frames: int) -> np.ndarray:
    """ψ_{−f:0} of a forecast starting at frame ``start``: rows start − f + 1 … start of psi (T, D) -> (f, D); a
    start closer than f frames to the take's beginning repeats its first row in front."""
    lo = start - frames + 1
    win = psi[max(lo, 0):start + 1]
    if lo < 0:
        win = np.concatenate([np.repeat(psi[:1], -lo, axis=0), win])
    return win


class ForecastCollector:
    """Forecasting episodes of N envs with a recurrent policy. ``psi``: ψ (T_k, D) of each of the env's takes."""

    def __init__(self, env, psi: list[np.ndarray], context_frames: int, seed: int):
        if len(psi) != len(env.refs) or any(len(p) != r.num_frames for p, r in zip(psi, env.refs)):
            raise ValueError("one ψ array per take, with one row per frame")
        self.env, self.psi, self.f = env, psi, int(context_frames)
        self.rng = np.random.default_rng(seed + 7919)   # exploration noise (the env's own rng draws the starts)

    def get_rng_state(self) -> dict:
        return {"env": self.env.rng.bit_generator.state, "act": self.rng.bit_generator.state}

    def set_rng_state(self, s: dict) -> None:
        self.env.rng.bit_generator.state = s["env"]
        self.rng.bit_generator.state = s["act"]

    def context(self, i: int) -> np.ndarray:
        """ψ context (f, D) of env i's current episode."""
        return context_window(self.psi[self.env.take[i]], int(self.env.start[i]), self.f)

    @torch.no_grad()
    def collect(self, policy: ForecastPolicy, value: ForecastValue, obs_mean: np.ndarray, obs_std: np.ndarray,
                clip: float, num_steps: int, gamma: float, lam: float, chunk: int) -> dict:
        """Fresh episodes for ``num_steps`` samples (rounded up to whole env steps) -> the sequence batch
        (:func:`segments`) plus statistics: ``rew`` (T·N,), ``terms`` (mean of each reward term), ``ep_len`` and
        ``stayed_up`` (per episode that ended within the iteration), ``samples``."""
        env, n = self.env, self.env.n
        T = -(-num_steps // n)
        H = policy.num_hinges
        std = policy.log_std.exp()
        obs = env.reset()
        psi_eps = [self.context(i) for i in range(n)]
        ep_of = np.arange(n)
        ctx = torch.as_tensor(np.stack(psi_eps), dtype=_F32)
        phi_p, phi_v = policy.context(ctx), value.context(ctx)
        hp, hv = policy.initial_state(n), value.initial_state(n)
        k = np.zeros(n, dtype=int)                        # step of each env's episode
        keys = ("z", "x", "x_next", "q", "act", "mean", "logp", "val", "rew", "term", "end", "next_val", "tau",
                "ep", "hp", "cp", "hv", "cv")
        buf = {key: [] for key in keys}
        terms: dict[str, list] = {}
        ep_len, stayed_up = [], []
        for t in range(T):
            buf["z"].append(obs.copy())
            buf["x_next"].append(normalize(env.next_reference_state(), obs_mean, obs_std, clip).astype(np.float32))
            x = torch.as_tensor(normalize(obs, obs_mean, obs_std, clip), dtype=_F32)
            q = torch.as_tensor(policy.raw_inputs(obs), dtype=_F32)
            tau = torch.as_tensor(k / env.cfg.horizon, dtype=_F32)
            for key, v in (("hp", hp[0]), ("cp", hp[1]), ("hv", hv[0]), ("cv", hv[1])):
                buf[key].append(v.numpy().copy())
            mean, hp = policy.step(x, q, phi_p, hp)
            noise = torch.as_tensor(self.rng.standard_normal((n, policy.action_dim)), dtype=_F32)
            act = mean + std * noise
            logp = policy.log_prob_of_mean(mean, act)
            val, hv = value.step(x, tau, phi_v, hv)
            nobs, rew, term, trunc, info = env.step(act.numpy().astype(np.float64))
            end = term | trunc
            true_end = end.copy()
            if t == T - 1:
                end = np.ones(n, dtype=bool)             # the iteration cuts every running episode: bootstrap them
            next_val = np.zeros(n, dtype=np.float32)
            boot = np.flatnonzero(end & ~term)
            if boot.size:
                xf = torch.as_tensor(normalize(np.nan_to_num(info["final_obs"][boot]), obs_mean, obs_std, clip),
                                     dtype=_F32)
                tf = torch.as_tensor((k[boot] + 1) / env.cfg.horizon, dtype=_F32)
                bi = torch.as_tensor(boot)
                next_val[boot] = value.peek(xf, tf, phi_v[bi], (hv[0][bi], hv[1][bi])).numpy()
            for key, v in (("x", x), ("q", q), ("act", act), ("mean", mean), ("logp", logp), ("val", val),
                           ("tau", tau)):
                buf[key].append(v.numpy())
            for key, v in (("rew", rew), ("term", term), ("end", end), ("next_val", next_val), ("ep", ep_of.copy())):
                buf[key].append(v)
            for key, v in info["terms"].items():
                terms.setdefault(key, []).append(v)
            k += 1
            done = np.flatnonzero(true_end)
            for i in done:
                ep_len.append(int(info["done_len"][i]))
                stayed_up.append(not bool(term[i]))
                k[i] = 0
                psi_eps.append(self.context(int(i)))
                ep_of[i] = len(psi_eps) - 1
            if done.size and t < T - 1:
                ctx = torch.as_tensor(np.stack([psi_eps[ep_of[i]] for i in done]), dtype=_F32)
                di = torch.as_tensor(done)
                phi_p[di], phi_v[di] = policy.context(ctx), value.context(ctx)
                for h in (*hp, *hv):
                    h[di] = 0.0
            obs = nobs
        arr = {key: np.stack(v) for key, v in buf.items()}  # (T, N, ...)
        nv = arr["next_val"]
        nv[:-1] = np.where(arr["end"][:-1], nv[:-1], arr["val"][1:])  # the same episode's next value
        adv, ret = np.zeros((T, n)), np.zeros((T, n))
        for i in range(n):
            adv[:, i], ret[:, i] = gae(arr["rew"][:, i], arr["val"][:, i], nv[:, i], arr["term"][:, i],
                                       arr["end"][:, i], gamma, lam)
        arr["adv"], arr["ret"] = adv, ret
        batch = segments(arr, chunk)
        batch["psi"] = np.stack(psi_eps).astype(np.float32)
        batch.update(obs_raw=arr["z"].reshape(T * n, -1), rew=arr["rew"].reshape(-1), terms={key: float(np.mean(v)) for key, v in terms.items()},
                     ep_len=ep_len, stayed_up=stayed_up, samples=T * n, falls=int(arr["term"].sum()))
        return batch


#: per-step arrays a segment carries (padded to the chunk length); ``x_next``: the reference's next state, z-filtered
#: as x (the target of the head's regression, :func:`~egopose.rl.forecast_nets.head_regression_loss`)
SEQ_KEYS = ("x", "x_next", "q", "act", "mean", "logp", "adv", "ret", "tau")
#: LSTM states at a segment's first step
STATE_KEYS = ("hp", "cp", "hv", "cv")


def segments(arr: dict[str, np.ndarray], chunk: int) -> dict[str, np.ndarray]:
    """Cut time-major arrays (T, N, ...) into sequences: each env's line at episode ends (``end``) and every
    ``chunk`` steps. Returns per-step arrays (M, chunk, ...) zero-padded, ``mask`` (M, chunk) of real steps, the
    stored LSTM states at each sequence's start (M, 128) and its episode ``ep`` (M,)."""
    if not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    T, n = arr["end"].shape
    spans = []
    for i in range(n):
        a = 0
        for t in range(T):
            if arr["end"][t, i] or t + 1 - a == chunk or t == T - 1:
                spans.append((i, a, t + 1))
                a = t + 1
    M = len(spans)
    out = {key: np.zeros((M, chunk) + arr[key].shape[2:], dtype=np.float32) for key in SEQ_KEYS}
    out["mask"] = np.zeros((M, chunk), dtype=bool)
    for key in STATE_KEYS:
        out[key] = np.zeros((M,) + arr[key].shape[2:], dtype=np.float32)
    out["ep"] = np.zeros(M, dtype=int)
    for m, (i, a, b) in enumerate(spans):
        for key in SEQ_KEYS:
            out[key][m, :b - a] = arr[key][a:b, i]
        out["mask"][m, :b - a] = True
        for key in STATE_KEYS:
            out[key][m] = arr[key][a, i]
        out["ep"][m] = arr["ep"][a, i]
    return out


def unroll_policy(policy: ForecastPolicy, x: torch.Tensor, q: torch.Tensor, psi: torch.Tensor, hc: Hidden,
                  with_head: bool = False):
    """Action means of sequences from their stored LSTM states: :meth:`ForecastPolicy.step` at every step, with ν's
    cell run as one fused LSTM over the sequence (:func:`unroll_cell`) and the rest batched over all steps.
    x (B, L, S), q (B, L, H or 2H: the policy's ``raw_inputs``), psi (B, f, D), hc: (B, 128) twice -> (B, L, A);
    ``with_head``: (means, the head's Δ (B, L, S))"""
    B, L, S = x.shape
    phi = policy.context(psi)
    h = unroll_cell(policy.cell, x, hc)
    delta = policy.head(torch.cat([h, phi[:, None].expand(-1, L, -1)], dim=-1))
    mean = policy.mean_of_head(x.reshape(B * L, S), q.reshape(B * L, -1), delta.reshape(B * L, S))
    return (mean.reshape(B, L, -1), delta) if with_head else mean.reshape(B, L, -1)


def unroll_value(value: ForecastValue, x: torch.Tensor, tau: torch.Tensor, psi: torch.Tensor, hc: Hidden
                 ) -> torch.Tensor:
    """Values of sequences from their stored LSTM states (:meth:`ForecastValue.step` at every step, fused as
    :func:`unroll_policy`). x (B, L, S), tau (B, L) -> (B, L)"""
    L = x.shape[1]
    phi = value.context(psi)
    h = unroll_cell(value.cell, x, hc)
    return value.net(torch.cat([h, phi[:, None].expand(-1, L, -1), x, tau[..., None]], dim=-1)).squeeze(-1)


def _tensors(batch: dict) -> dict[str, torch.Tensor]:
    t = {key: torch.as_tensor(batch[key], dtype=_F32) for key in (*SEQ_KEYS, *STATE_KEYS, "psi")}
    t["mask"] = torch.as_tensor(batch["mask"])
    t["ep"] = torch.as_tensor(batch["ep"])
    return t


@torch.no_grad()
def recompute_log_probs(policy: ForecastPolicy, batch: dict) -> np.ndarray:
    """log π(a_t) of every stored step under ``policy``, replayed sequence by sequence. -> (M, chunk), 0 at padding"""
    t = _tensors(batch)
    mean = unroll_policy(policy, t["x"], t["q"], t["psi"][t["ep"]], (t["hp"], t["cp"]))
    return (policy.log_prob_of_mean(mean, t["act"]) * t["mask"]).numpy()


def recurrent_ppo_update(policy: ForecastPolicy, value: ForecastValue, opt_pi: torch.optim.Optimizer,
                         opt_v: torch.optim.Optimizer, batch: dict, cfg: PPOConfig, rng: np.random.Generator,
                         head_loss: float = 0.0) -> dict[str, float]:
    """Clipped-surrogate epochs over sequence minibatches of ``cfg.minibatch`` samples (⌈minibatch / chunk⌉
    sequences); advantages standardised over the real steps; the KL to the collecting policy
    (:func:`~egopose.rl.ppo.gaussian_kl` on the stored means) adapts the policy's rate when ``cfg.desired_kl``:

    * ``kl_adapt="minibatch"`` (rsl_rl's rule): before every minibatch, from the KL of the policy so far. That KL
      starts at 0 in every update and lags the rate, so the rate climbs ×1.5 per minibatch until the accumulated
      KL passes twice the target and then falls back to the floor (measured: docs/forecasting.md).
    * ``kl_adapt="iteration"``: one rate for the whole update; the policy's steps stop (the value's go on) at the
      first minibatch whose KL exceeds twice the target; afterwards the rate adapts once from ``kl_final``.

    ``head_loss`` > 0 (not in the paper) adds that multiple of the head's regression on the visited states to every
    policy step's loss, :func:`~egopose.rl.forecast_nets.head_regression_loss` of Δ_t against the reference's next
    state (a DAgger-like supervision of the forecast half: the rollouts' own states, undecayed, where Eq. 7's β
    fades the reward's signal towards the horizon).

    Returns means over the minibatches (``head_mse``: that regression's mean error, logged also when 0) and:
    ``kl_final`` (the KL of the updated policy on the whole batch),
    ``policy_lr`` (the mean rate of the policy steps taken), ``policy_lr_max``, ``policy_steps`` (how many),
    ``policy_lr_next`` (the rate the next update starts with), and ``ratio0``: max |ratio − 1| on the first
    minibatch (0 up to rounding: the replay is the collection)."""
    t = _tensors(batch)
    mask = t["mask"]
    M, L = mask.shape
    adv = t["adv"]
    real = adv[mask]
    adv = (adv - real.mean()) / (real.std() + 1e-8)
    per = max(1, -(-cfg.minibatch // L))
    per_minibatch = cfg.desired_kl > 0 and cfg.kl_adapt == "minibatch"
    per_iteration = cfg.desired_kl > 0 and cfg.kl_adapt == "iteration"
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "clip_frac": 0.0, "approx_kl": 0.0, "kl": 0.0, "head_mse": 0.0}
    count, ratio0, pi_active, rates = 0, float("nan"), True, []
    for _ in range(cfg.epochs):
        perm = rng.permutation(M)
        for s in range(0, M, per):
            idx = torch.as_tensor(perm[s:s + per])
            m = mask[idx]
            psi = t["psi"][t["ep"][idx]]
            if pi_active:
                mean, delta = unroll_policy(policy, t["x"][idx], t["q"][idx], psi, (t["hp"][idx], t["cp"][idx]),
                                            with_head=True)
                with torch.no_grad():
                    kl = float(gaussian_kl(t["mean"][idx][m], mean[m], policy.log_std))
                if per_minibatch:
                    lr = adapt_learning_rate(opt_pi.param_groups[0]["lr"], kl, cfg.desired_kl, cfg.lr_min,
                                             cfg.lr_max)
                    for g in opt_pi.param_groups:
                        g["lr"] = lr
                if per_iteration and kl > 2.0 * cfg.desired_kl:
                    pi_active = False
            if pi_active:
                ratio = torch.exp(policy.log_prob_of_mean(mean, t["act"][idx])[m] - t["logp"][idx][m])
                if count == 0:
                    ratio0 = float((ratio.detach() - 1).abs().max())
                a = adv[idx][m]
                loss_pi = -torch.min(ratio * a, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * a).mean()
                mse = head_regression_loss(delta, t["x"][idx], t["x_next"][idx], m)
                opt_pi.zero_grad()
                (loss_pi + head_loss * mse if head_loss > 0 else loss_pi).backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
                opt_pi.step()
                rates.append(float(opt_pi.param_groups[0]["lr"]))
                with torch.no_grad():
                    stats["policy_loss"] += float(loss_pi)
                    stats["clip_frac"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
                    stats["approx_kl"] += float((ratio - 1 - torch.log(ratio)).mean())
                    stats["kl"] += kl
                    stats["head_mse"] += float(mse)
                count += 1
            v = unroll_value(value, t["x"][idx], t["tau"][idx], psi, (t["hv"][idx], t["cv"][idx]))
            loss_v = (v[m] - t["ret"][idx][m]).pow(2).mean()
            opt_v.zero_grad()
            loss_v.backward()
            torch.nn.utils.clip_grad_norm_(value.parameters(), cfg.max_grad_norm)
            opt_v.step()
            stats["value_loss"] += float(loss_v.detach())
    n_v = cfg.epochs * -(-M // per)
    with torch.no_grad():
        mean = unroll_policy(policy, t["x"], t["q"], t["psi"][t["ep"]], (t["hp"], t["cp"]))
        kl_final = float(gaussian_kl(t["mean"][mask], mean[mask], policy.log_std))
    if per_iteration:
        lr = adapt_learning_rate(opt_pi.param_groups[0]["lr"], kl_final, cfg.desired_kl, cfg.lr_min, cfg.lr_max)
        for g in opt_pi.param_groups:
            g["lr"] = lr
    out = {k: v / max(count, 1) for k, v in stats.items() if k != "value_loss"}
    return {**out, "value_loss": stats["value_loss"] / max(n_v, 1), "ratio0": ratio0, "kl_final": kl_final,
            "policy_lr": float(np.mean(rates)) if rates else float("nan"),
            "policy_lr_max": max(rates) if rates else float("nan"), "policy_steps": len(rates),
            "policy_lr_next": float(opt_pi.param_groups[0]["lr"])}
