"""Euler angles that stay continuous through gimbal lock, and whole-turn centering (used by retargeting)."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.geometry import center_turns, continuous_euler, euler_branches, euler_to_quat, quat_to_euler


def _same_rotation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(np.abs(np.sum(a * b, axis=-1)) - 1).max())


def _path_through_gimbal_lock(order: str, T: int = 2000):
    """A smooth rotation path whose middle angle swings to ±1.7 rad, past ±π/2: angles (T, 3), quats (T, 4)."""
    t = np.linspace(0, 20, T)
    e = np.stack([0.5 * np.sin(t), 1.7 * np.sin(0.7 * t), 0.8 * np.cos(t)], axis=1)
    return e, euler_to_quat(e, order)


@pytest.mark.parametrize("order", ["ZYX", "XYZ", "YXZ", "ZXY"])
def test_both_branches_are_the_same_rotation(order):
    q = euler_to_quat(np.random.default_rng(0).uniform(-3, 3, (50, 3)), order)
    e, alt = euler_branches(q, order)
    assert _same_rotation(euler_to_quat(e, order), q) < 1e-12
    assert _same_rotation(euler_to_quat(alt, order), q) < 1e-12
    assert np.abs(e[:, 1]).max() <= np.pi / 2 + 1e-12  # the principal branch's middle angle


@pytest.mark.parametrize("order", ["ZYX", "XYZ"])
def test_continuous_euler_follows_a_path_through_gimbal_lock(order):
    e, q = _path_through_gimbal_lock(order)
    true_step = np.abs(np.diff(e, axis=0)).max()
    naive = np.unwrap(quat_to_euler(q, order), axis=0)
    assert np.abs(np.diff(naive, axis=0)).max() > 2.0  # the branch switch: a jump of about π
    c = continuous_euler(q, order)
    assert np.abs(np.diff(c, axis=0)).max() <= true_step + 1e-9
    assert _same_rotation(euler_to_quat(c, order), q) < 1e-12
    # the path starts on the principal branch, so it is recovered exactly (up to whole turns)
    assert np.abs((c - e + np.pi) % (2 * np.pi) - np.pi).max() < 1e-9


def test_center_turns_moves_whole_turns_only():
    rng = np.random.default_rng(1)
    a = rng.normal(0, 0.5, (100, 3)) + np.array([2 * np.pi, -4 * np.pi, 0.3])
    c = center_turns(a)
    assert np.all(c.mean(axis=0) >= -np.pi) and np.all(c.mean(axis=0) < np.pi)
    k = (a - c) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    np.testing.assert_allclose(k[0], [1, -2, 0])
    np.testing.assert_array_equal(center_turns(c), c)
