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
             seed: int = 123) -> dict[str, float]:
    """Deterministic evaluation on fixed start frames spread over each take.

    ``policy_fn(obs (N, S)) -> actions (N, A)``. Returns mean reward per step, mean episode length
    (steps), E_pose (mean L2 over hinge angles + root roll/pitch is issue 5's metric; here: L2 of hinge
    angle error, radians) and falls per minute of simulated time.
    """
    env = ImitationBatch(humanoid, refs, 1, cfg, seed=seed)
    rewards, lengths, pose_err, falls, steps = [], [], [], 0, 0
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
                f = min(int(s) + t + 1, T - 1)
                pose_err.append(float(np.linalg.norm(env.qpos[0, 7:] - ref.qpos[f, 7:]) if not (term[0] or trunc[0])
                                      else np.linalg.norm(info["final_obs"][0, 5:5 + env.h.num_hinges]
                                                          - ref.qpos[f, 7:])))
                steps += 1
                if term[0] or trunc[0]:
                    lengths.append(t + 1)
                    falls += int(term[0])
                    break
    minutes = steps / 30.0 / 60.0
    return {"reward": float(np.mean(rewards)), "episode_len": float(np.mean(lengths)),
            "E_pose_hinges": float(np.mean(pose_err)), "falls_per_min": falls / minutes, "episodes": len(lengths),
            "steps": steps}
