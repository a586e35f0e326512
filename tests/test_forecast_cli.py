"""``egopose forecast`` on a tiny video: the npz, the BVH and the Fig. 1-style mp4; bad input stops cleanly."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.cli import main
from egopose.pipelines import default_model_dir

pytestmark = pytest.mark.skipif(not (default_model_dir() / "policy").is_dir(), reason="no shipped estimation model")


@pytest.fixture(scope="module")
def tiny_erd(humanoid, tmp_path_factory):
    from egopose.models import forecast_baselines as B
    from tests.test_forecast_baselines import _seqs

    H = humanoid.num_hinges
    net = B.BaselineNetConfig.for_method("erd", pose_dim=B.pose_dim(H), state_dim=11 + 2 * H, hidden=16,
                                         context_dim=8, encoder=(16,), decoder=(16,))
    tb = B.train_baseline(_seqs(humanoid), B.BaselineTrainConfig(method="erd", steps=2, eval_every=2, batch=4),
                          net_cfg=net)
    return B.save_baseline(tmp_path_factory.mktemp("erd") / "model", tb)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """45 frames (1.5 s) of a textured image sliding sideways."""
    rng = np.random.default_rng(0)
    tex = (rng.uniform(0, 255, (128, 256, 3))).astype(np.uint8)
    frames = np.stack([tex[:, 2 * t:2 * t + 128] for t in range(45)])
    p = tmp_path_factory.mktemp("video") / "ego.npy"
    np.save(p, frames)
    return p


def test_forecast_writes_npz_bvh_and_mp4(video, tiny_erd, humanoid, tmp_path, capsys):
    import imageio.v2 as imageio

    from egopose.mocap.bvh import read_bvh

    out, bvh, mp4 = tmp_path / "f.npz", tmp_path / "f.bvh", tmp_path / "f.mp4"
    assert main(["forecast", str(video), "--at", "1.2", "--out", str(out), "--bvh", str(bvh), "--mp4", str(mp4),
                 "--method", "erd", "--model", str(tiny_erd), "-q"]) == 0
    r = np.load(out)
    assert r["past"].shape == (36, humanoid.nq) and r["forecast"].shape == (90, humanoid.nq)
    assert np.isfinite(r["past"]).all() and np.isfinite(r["forecast"]).all()
    assert str(r["method"]) == "erd" and int(r["fell_at"]) == -1 and int(r["at_frame"]) == 36 and float(r["fps"]) == 30
    assert read_bvh(bvh).values.shape[0] == 36 + 90
    with imageio.get_reader(mp4, format="FFMPEG") as rd:
        assert sum(1 for _ in rd) == 36 + 90
    assert "wrote" in capsys.readouterr().out


def test_the_forecast_is_drawn_translucent(humanoid):
    import mujoco

    from egopose.video.gl import OffscreenRenderer
    from egopose.viz.panels import render_pose

    r = OffscreenRenderer(humanoid.model, 96, 96)
    try:
        r.camera.distance, r.camera.elevation, r.camera.azimuth = 3.2, -12.0, 135.0
        d = mujoco.MjData(humanoid.model)
        q = humanoid.model.qpos0.copy()
        solid, faint = render_pose(r, d, q, 0.9), render_pose(r, d, q, 0.9, alpha=0.35)
        again = render_pose(r, d, q, 0.9)
    finally:
        r.close()
    assert np.array_equal(solid, again)
    assert np.abs(solid.astype(int) - faint.astype(int)).mean() > 1.0


@pytest.mark.parametrize("at, why", [("10", "outside the video"), ("-1", "outside the video"),
                                     ("0.5", "needs 30")])
def test_at_outside_the_video_or_too_early_is_one_error_and_no_output(video, tiny_erd, tmp_path, capsys, at, why):
    out = tmp_path / "f.npz"
    assert main(["forecast", str(video), "--at", at, "--out", str(out), "--model", str(tiny_erd), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"egopose: error: {video}") and why in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_a_missing_or_corrupt_model_is_one_error(video, tiny_erd, tmp_path, capsys):
    import shutil

    out = tmp_path / "f.npz"
    assert main(["forecast", str(video), "--at", "1", "--out", str(out), "--model", str(tmp_path / "none"), "-q"]) == 2
    assert "none" in capsys.readouterr().err
    bad = tmp_path / "bad"
    shutil.copytree(tiny_erd, bad)
    (bad / "baseline.safetensors").write_bytes(b"garbage")
    assert main(["forecast", str(video), "--at", "1", "--out", str(out), "--model", str(bad), "-q"]) == 2
    assert "baseline.safetensors" in capsys.readouterr().err and not out.exists()


def test_eval_forecast_refuses_bad_options_before_work(tmp_path, capsys):
    assert main(["eval", "--task", "forecast", "--frames", "100", "--out", str(tmp_path / "o")]) == 2
    assert "no forecasting window" in capsys.readouterr().err
    assert main(["eval", "--task", "forecast", "--methods", "xyz", "--out", str(tmp_path / "o")]) == 2
    assert "unknown forecasting method 'xyz'" in capsys.readouterr().err
    assert main(["eval", "--start", "truth", "--out", str(tmp_path / "o")]) == 2
    assert "--task forecast" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_eval_forecast_scores_a_given_model_folder(tiny_erd, tmp_path, capsys):
    """--forecaster-model: the folder's own method is scored from that folder (named in the table's header);
    a folder that holds no forecasting model, two of one method, or the option without --task forecast are one
    error each, before any work."""
    from egopose.pipelines.forecast import forecaster_dirs

    assert forecaster_dirs([tiny_erd]) == {"erd": tiny_erd}
    out = tmp_path / "o"
    for argv, why in ((["--task", "forecast", "--forecaster-model", str(tmp_path)], "not a forecasting model folder"),
                      (["--task", "forecast", "--forecaster-model", str(tiny_erd), str(tiny_erd)], "a second erd"),
                      (["--forecaster-model", str(tiny_erd)], "is for --task forecast")):
        assert main(["eval", *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0]
        assert not out.exists()
    assert main(["eval", "--task", "forecast", "--protocol", "cross-subject", "--methods", "erd", "--frames", "120",
                 "--forecaster-model", str(tiny_erd), "--out", str(out), "--quiet"]) == 0
    md = (out / "forecast.md").read_text()
    assert str(tiny_erd) in md and "ERD" in md
