"""``egopose estimate`` with the shipped model: every frame gets a pose; odd and bad inputs are handled."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.cli import main
from egopose.pipelines import default_model_dir

MODEL = default_model_dir()
pytestmark = pytest.mark.skipif(not (MODEL / "policy").is_dir(), reason="no shipped estimation model")


@pytest.fixture(scope="module")
def short_take(embedded_dataset):
    """The shortest take rendered in a lab scene."""
    from egopose.video.render import render_dataset

    name = min(embedded_dataset.take_names, key=lambda n: embedded_dataset.entry(n)["num_frames"])
    return render_dataset(embedded_dataset.path, "lab", seed=0, takes=[name])[0], embedded_dataset.take(name)


def test_estimate_a_rendered_take_gives_a_pose_for_every_frame(short_take, tmp_path, capsys):
    from egopose.mocap.bvh import read_bvh

    take_dir, take = short_take
    out, bvh = tmp_path / "r.npz", tmp_path / "r.bvh"
    assert main(["estimate", str(take_dir), "--model", str(MODEL), "--out", str(out), "--bvh", str(bvh)]) == 0
    r = np.load(out)
    T = take.num_frames
    assert r["qpos"].shape == (T, take.qpos.shape[1]) and np.isfinite(r["qpos"]).all()
    assert r["joints"].shape[0] == T and r["joints"].shape[2] == 3 and r["qpos_regressor"].shape == r["qpos"].shape
    assert r["actions"].shape == (T - 1, take.qpos.shape[1] - 7) and np.isfinite(r["actions"]).all()
    assert read_bvh(bvh).values.shape[0] == T
    # the fail-safe resets exactly where V(s) < 0.6 V̄, every visited value in V̄ (replayed from the recorded values)
    from egopose.infer.failsafe import FailSafe

    fs, want = FailSafe("value", 0.6), []
    for t in range(1, T):
        if fs.should_reset(float(r["values"][t])):
            want.append(t)
    assert list(r["resets"]) == want
    assert "fail-safe resets" in capsys.readouterr().out


def test_still_and_very_short_videos_give_sensible_results(short_take, tmp_path, capsys):
    take_dir, _ = short_take
    ego = np.load(take_dir / "ego.npy")
    np.save(tmp_path / "still.npy", np.repeat(ego[:1], 40, axis=0))
    assert main(["estimate", str(tmp_path / "still.npy"), "--model", str(MODEL), "--out", str(tmp_path / "s.npz")]) == 0
    s = np.load(tmp_path / "s.npz")
    assert s["qpos"].shape[0] == 40 and np.isfinite(s["qpos"]).all()
    np.save(tmp_path / "short.npy", ego[:5])
    assert main(["estimate", str(tmp_path / "short.npy"), "--model", str(MODEL), "--out", str(tmp_path / "t.npz")]) == 0
    assert np.load(tmp_path / "t.npz")["qpos"].shape[0] == 5
    assert "less visual context" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["one-frame", "corrupt", "missing", "text-npy"])
def test_bad_videos_are_one_clear_error_and_no_output(kind, short_take, tmp_path, capsys):
    take_dir, _ = short_take
    if kind == "one-frame":
        src = tmp_path / "one.npy"
        np.save(src, np.load(take_dir / "ego.npy")[:1])
    elif kind == "corrupt":
        src = tmp_path / "broken.mp4"
        src.write_bytes(b"\0\0\0\x18ftypmp42" + bytes(range(256)) * 4)
    elif kind == "text-npy":
        src = tmp_path / "notes.npy"
        src.write_text("not an array")
    else:
        src = tmp_path / "nothing.mp4"
    out = tmp_path / "r.npz"
    assert main(["estimate", str(src), "--model", str(MODEL), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert src.name in err and "Traceback" not in err and err.count("error") == 1
    assert not out.exists() and not list(tmp_path.glob(".r.npz*"))


def test_missing_model_is_a_clear_error(short_take, tmp_path, capsys):
    take_dir, _ = short_take
    assert main(["estimate", str(take_dir), "--model", str(tmp_path / "nope"), "--out", str(tmp_path / "r.npz")]) == 2
    assert "nope" in capsys.readouterr().err


def test_estimate_a_video_file(short_take, tmp_path):
    """A user's own video: an mp4 is decoded, resampled to 30 fps and estimated frame by frame."""
    take_dir, take = short_take
    out = tmp_path / "v.npz"
    assert main(["estimate", str(take_dir / "ego.mp4"), "--model", str(MODEL), "--out", str(out),
                 "--failsafe", "fallen"]) == 0
    r = np.load(out)
    assert abs(r["qpos"].shape[0] - take.num_frames) <= 1 and str(r["mode"]) == "fallen"


def test_action_scale_multiplies_the_policys_correction(short_take):
    """Scale s on the correction = a policy whose (linear) output layer is multiplied by s; 0 = PD on F."""
    import copy
    import dataclasses

    from egopose.infer.estimate import EstimationModel, simulate_estimate

    take_dir, _ = short_take
    model = EstimationModel.load(MODEL)
    z_hat, phi = model.regressor.predict(model.psi(np.load(take_dir / "ego.npy")[:40]))

    def with_output_times(s):
        m = copy.copy(model)
        p = model.policy.params
        w, b = p.policy[-1]
        m.policy = dataclasses.replace(model.policy, params=dataclasses.replace(p, policy=p.policy[:-1] + [(w * s, b * s)]))
        return m

    for s in (0.0, 0.5):
        got = simulate_estimate(model, z_hat, phi, action_scale=s)
        want = simulate_estimate(with_output_times(s), z_hat, phi)
        np.testing.assert_allclose(got.qpos, want.qpos, atol=1e-9)
        np.testing.assert_allclose(got.actions, want.actions, atol=1e-12)
        assert got.actions.shape == (39, model.humanoid.num_hinges)
        assert got.resets == want.resets
    assert not simulate_estimate(model, z_hat, phi, action_scale=0.0).actions.any()
    full = simulate_estimate(model, z_hat, phi)
    assert np.abs(full.qpos - simulate_estimate(model, z_hat, phi, action_scale=0.5).qpos).max() > 1e-3
