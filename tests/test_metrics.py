"""Metrics against hand-computed values, and the fail-safe on a scripted value sequence."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.eval.metrics import (acceleration_per_frame, keypoint_error, mean_acceleration, normalize_keypoints,
                                  pose_angles, pose_error, pose_error_per_frame, velocity_error,
                                  velocity_error_per_frame)
from egopose.geometry import quat_from_axis_angle, quat_mul
from egopose.infer.failsafe import FailSafe


def traj(hinges: np.ndarray, yaw=0.0, pitch=0.0, roll=0.0) -> np.ndarray:
    T = len(hinges)
    q = np.zeros((T, 7 + hinges.shape[1]))
    z, y, x = (quat_from_axis_angle(np.array(a, float), np.array(v)) for a, v in
               (([0, 0, 1], yaw), ([0, 1, 0], pitch), ([1, 0, 0], roll)))
    q[:, 3:7] = quat_mul(quat_mul(z, y), x)
    q[:, 7:] = hinges
    q[:, 0] = np.arange(T)  # root position does not count
    return q


def test_pose_angles_drop_heading_keep_roll_pitch():
    a = pose_angles(traj(np.zeros((2, 3)), yaw=1.0, pitch=0.2, roll=-0.1))
    np.testing.assert_allclose(a[:, :2], [[-0.1, 0.2]] * 2, atol=1e-12)


def test_pose_velocity_acceleration_by_hand():
    gt = traj(np.zeros((4, 2)))
    pred = traj(np.array([[0.3, 0.4], [0.3, 0.4], [0.0, 0.0], [0.0, 0.0]]))
    assert pose_error(pred, gt) == pytest.approx((0.5 + 0.5 + 0 + 0) / 4)
    # velocities (30 fps): 0, (-9, -12), 0 -> norms 0, 15, 0
    assert velocity_error(pred, gt) == pytest.approx(15.0 / 3)
    # accelerations: (-270, -360), (270, 360) -> mean |.| over 2 frames x 2 hinges = 315
    assert mean_acceleration(pred) == pytest.approx((270 + 360 + 270 + 360) / 4)


def test_per_frame_terms_by_hand():
    gt = traj(np.zeros((4, 2)))
    pred = traj(np.array([[0.3, 0.4], [0.3, 0.4], [0.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(pose_error_per_frame(pred, gt), [0.5, 0.5, 0.0, 0.0], atol=1e-12)
    # step t -> t + 1 at 30 fps: 0, (-9, -12), 0
    np.testing.assert_allclose(velocity_error_per_frame(pred, gt), [0.0, 15.0, 0.0], atol=1e-9)
    # centred on frames 1 and 2: (-270, -360), (270, 360) -> mean |.| over the 2 hinges
    np.testing.assert_allclose(acceleration_per_frame(pred), [315.0, 315.0], atol=1e-9)
    # the frame rate is a parameter, not a constant: at 60 fps velocities double, accelerations quadruple
    np.testing.assert_allclose(velocity_error_per_frame(pred, gt, fps=60.0), [0.0, 30.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(acceleration_per_frame(pred, fps=60.0), [1260.0, 1260.0], atol=1e-9)


def test_metrics_are_the_means_of_their_per_frame_terms():
    rng = np.random.default_rng(0)
    gt = traj(rng.normal(0, 0.3, (50, 5)), yaw=0.4, pitch=0.1)
    pred = traj(rng.normal(0, 0.3, (50, 5)), yaw=-0.2, roll=0.05)
    for fps in (30.0, 24.0):
        assert pose_error_per_frame(pred, gt).shape == (50,)
        assert velocity_error_per_frame(pred, gt, fps).shape == (49,)
        assert acceleration_per_frame(pred, fps).shape == (48,)
        assert pose_error(pred, gt) == pose_error_per_frame(pred, gt).mean()
        assert velocity_error(pred, gt, fps) == velocity_error_per_frame(pred, gt, fps).mean()
        assert mean_acceleration(pred, fps) == pytest.approx(acceleration_per_frame(pred, fps).mean(), rel=1e-12)


def test_keypoints_normalised_and_compared_by_hand():
    kp = np.array([[[10.0, 10.0], [10.0, 0.0], [14.0, 10.0]]])  # hip, shoulder (10 px above), a knee-like point
    n = normalize_keypoints(kp, hip=0, shoulder=1)
    np.testing.assert_allclose(n[0], [[0, 0], [0, -0.5], [0.2, 0]])
    other = kp.copy()
    other[0, 2] = [10.0, 10.0 + 6.0]  # same scale; third point moved to (0, 0.3)
    assert keypoint_error(other, kp, 0, 1) == pytest.approx(np.hypot(0.2, 0.3) / 3)
    # invariant to translation and scale of the image
    assert keypoint_error(kp * 3 + 7, kp, 0, 1) == pytest.approx(0.0, abs=1e-12)


def test_value_failsafe_resets_exactly_below_kappa_times_mean():
    values = [10, 10, 10, 10, 6.1, 5.9, 10, 3, 8]
    fs = FailSafe("value", kappa=0.6)
    got = [fs.should_reset(v) for v in values]
    # each value enters V̄ first: 6.1 vs 0.6·9.22, 5.9 vs 0.6·8.67 are kept; 3 < 0.6·(65/8) = 4.875 resets
    assert got == [False, False, False, False, False, False, False, True, False]
    assert fs.resets == 1 and fs.count == 9 and fs.mean_value == pytest.approx(sum(values) / 9)
    # the boundary after one value of 10: v resets iff v < 0.6·(10 + v)/2, i.e. v < 6/1.4 = 4.2857...
    for seq, expect in (((10, 4.29), [False, False]), ((10, 4.28), [False, True])):
        fresh = FailSafe("value")
        assert [fresh.should_reset(v) for v in seq] == expect


def test_reset_values_lower_the_running_mean():
    # 4 resets (V̄ = 7); it entered V̄, so 4.5 is kept (0.6·18.5/3 = 3.7). Kept out of V̄, V̄ would stay 10
    # and 4.5 < 6 would reset again: the ratchet the authors' evaluation does not have.
    fs = FailSafe("value")
    assert [fs.should_reset(v) for v in (10, 4, 4.5)] == [False, True, False]
    assert fs.mean_value == pytest.approx(18.5 / 3)
    assert FailSafe("value").should_reset(-1.0) is False  # the first state never resets, whatever its value


def test_other_modes():
    none, fallen = FailSafe("none"), FailSafe("fallen")
    assert not any(none.should_reset(v, fallen=True) for v in (10, 0, -5))
    assert [fallen.should_reset(10, f) for f in (False, True, False)] == [False, True, False]
    with pytest.raises(ValueError):
        FailSafe("sometimes")


def test_authors_scores_by_hand(humanoid):
    """The authors' definitions: full-qpos velocities (root included), 10 frames skipped at each end."""
    from egopose.eval.metrics import authors_scores, qpos_velocity

    T, fps = 40, 30.0
    q = np.tile(humanoid.model.qpos0, (T, 1))
    g = q.copy()
    q[:, 0] = np.arange(T) * 0.1            # the root moves 0.1 m per frame along x: 3 m/s
    q[:, 7] = 0.02 * np.arange(T) ** 2      # one hinge accelerates: 0.04 rad per frame² = 36 rad/s²
    v = qpos_velocity(humanoid.model, q, fps)
    assert v.shape == (T - 1, humanoid.nv)
    np.testing.assert_allclose(v[:, 0], 3.0, atol=1e-9)
    s = authors_scores(q, g, humanoid.model, fps)
    hinge_v = 0.02 * (2 * np.arange(10, 29) + 1) * fps   # frames 10..29 kept: velocities 10..28
    assert s["E_vel†"] == pytest.approx(np.mean(np.sqrt(9.0 + hinge_v ** 2)))
    assert s["A_accl†"] == pytest.approx(0.04 * fps ** 2 / humanoid.nv)
    assert s["E_pose†"] == pytest.approx(np.mean(0.02 * np.arange(10, 30) ** 2))
