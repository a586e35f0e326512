"""The training commands of an estimation model, reduced to seconds: regressor (with cross-fitting) then
one PPO iteration of the estimation policy warm-started from the shipped tracker; the result estimates."""

from __future__ import annotations

import json

import numpy as np
import pytest

from egopose.cli import main
from egopose.pipelines import default_model_dir
from egopose.pretrained import pretrained_dir


@pytest.mark.skipif(not (default_model_dir() / "encoder").is_dir(), reason="no shipped encoder")
def test_train_regressor_then_estimator_then_estimate(embedded_dataset, tmp_path):
    from egopose.data.protocols import training_takes
    from egopose.video.render import RenderConfig, render_dataset

    ds = embedded_dataset
    takes = training_takes(ds)
    assert "16" not in {ds.entry(n)["subject"] for n in takes}
    render_dataset(ds.path, "lab", seed=0, takes=takes, config=RenderConfig(side=False, mp4=False))
    model = tmp_path / "model"
    assert main(["train", "regressor", "--data", str(ds.path), "--out", str(model), "--steps", "20",
                 "--encoder", str(default_model_dir() / "encoder")]) == 0
    meta = json.loads((model / "model.json").read_text())
    assert meta["held_out_subject"] == "16" and meta["training_takes"] == takes
    with np.load(model / "guides_train.npz") as g:
        assert {f"obs/{n}" for n in takes} <= set(g.files)
        assert g[f"obs/{takes[0]}"].shape == (ds.entry(takes[0])["num_frames"], 115 + 128)
    assert main(["train", "estimator", "--out", str(model), "--init-from", str(pretrained_dir("tracker")),
                 "--iterations", "1", "--steps", "64", "--workers", "1", "--envs", "2"]) == 0
    rows = (model / "policy" / "train_log.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[0].startswith("iteration,samples,reward")
    env = json.loads((model / "policy" / "checkpoint" / "config.json").read_text())["env"]
    assert env["pose_half_angle"] is False and env["residual_action"] is True
    half = tmp_path / "half"
    import shutil

    shutil.copytree(model, half, ignore=shutil.ignore_patterns("policy"))
    assert main(["train", "estimator", "--out", str(half), "--init-from", str(pretrained_dir("tracker")),
                 "--iterations", "1", "--steps", "64", "--workers", "1", "--envs", "2", "--pose-half-angle"]) == 0
    assert json.loads((half / "policy" / "checkpoint" / "config.json").read_text())["env"]["pose_half_angle"] is True
    dm = tmp_path / "deepmimic"  # Table 2's row (d): DeepMimic's reward, its four terms in the log
    shutil.copytree(model, dm, ignore=shutil.ignore_patterns("policy"))
    assert main(["train", "estimator", "--out", str(dm), "--init-from", str(pretrained_dir("tracker")),
                 "--iterations", "1", "--steps", "64", "--workers", "1", "--envs", "2", "--reward", "deepmimic"]) == 0
    assert json.loads((dm / "policy" / "checkpoint" / "config.json").read_text())["env"]["reward"] == "deepmimic"
    header = (dm / "policy" / "train_log.csv").read_text().splitlines()[0].split(",")
    assert {"r_dm_pose", "r_dm_velocity", "r_dm_end_effector", "r_dm_com"} <= set(header)
    assert "r_pose" not in header
    out = tmp_path / "r.npz"
    assert main(["estimate", str(ds.video_dir("lab", takes[0])), "--model", str(model), "--out", str(out)]) == 0
    assert np.load(out)["qpos"].shape[0] == ds.entry(takes[0])["num_frames"]
