"""Physics: the humanoid under PD control imitating a reference (paper Sec. 3, Eq. 1-7).

``import egopose`` registers the Gymnasium ids ``egopose/Imitation-v0`` and ``egopose/Estimation-v0``
(:mod:`egopose.sim.gym_env`, :mod:`egopose.models.estimation_env`).
"""
