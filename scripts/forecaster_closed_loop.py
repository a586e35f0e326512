"""What keeps a forecast up: a forecasting model run closed loop on its own training windows, with its forecast head
or with parts of it replaced by the truth (docs/forecasting.md, "From the velocity-target tracker").

    .venv/bin/python scripts/forecaster_closed_loop.py checkpoints/forecaster-velocity/vtpp \\
        own:0 own:1 zero:0 oracle:0 mix-hp:0 mix-hv:0 mix-root+rootv:0 mix-hp+hv:0 [--policy DIR]

Each MODE is HEAD:P, P the share of episodes that start in the model's cached estimator start states
(``start_states.npz``; 0: the ground truth). HEAD: ``own`` (the policy as trained), ``zero`` (Δ = 0: hold the current
state), ``oracle`` (Δ = the true next state − x_t: the policy is then its tracker on the true future), ``mix-A+B``
(the head's Δ with the rows A, B, … from the truth; hp hinge angles, hv hinge velocities, root height and tilt,
rootv root velocities). 32 envs for 600 policy steps, deterministic, the same episodes for every mode (env seed 1);
episodes of up to 90 frames. ``--policy``: score another policy folder on the model's windows (e.g. a run's checkpoint).
Prints the mean frames before a fall and the share of episodes that reach 90.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", type=Path, help="forecasting model folder (model.json, encoder, start_states.npz)")
    ap.add_argument("modes", nargs="+", metavar="HEAD:P")
    ap.add_argument("--policy", type=Path, help="policy folder to score instead of the model's own")
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=600)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from egopose.data.dataset import Dataset
    from egopose.humanoid.model import Humanoid
    from egopose.models.forecaster import load_forecaster
    from egopose.rl.forecast_trainer import CONTEXT, FORECAST_ENV, load_training_psi
    from egopose.rl.normalizer import normalize
    from egopose.rl.recurrent import context_window
    from egopose.sim.env import ImitationBatch, StartStates
    from egopose.sim.features import StateLayout
    from egopose.sim.reference import load_references

    meta = json.loads((args.model / "model.json").read_text())
    ds, takes = Dataset(meta["dataset"]), meta["training_takes"]
    h = Humanoid.load()
    refs = load_references(ds, takes, h)
    npz = np.load(args.model / "start_states.npz")
    starts = [StartStates(npz[f"qpos{k}"], npz[f"qvel{k}"]) for k in range(len(takes))]
    fc = load_forecaster(args.policy or args.model)
    pol, lay, N = fc.policy, StateLayout(h.num_hinges), args.envs
    rows = {"hp": lay.hinge_pos, "hv": lay.hinge_vel, "root": slice(0, lay.hinge_pos.start),
            "rootv": slice(lay.hinge_pos.stop, lay.hinge_vel.start)}
    psi = load_training_psi(ds, takes, args.model / "encoder")
    for mode in args.modes:
        head, p = mode.split(":")
        env = ImitationBatch(h, refs, N, dataclasses.replace(FORECAST_ENV, init_from_start=float(p)), seed=1,
                             start_states=starts)

        def context(idx):
            return torch.as_tensor(np.stack([context_window(psi[env.take[i]], int(env.start[i]), CONTEXT)
                                             for i in idx]))

        def true_delta(x):
            nxt = env.frame() + 1
            z = np.stack([refs[env.take[i]].state[min(nxt[i], refs[env.take[i]].num_frames - 1)] for i in range(N)])
            return torch.as_tensor(normalize(z, fc.obs_mean, fc.obs_std, fc.clip), dtype=torch.float32) - x

        obs, lens = env.reset(), []
        with torch.no_grad():
            phi, hc = pol.context(context(range(N))), pol.initial_state(N)
            for _ in range(args.steps):
                x = torch.as_tensor(normalize(obs, fc.obs_mean, fc.obs_std, fc.clip), dtype=torch.float32)
                raw = torch.as_tensor(pol.raw_inputs(obs), dtype=torch.float32)
                hc = pol.cell(x, hc)
                delta = pol.head(torch.cat([hc[0], phi], dim=-1))
                if head == "zero":
                    delta = torch.zeros_like(x)
                elif head == "oracle":
                    delta = true_delta(x)
                elif head.startswith("mix-"):
                    truth = true_delta(x)
                    for name in head[4:].split("+"):
                        delta[:, rows[name]] = truth[:, rows[name]]
                elif head != "own":
                    raise SystemExit(f"unknown head {head!r} in {mode!r}")
                obs, _, term, trunc, info = env.step(pol.mean_of_head(x, raw, delta).numpy().astype(np.float64))
                done = np.flatnonzero(term | trunc)
                lens += [int(info["done_len"][i]) for i in done]
                if done.size:
                    di = torch.as_tensor(done)
                    phi[di] = pol.context(context(done))
                    for z in hc:
                        z[di] = 0.0
        lens = np.array(lens)
        print(f"{mode}: {lens.size} episodes, mean frames before a fall {lens.mean():.1f}, "
              f"reach 90: {np.mean(lens >= 90):.2f}", flush=True)


if __name__ == "__main__":
    main()
