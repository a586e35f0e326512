"""The tracking task of issue 4: imitate the reference from state + next reference frame (no video),
and the controller that needs no learning (PD targets = next reference pose) to compare against."""

from __future__ import annotations

import numpy as np

from egopose.sim.env import EnvConfig, ImitationBatch

#: Tracking-policy environment: the policy sees z_t and the next reference z, and its action is a
#: correction added to the next reference pose (so that the no-learning controller is action 0).
TRACKING_ENV = EnvConfig(obs_reference=True, residual_action=True)


def single_subject_takes(dataset, part: str) -> list[str]:
    """All subjects' ``train`` (first 80 %) or ``test`` (last 20 %) takes."""
    return [n for s in dataset.subjects for n in dataset.split("single-subject", s)[part]]


def evaluate(humanoid, refs, policy_fn, cfg: EnvConfig = TRACKING_ENV, episodes_per_take: int = 4,
             seed: int = 123, errors: dict[int, list] | None = None) -> dict[str, float]:
    """Deterministic evaluation on fixed start frames spread over each take.

    ``policy_fn(obs (N, S)) -> actions (N, A)``. Returns mean reward per step, mean episode length
    (steps), E_pose (mean L2 over hinge angles + root roll/pitch is issue 5's metric; here: L2 of hinge
    angle error, radians) and falls per minute of simulated time. ``errors``: for each key d, the hinge error
    vectors (H,) of every step against reference frame f + d (f the frame the step is scored against; clipped to
    the take) are appended to its list — d = 0 gives E_pose's, d = ±1 how far ahead or behind the humanoid is.
    """
    env = ImitationBatch(humanoid, refs, 1, cfg, seed=seed)
    rewards, lengths, pose_err, falls, steps, force = [], [], [], 0, 0, []
    for k, ref in enumerate(refs):
        T = ref.num_frames
        horizon = min(cfg.horizon, T - 2)
        starts = np.linspace(0, max(T - horizon - 2, 0), episodes_per_take).round().astype(int)
        for s in starts:
            env.reset_env(0, take=k, start=int(s))
            obs = env.observe()
            for t in range(env.limit[0]):
                obs, r, term, trunc, info = env.step(policy_fn(obs))
                rewards.append(float(r[0]))
                if "force_bw" in info["terms"]:
                    force.append(float(info["terms"]["force_bw"][0]))
                f = min(int(s) + t + 1, T - 1)
                q = env.qpos[0, 7:] if not (term[0] or trunc[0]) else info["final_obs"][0, 5:5 + env.h.num_hinges]
                pose_err.append(float(np.linalg.norm(q - ref.qpos[f, 7:])))
                for d, out in (errors or {}).items():
                    out.append(q - ref.qpos[min(max(f + d, 0), T - 1), 7:])
                steps += 1
                if term[0] or trunc[0]:
                    lengths.append(t + 1)
                    falls += int(term[0])
                    break
    minutes = steps / 30.0 / 60.0
    return {"reward": float(np.mean(rewards)), "episode_len": float(np.mean(lengths)),
            "E_pose_hinges": float(np.mean(pose_err)), "falls_per_min": falls / minutes, "episodes": len(lengths),
            "steps": steps, "force_bw": float(np.mean(force)) if force else 0.0}


def combine_results(parts: list[dict[str, float]]) -> dict[str, float]:
    """One :func:`evaluate` result from results on disjoint sets of takes (e.g. one per person): per-step means
    weighted by steps, episode length by episodes, falls summed over the simulated minutes."""
    steps = sum(p["steps"] for p in parts)
    episodes = sum(p["episodes"] for p in parts)
    falls = sum(p["falls_per_min"] * p["steps"] / 1800.0 for p in parts)
    per_step = {k: sum(p[k] * p["steps"] for p in parts) / steps for k in ("reward", "E_pose_hinges")}
    # the residual force is averaged over the steps that logged one (RFC runs log it at every step)
    return {**per_step, "episode_len": sum(p["episode_len"] * p["episodes"] for p in parts) / episodes,
            "falls_per_min": falls / (steps / 1800.0), "episodes": episodes, "steps": steps,
            "force_bw": sum(p["force_bw"] * p["steps"] for p in parts) / steps}


def env_config_of(run_config: dict) -> EnvConfig:
    """The EnvConfig a training run's ``config.json`` records (fields it lacks keep their defaults)."""
    import dataclasses

    from egopose.sim.rewards import RewardWeights

    env = dict(run_config.get("env", {}))
    if "weights" in env:
        env["weights"] = RewardWeights(**env["weights"])
    known = {f.name for f in dataclasses.fields(EnvConfig)}
    return EnvConfig(**{k: v for k, v in env.items() if k in known})


def held_out_references(specs: list[tuple[str, str]], humanoid, mirrored: bool = False, every: int = 1,
                        part: str | None = None):
    """References of whole held-out people: ``specs`` = [(dataset folder, subject), ...]; mirrored takes
    are left out unless ``mirrored``; ``every``: only every N-th take of each person (a sample of a large pool,
    the others not loaded); ``part``: only the person's single-subject ``"train"`` or ``"test"`` takes (a
    validation set from a training person: its test part). Returns the ReferenceFeatures list (take names in
    ``.name``)."""
    from egopose.data.dataset import Dataset
    from egopose.sim.reference import load_references

    refs = []
    for folder, subject in specs:
        ds = Dataset(folder)
        if subject not in ds.subjects:
            raise KeyError(f"no subject {subject!r} in {folder}; subjects: {', '.join(ds.subjects)}")
        names = ([n for n in ds.take_names if ds.entry(n)["subject"] == subject] if mirrored
                 else ds.originals(subject))
        if part is not None:
            if part not in ("train", "test"):
                raise ValueError(f"part must be 'train' or 'test', not {part!r}")
            names = [n for n in names if n in set(ds.split("single-subject", subject)[part])]
        refs += load_references(ds, names[::every], humanoid)
    return refs
