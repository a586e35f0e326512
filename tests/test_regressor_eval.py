"""F's scores next to the constant pose (egopose/eval/regressor.py): the arithmetic of E_pose, its own-mean
floor and its lower / upper body split, on hand-made states."""

from __future__ import annotations

import numpy as np

from egopose.eval.regressor import LOWER_BODY, pose_groups, score_regressor, score_table
from egopose.sim.features import state_vector


def _states(humanoid, hinge_values: dict[str, np.ndarray]) -> np.ndarray:
    """Standing states (T, S) at the origin with the named hinges set per frame and everything else zero."""
    T = len(next(iter(hinge_values.values())))
    qpos = np.zeros((T, humanoid.nq))
    qpos[:, 2], qpos[:, 3] = 1.0, 1.0
    for name, v in hinge_values.items():
        qpos[:, next(x.qpos_addr for x in humanoid.hinges if x.name == name)] = v
    return state_vector(qpos, np.zeros((T, humanoid.nv)))


def _hinge(humanoid, group: str) -> str:
    groups = pose_groups(humanoid)[2:]
    return next(x.name for x, g in zip(humanoid.hinges, groups) if g == group)


def test_errors_by_hand(humanoid):
    knee, elbow = _hinge(humanoid, "knee"), _hinge(humanoid, "elbow")
    assert "knee" in LOWER_BODY and "elbow" not in LOWER_BODY
    knee_t = np.array([0.2, 0.4, 0.2, 0.4])
    truth = _states(humanoid, {knee: knee_t})
    pred = _states(humanoid, {knee: knee_t, elbow: np.full(4, 0.05)})  # right knee, an elbow 0.05 off
    mean_state = _states(humanoid, {knee: np.full(1, 0.5)})[0]        # the "training mean": knee at 0.5
    s = score_regressor([pred], [truth], mean_state, humanoid)
    assert s.frames == 4
    assert np.isclose(s.e_pose, 0.05)
    assert np.isclose(s.e_pose_constant, 0.2)       # |0.2 - 0.5|, |0.4 - 0.5| -> mean 0.2
    assert np.isclose(s.e_pose_own_mean, 0.1)       # the test set's own mean, 0.3: 0.1 in every frame
    assert np.isclose(s.e_pose_lower, 0.0) and np.isclose(s.e_pose_upper, 0.05)
    assert np.isclose(s.e_pose_lower_constant, 0.2) and np.isclose(s.e_pose_upper_constant, 0.0)
    assert np.isclose(s.gain, 1 - 0.05 / 0.2)
    row = score_table({"by hand": s}).splitlines()[2]
    assert "| 0.050 | 0.200 | 75.0 % | 0.100 | 0.000 / 0.200 | 0.050 / 0.000 |" in row


def test_constant_pose_scores_zero_r2_and_no_gain(humanoid):
    knee = _hinge(humanoid, "knee")
    truth = _states(humanoid, {knee: np.linspace(0.0, 1.0, 11)})
    mean_state = truth.mean(0)
    s = score_regressor([np.broadcast_to(mean_state, truth.shape).copy()], [truth], mean_state, humanoid)
    assert np.isclose(s.gain, 0.0) and np.isclose(s.e_pose, s.e_pose_own_mean)
    # the moving knee scores R² 0 (the mean pose explains none of its variance), the still one 1 (nothing to
    # explain, no error): the group is their average
    assert sum(g == "knee" for g in pose_groups(humanoid)) == 2
    assert np.isclose(s.r2["knee"], 0.5)


def test_centred_motion_removes_each_takes_offset(humanoid):
    """An F that gets the knee's motion right but 0.3 rad off in every frame scores zero centred error and
    correlation 1; the centred zero scores the motion's own spread."""
    knee = _hinge(humanoid, "knee")
    a, b = np.array([0.2, 0.4, 0.2, 0.4]), np.array([0.1, 0.1, 0.5, 0.5])
    truth = [_states(humanoid, {knee: a}), _states(humanoid, {knee: b})]
    pred = [_states(humanoid, {knee: a + 0.3}), _states(humanoid, {knee: b - 0.2})]
    s = score_regressor(pred, truth, truth[0].mean(0), humanoid)
    assert np.isclose(s.e_pose_lower, 0.25)                 # uncentred: 0.3 on four frames, 0.2 on four
    assert np.isclose(s.e_pose_lower_centred, 0.0)
    assert np.isclose(s.e_pose_lower_centred_zero, 0.15)    # a centred: ±0.1 on four frames, b: ±0.2 on four
    assert np.isclose(s.corr["knee"], 1.0)                  # the still knee adds zeros to both sides
    assert np.isnan(s.corr["hip"])                          # nothing moves there
    assert "| 0.000 / 0.150 | nan / 1.00 |" in score_table({"x": s}).splitlines()[2]
