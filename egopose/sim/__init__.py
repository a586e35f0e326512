"""Physics: the humanoid under PD control imitating a reference (paper Sec. 3, Eq. 1-7).

Importing :mod:`egopose.sim.gym_env` registers the Gymnasium id ``egopose/Imitation-v0``.
"""
