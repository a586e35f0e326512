"""egopose: ego-pose estimation and forecasting as real-time PD control (Yuan & Kitani, ICCV 2019).

Data flows one way (see README's module map)::

    mocap/ -> humanoid/ -> data/ -> (video/, features/, sim/, rl/, infer/, eval/) -> viz/
"""

import os as _os

# Headless rendering through Mesa unless the user chose a backend; MuJoCo reads this at import time.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

#: Gymnasium ids and their entry points (strings: MuJoCo and torch load at ``gymnasium.make``, not here).
GYM_ENVS = {
    "egopose/Imitation-v0": "egopose.sim.gym_env:ImitationEnv",
    "egopose/Estimation-v0": "egopose.models.estimation_env:EstimationEnv",
}


def _register_gym_envs() -> None:
    from gymnasium.envs.registration import register, registry

    for env_id, entry_point in GYM_ENVS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)


_register_gym_envs()
