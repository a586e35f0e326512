"""Online z-filter for states (running mean and variance, mergeable across workers), and the one
normalisation every policy input goes through (:func:`normalize`)."""

from __future__ import annotations

import numpy as np

#: added to the variance before its square root (no division by zero for a constant input)
VAR_EPS = 1e-8
#: normalised observations are clipped to ±this
DEFAULT_CLIP = 5.0


def std_from_var(var: np.ndarray) -> np.ndarray:
    """The z-filter's standard deviation: sqrt(var + :data:`VAR_EPS`). Shape: like ``var``."""
    return np.sqrt(var + VAR_EPS)


def moments(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean (S,), variance (S,) and count of the vectors x (N, S) (float64): what :meth:`RunningNorm.merge`
    takes, so that a rollout worker can send these instead of its raw observations."""
    x = np.asarray(x, dtype=float)
    x = x.reshape(-1, x.shape[-1])
    return x.mean(axis=0), x.var(axis=0), len(x)


def normalize(x: np.ndarray, mean: np.ndarray, std: np.ndarray, clip: float) -> np.ndarray:
    """(x − mean) / std, clipped to ±clip. x: (N, S) (or (S,)); mean, std: (S,)."""
    return np.clip((x - mean) / std, -clip, clip)


class RunningNorm:
    """Running mean/variance of vectors (Chan et al. parallel update). ``normalize`` clips to ±clip."""

    def __init__(self, dim: int, clip: float = DEFAULT_CLIP):
        self.mean = np.zeros(dim)
        self.var = np.ones(dim)
        self.count = 1e-4
        self.clip = clip

    def update(self, x: np.ndarray) -> None:
        self.merge(*moments(np.asarray(x, dtype=float).reshape(-1, self.mean.size)))

    def merge(self, mean: np.ndarray, var: np.ndarray, count: float) -> None:
        if count <= 0:
            return
        total = self.count + count
        delta = mean - self.mean
        self.mean = self.mean + delta * count / total
        m2 = self.var * self.count + var * count + delta ** 2 * self.count * count / total
        self.var = m2 / total
        self.count = total

    @property
    def std(self) -> np.ndarray:
        return std_from_var(self.var)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return normalize(x, self.mean, self.std, self.clip)

    def state(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": np.array([self.count])}

    def load(self, s: dict[str, np.ndarray]) -> None:
        self.mean = np.array(s["mean"], dtype=float)
        self.var = np.array(s["var"], dtype=float)
        self.count = float(np.asarray(s["count"]).ravel()[0])
