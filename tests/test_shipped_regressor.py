"""The shipped state regressor F sees the wearer: on the cross-subject person (never in any component's
training takes, see test_leaks.py) it beats the constant training-mean pose (issue 13's floor).

Renders the embedded dataset's held-out person's takes (lab scene, the seeds the demo uses), computes ψ with
the shipped encoder and scores F next to the mean state of its own training data (the mean its output
standardisation was fitted on) with :func:`egopose.eval.regressor.score_regressor`.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def cross_subject_scores(embedded_dataset, humanoid):
    from egopose.data.protocols import eval_set
    from egopose.eval.regressor import score_regressor
    from egopose.infer.estimate import EstimationModel
    from egopose.models.estimator import take_psi
    from egopose.pretrained import pretrained_dir
    from egopose.sim.features import state_vector
    from egopose.video.render import RenderConfig, render_dataset

    ds = embedded_dataset
    takes = list(eval_set(ds, "cross-subject").takes)
    render_dataset(ds.path, "lab", takes=takes, config=RenderConfig(side=False, mp4=False), progress=False,
                   resume=True)
    model = EstimationModel.load(pretrained_dir("estimator"), require_policy=False)
    pred, truth = [], []
    for n in takes:
        pred.append(model.regressor.predict(take_psi(ds, "lab", n, model.encoder))[0])
        t = ds.take(n)
        truth.append(state_vector(t.qpos, t.qvel))
    return takes, score_regressor(pred, truth, model.regressor.z_scaler.mean, humanoid, ds.fps)


def test_shipped_f_beats_the_constant_pose_on_the_held_out_person(embedded_dataset, cross_subject_scores):
    from egopose.data.protocols import held_out_subject

    takes, s = cross_subject_scores
    held = held_out_subject(embedded_dataset)
    assert takes and all(embedded_dataset.entry(n)["subject"] == held for n in takes)
    assert s.frames == sum(embedded_dataset.entry(n)["num_frames"] for n in takes)
    # measured 0.784 against 0.870 (docs/estimation.md); a regressor of the average pose would be level
    assert s.e_pose < 0.95 * s.e_pose_constant, (s.e_pose, s.e_pose_constant)
    assert np.isfinite(s.e_vel) and s.e_vel > 0
