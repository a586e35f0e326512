"""Replay one PPO update of a forecasting run from its checkpoint (its real Adam moments) with the per-minibatch
rate rule, printing per minibatch the rate, the KL to the collecting policy before the step, the KL of that step
alone, the largest parameter step / rate per module and the clip fraction (docs/forecasting.md, "Why the policy rate
sat at the floor"). Works on a copy in /tmp/fkl/run; the run folder is not touched.

    .venv/bin/python scripts/forecaster_replay_update.py RUN/policy
"""
import dataclasses, json, shutil, sys
from pathlib import Path
import numpy as np, torch
from egopose.rl.checkpoint import read_config
from egopose.rl.forecast_trainer import ForecastTrainer, config_from_json
from egopose.rl.ppo import gaussian_kl, adapt_learning_rate
from egopose.rl.recurrent import _tensors, unroll_policy
torch.set_num_threads(1)
src = sys.argv[1]
shutil.rmtree("/tmp/fkl/run", ignore_errors=True)
shutil.copytree(src, "/tmp/fkl/run")
cfg = config_from_json(read_config("/tmp/fkl/run/checkpoint"))
cfg = dataclasses.replace(cfg, out="/tmp/fkl/run", encoder=str(Path(__file__).resolve().parents[1] / "egopose/pretrained/forecast_encoder"))
tr = ForecastTrainer(cfg, progress=False)
print("iteration", tr.iteration, "lr", tr.opt_pi.param_groups[0]["lr"])
batch = tr.collect()
t = _tensors(batch); mask = t["mask"]; M, L = mask.shape
adv = t["adv"]; real = adv[mask]; adv = (adv - real.mean()) / (real.std() + 1e-8)
per = max(1, -(-cfg.ppo.minibatch // L)); pol = tr.policy; opt = tr.opt_pi
names = {id(p): n for n, p in pol.named_parameters()}
def means(ix):
    return unroll_policy(pol, t["x"][ix], t["q"][ix], t["psi"][t["ep"][ix]], (t["hp"][ix], t["cp"][ix]))
rows = []
allix = torch.arange(M)
for ep in range(cfg.ppo.epochs):
    perm = tr.rng.permutation(M)
    for s in range(0, M, per):
        idx = torch.as_tensor(perm[s:s + per]); m = mask[idx]
        mean = means(idx)
        with torch.no_grad():
            kl = float(gaussian_kl(t["mean"][idx][m], mean[m], pol.log_std))
        lr = adapt_learning_rate(opt.param_groups[0]["lr"], kl, cfg.ppo.desired_kl, cfg.ppo.lr_min, cfg.ppo.lr_max)
        for g in opt.param_groups: g["lr"] = lr
        ratio = torch.exp(pol.log_prob_of_mean(mean, t["act"][idx])[m] - t["logp"][idx][m])
        a = adv[idx][m]
        loss = -torch.min(ratio * a, torch.clamp(ratio, 0.8, 1.2) * a).mean()
        opt.zero_grad(); loss.backward()
        gn = float(torch.nn.utils.clip_grad_norm_(pol.parameters(), cfg.ppo.max_grad_norm))
        before = {n: p.detach().clone() for n, p in pol.named_parameters()}
        with torch.no_grad(): mb0 = means(idx)
        opt.step()
        with torch.no_grad():
            mb1 = means(idx)
            kl_step = float(gaussian_kl(mb0[m], mb1[m], pol.log_std))
        grp = {}
        for n, p in pol.named_parameters():
            d = (p.detach() - before[n]).abs()
            k = n.split(".")[0]
            grp[k] = max(grp.get(k, 0.0), float(d.max()) / lr)
        rows.append(dict(epoch=ep, kl_before=kl, lr=lr, kl_this_step=kl_step, grad_norm=gn,
                         max_step_over_lr=grp, clipfrac=float(((ratio - 1).abs() > 0.2).float().mean())))
        print(json.dumps(rows[-1]))
with torch.no_grad():
    fin = means(allix)
    print("final KL to collecting policy, whole batch:", float(gaussian_kl(t["mean"][mask], fin[mask], pol.log_std)))
