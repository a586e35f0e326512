"""How far one small Adam step moves a forecasting policy's action means, by parameter group (a conditioning probe).

One collection (``--steps`` samples, 16 envs, the model's training takes and encoder) with the policy of MODEL (a
model folder such as ``egopose/pretrained/forecaster``, or a run folder), then for each parameter group — the target
head Δ, the state LSTM ν, the context LSTM φ, the correction MLP T, and all of them — one step of a *fresh* Adam
(lr ``--lr``, so each parameter moves by about lr · sign(g)) on the clipped surrogate of the first minibatch, and
the KL (Σ_dims Δμ² / 2σ², :func:`egopose.rl.ppo.gaussian_kl`) between the means before and after, on that minibatch
and on the whole batch. Also the Jacobian of the action mean w.r.t. the target head's output (``jac_head``: the
units the head's parameters move) and w.r.t. the raw target state ẑ (``jac_zhat``), as Frobenius norms (mean over
256 sampled steps), and the largest |input| the tracker-shaped MLP's reference half sees in its own z-filter's
units.

    .venv/bin/python scripts/forecaster_kl_probe.py MODEL [--fresh] [--lr 1e-6] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import numpy as np
import torch


def build(model: Path | None, fresh: bool, init_from: str | None, steps: int):
    from egopose.rl.checkpoint import checkpoint_dir, read_config, read_normalizer, read_state_dicts
    from egopose.rl.forecast_trainer import ForecastTrainConfig, config_from_json
    from egopose.pretrained import pretrained_dir
    import dataclasses

    src = model if model is not None else pretrained_dir("forecaster")
    mj = json.loads((src / "model.json").read_text()) if (src / "model.json").exists() else {}
    pol_dir = src / "policy" if (src / "policy").is_dir() else src
    cfg = config_from_json(read_config(checkpoint_dir(pol_dir)))
    enc = mj.get("encoder", cfg.encoder)
    if enc and not Path(enc).is_absolute():
        enc = str(Path(__file__).resolve().parents[1] / enc)
    cfg = dataclasses.replace(cfg, out="/tmp/forecaster_kl_probe_unused", encoder=enc, steps_per_iter=steps,
                              init_from=init_from if fresh else None)
    from egopose.rl.forecast_trainer import ForecastTrainer

    tr = ForecastTrainer(cfg, progress=False)
    if not fresh:
        pol, _ = read_state_dicts(checkpoint_dir(pol_dir))
        tr.policy.load_state_dict(pol)
        nm = read_normalizer(checkpoint_dir(pol_dir))
        tr.norm.mean, tr.norm.var = nm["mean"].astype(np.float64), nm["var"].astype(np.float64)
    return tr


def groups(policy) -> dict[str, list[torch.nn.Parameter]]:
    g = {"target head Δ": list(policy.head.parameters()), "state LSTM ν": list(policy.cell.parameters()),
         "context LSTM φ": list(policy.ctx.parameters()), "correction MLP T": list(policy.tracker.parameters())}
    g["all"] = list(policy.parameters())
    return g


def probe(tr, lr: float, seed: int = 0, tracker: str | None = None) -> dict:
    from egopose.rl.ppo import gaussian_kl
    from egopose.rl.recurrent import _tensors, unroll_policy

    torch.manual_seed(seed)
    batch = tr.collect()
    t = _tensors(batch)
    mask = t["mask"]
    M, L = mask.shape
    adv = t["adv"]
    real = adv[mask]
    adv = (adv - real.mean()) / (real.std() + 1e-8)
    per = max(1, -(-tr.cfg.ppo.minibatch // L))
    idx = torch.as_tensor(np.random.default_rng(seed).permutation(M)[:per])

    def means(policy, ix):
        return unroll_policy(policy, t["x"][ix], t["q"][ix], t["psi"][t["ep"][ix]], (t["hp"][ix], t["cp"][ix]))

    all_ix = torch.arange(M)
    with torch.no_grad():
        base_all = means(tr.policy, all_ix)
    out = {"samples": int(batch["samples"]), "sequences": M, "minibatch_sequences": per, "lr": lr,
           "episode_len": float(np.mean(batch["ep_len"])) if batch["ep_len"] else float("nan"), "groups": {}}
    for name in groups(tr.policy):
        pol = copy.deepcopy(tr.policy)
        params = groups(pol)[name]
        opt = torch.optim.Adam(params, lr=lr)
        m = mask[idx]
        mean = means(pol, idx)
        ratio = torch.exp(pol.log_prob_of_mean(mean, t["act"][idx])[m] - t["logp"][idx][m])
        a = adv[idx][m]
        c = tr.cfg.ppo.clip
        loss = -torch.min(ratio * a, torch.clamp(ratio, 1 - c, 1 + c) * a).mean()
        opt.zero_grad()
        loss.backward()
        gnorm = float(torch.sqrt(sum((p.grad.pow(2).sum() for p in params if p.grad is not None))))
        torch.nn.utils.clip_grad_norm_(pol.parameters(), tr.cfg.ppo.max_grad_norm)
        opt.step()
        with torch.no_grad():
            new_all = means(pol, all_ix)
            kl_mb = float(gaussian_kl(base_all[idx][m], new_all[idx][m], pol.log_std))
            kl_all = float(gaussian_kl(base_all[mask], new_all[mask], pol.log_std))
            dmu = float((new_all[mask] - base_all[mask]).abs().max())
        out["groups"][name] = {"params": int(sum(p.numel() for p in params)), "grad_norm": gnorm,
                               "kl_minibatch": kl_mb, "kl_batch": kl_all, "max_abs_dmu": dmu}
    out.update(jacobians(tr, t))
    if tracker:
        out.update(tracker_inputs(tr, batch["obs_raw"], tracker))
    return out


def jacobians(tr, t) -> dict:
    """∂μ/∂(head output) and ∂μ/∂ẑ (raw units) at 256 stored steps (their stored ν state, one step)."""
    pol = tr.policy
    mask = t["mask"]
    ms, ss = np.nonzero(mask.numpy())
    pick = np.random.default_rng(1).choice(len(ms), size=min(256, len(ms)), replace=False)
    x = t["x"][ms[pick], ss[pick]]
    q = t["q"][ms[pick], ss[pick]]
    jh, jz, jx = [], [], []
    std = torch.as_tensor(tr.norm.std, dtype=torch.float32)
    for i in range(len(pick)):
        xi, qi = x[i:i + 1], q[i:i + 1]
        d0 = torch.zeros(1, pol.state_dim)
        J = torch.autograd.functional.jacobian(lambda d: pol.mean_of_head(xi, qi, d), d0)[0, :, 0, :]  # (H, S)
        jh.append(float(J.norm()))
        jz.append(float(pol.head_output_per_raw(J, std).norm()))
        Jx = torch.autograd.functional.jacobian(lambda xx: pol.mean_of_head(xx, qi, d0), xi)[0, :, 0, :]
        jx.append(float(Jx.norm()))
    res = {"jac_head_fro": float(np.mean(jh)), "jac_zhat_raw_fro": float(np.mean(jz)),
           "jac_x_fro": float(np.mean(jx))}
    return res


def tracker_inputs(tr, batch_raw: np.ndarray, tracker: str) -> dict:
    """The states z_t of the batch in the tracker's reference-half z-filter units (what T reads at Δ = 0, before
    any clip), and the ratio s/s_ref the old fold multiplied T's first-layer columns by."""
    from egopose.rl.checkpoint import read_normalizer
    from egopose.rl.normalizer import std_from_var

    nm = read_normalizer(tracker)
    S = tr.layout.size
    m_ref, s_ref = nm["mean"][S:], std_from_var(nm["var"])[S:]
    u = (batch_raw - m_ref) / s_ref
    ratio = tr.norm.std / s_ref
    return {"max_abs_tracker_ref_input": float(np.abs(u).max()),
            "share_ref_inputs_beyond_5": float((np.abs(u) > 5).mean()),
            "rows_s_ref_below_0.05": int((s_ref < 0.05).sum()),
            "fold_ratio_s_over_s_ref_max": float(ratio.max()), "fold_ratio_median": float(np.median(ratio))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", nargs="?", type=Path)
    ap.add_argument("--fresh", action="store_true", help="the untrained policy of the model's config (iteration 0)")
    ap.add_argument("--init-from", help="with --fresh: warm-start it from this tracker")
    ap.add_argument("--lr", type=float, default=1e-6)
    ap.add_argument("--tracker", default="checkpoints/tracker-paper-scale/paper",
                    help="the warm start's tracker (for its z-filter); '' to skip")
    ap.add_argument("--steps", type=int, default=4096)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(1)
    tr = build(a.model, a.fresh, a.init_from, a.steps)
    res = probe(tr, a.lr, tracker=a.tracker)
    text = json.dumps(res, indent=2, ensure_ascii=False)
    print(text)
    if a.out:
        a.out.write_text(text + "\n")
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
