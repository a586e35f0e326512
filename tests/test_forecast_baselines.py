"""ERD and acLSTM (egopose.models.forecast_baselines): the pose representation, training, the model folder."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.errors import InputError
from egopose.geometry import euler_to_quat, quat_mul
from egopose.models import forecast_baselines as B


def synthetic_clip(nq: int, T: int = 60, seed: int = 0, yaw0: float = 0.4, xy0=(1.0, -2.0)) -> np.ndarray:
    """A walking-and-turning root (tilted) with swinging hinges. -> (T, nq)"""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 30.0
    yaw = yaw0 + 0.8 * t + 0.3 * np.sin(2 * t)
    q = np.zeros((T, nq))
    q[:, 0] = xy0[0] + np.cumsum(np.cos(yaw)) * 0.04
    q[:, 1] = xy0[1] + np.cumsum(np.sin(yaw)) * 0.04
    q[:, 2] = 0.9 + 0.02 * np.sin(5 * t)
    q[:, 3:7] = euler_to_quat(np.stack([yaw, 0.1 * np.sin(3 * t), 0.05 * np.cos(2 * t)], 1), "ZYX")
    q[:, 7:] = 0.3 * np.sin(2 * t[:, None] + rng.uniform(0, 6, nq - 7))
    return q


def qvel_of(humanoid, q: np.ndarray) -> np.ndarray:
    from egopose.infer.forecasters import finite_difference_qvel

    v = np.zeros((len(q), humanoid.model.nv))
    for i in range(1, len(q)):
        v[i] = finite_difference_qvel(humanoid.model, q[i - 1], q[i])
    v[0] = v[1]
    return v


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return bool(np.all(np.abs(np.abs(np.sum(a * b, -1)) - 1.0) < tol))


def test_the_window_constants_are_the_contracts():
    from egopose.infer import forecast as C

    assert (B.CONTEXT_FRAMES, B.HORIZON_FRAMES) == (C.CONTEXT_FRAMES, C.HORIZON_FRAMES)
    assert B.BaselineTrainConfig().context == 30 and B.BaselineTrainConfig().horizon == 90


def test_heading_frame_encoding_of_a_clip_decodes_back_to_its_world_qpos(humanoid):
    q = synthetic_clip(humanoid.nq)
    x = B.encode_poses(q, qvel_of(humanoid, q)[0])
    assert x.shape == (len(q), B.pose_dim(humanoid.num_hinges))
    back = B.decode_poses(x[1:], q[0])
    np.testing.assert_allclose(back[:, :3], q[1:, :3], atol=1e-9)
    np.testing.assert_allclose(back[:, 7:], q[1:, 7:], atol=1e-12)
    assert same_rotation(back[:, 3:7], q[1:, 3:7])


def test_the_encoding_is_local_a_moved_and_turned_clip_encodes_the_same(humanoid):
    q = synthetic_clip(humanoid.nq)
    moved = q.copy()
    turn = euler_to_quat(np.array([[1.3, 0.0, 0.0]]), "ZYX")
    c, s = np.cos(1.3), np.sin(1.3)
    moved[:, 0], moved[:, 1] = c * q[:, 0] - s * q[:, 1] + 5.0, s * q[:, 0] + c * q[:, 1] - 3.0
    moved[:, 3:7] = quat_mul(np.broadcast_to(turn, (len(q), 4)), q[:, 3:7])
    v, vm = qvel_of(humanoid, q), qvel_of(humanoid, moved)
    np.testing.assert_allclose(B.encode_poses(moved, vm[0]), B.encode_poses(q, v[0]), atol=1e-9)


def test_the_start_frames_motion_comes_from_qvel(humanoid):
    q = synthetic_clip(humanoid.nq)
    v = qvel_of(humanoid, q)
    x_diff = B.encode_poses(q[4:6], v[4])[1]          # frame 5's motion from the difference 4 -> 5
    x_vel = B.encode_poses(q[5:6], v[5])[0]           # frame 5's motion from its finite-difference qvel
    # equal up to the heading the displacement is expressed in (frame 5's, not 4's): |Δxy| · Δheading
    np.testing.assert_allclose(x_vel[-1], x_diff[-1], atol=1e-3)
    np.testing.assert_allclose(x_vel[-3:-1], x_diff[-3:-1], atol=1.1 * 0.04 * abs(x_diff[-1]))
    assert abs(x_vel[-3]) > 0.03  # it moves: the check is not vacuous


def _seqs(humanoid, n: int = 2, T: int = 200):
    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        q = synthetic_clip(humanoid.nq, T, seed=k, yaw0=k)
        out.append(B.Sequence_(f"s{k}", rng.normal(size=(T, 128)).astype(np.float32), q, qvel_of(humanoid, q)))
    return out


@pytest.fixture(scope="module")
def tiny(humanoid, tmp_path_factory):
    """A tiny ERD and acLSTM trained for a few steps on synthetic clips, saved."""
    out = {}
    for m in B.METHODS:
        cfg = B.BaselineTrainConfig(method=m, steps=6, eval_every=3, batch=4, val_min_take=300)
        net = B.BaselineNetConfig.for_method(m, pose_dim=B.pose_dim(humanoid.num_hinges),
                                             state_dim=11 + 2 * humanoid.num_hinges, hidden=16, context_dim=8,
                                             encoder=(16,) if m == "erd" else (), decoder=(16,) if m == "erd" else ())
        tb = B.train_baseline(_seqs(humanoid, T=400 if m == "erd" else 200), cfg, net_cfg=net)
        d = tmp_path_factory.mktemp(m) / "model"
        B.save_baseline(d, tb)
        out[m] = (tb, d)
    return out


def test_training_validates_on_the_end_of_long_takes_and_keeps_the_best(tiny):
    tb, _ = tiny["erd"]
    assert tb.data["val"] == ["s0:val", "s1:val"] and tb.data["val_windows"] > 0
    evals = [h for h in tb.history if "val" in h]
    assert [h["step"] for h in evals] == [3, 6]
    assert tb.history[-1]["best_val"] == min(h["val"] for h in evals)
    tb_ac, _ = tiny["aclstm"]  # 200-frame takes: too short to give validation frames, all of them train
    assert tb_ac.data["val"] == [] and tb_ac.data["train_frames"] == 400


def test_a_saved_model_loads_and_forecasts_the_same(tiny, humanoid):
    rng = np.random.default_rng(3)
    q = synthetic_clip(humanoid.nq)
    v = qvel_of(humanoid, q)
    psi = rng.normal(size=(30, 128))
    for m, (tb, d) in tiny.items():
        loaded = B.load_baseline(d)
        assert loaded.name == m and loaded.net.cfg == tb.forecaster.net.cfg
        a = tb.forecaster.predict(psi, q[10], v[10], 90)
        b = loaded.predict(psi, q[10], v[10], 90)
        assert a.shape == (90, humanoid.nq) and np.isfinite(a).all()
        np.testing.assert_allclose(a, b, atol=1e-6)
        assert np.allclose(np.linalg.norm(a[:, 3:7], axis=1), 1.0)


def test_a_baseline_saved_with_its_encoder_reads_that_encoders_psi(tiny, tmp_path):
    """``save_baseline(encoder_dir=...)`` copies the ψ encoder into the folder and records its weights; the loaded
    forecaster carries it, so the evaluation gives it that encoder's ψ whatever the estimator's is."""
    from egopose.infer.forecasters import BaselinePoseForecaster, psi_encoder
    from egopose.pretrained import pretrained_dir

    tb, _ = tiny["erd"]
    d = B.save_baseline(tmp_path / "erd", tb, encoder_dir=pretrained_dir("forecast_encoder"))
    meta = B.load_baseline(d).meta
    assert meta["encoder"] == "encoder" and (d / "encoder" / "encoder.safetensors").is_file()
    f = BaselinePoseForecaster(B.load_baseline(d))
    assert f.encoder.weights_sha256 == meta["encoder_sha256"]

    class Est:
        class encoder:
            weights_sha256 = "0" * 64

    assert psi_encoder(f, Est()) is f.encoder


def test_training_is_deterministic_for_a_seed(humanoid):
    cfg = B.BaselineTrainConfig(method="aclstm", steps=3, eval_every=3, batch=4)
    net = B.BaselineNetConfig.for_method("aclstm", pose_dim=B.pose_dim(humanoid.num_hinges),
                                         state_dim=11 + 2 * humanoid.num_hinges, hidden=8, context_dim=8)
    a, b = (B.train_baseline(_seqs(humanoid), cfg, net_cfg=net) for _ in range(2))
    for (k, x), (_, y) in zip(a.forecaster.net.state_dict().items(), b.forecaster.net.state_dict().items()):
        assert np.array_equal(x.numpy(), y.numpy()), k


def test_aclstm_conditions_on_its_own_outputs_erd_on_the_truth(humanoid):
    """With the inputs after the first frame replaced by noise, ERD's training loss changes (it reads the
    truth every frame), acLSTM's with 1 ground-truth frame per cycle of 1 + 89 changes only through frame 0."""
    import torch

    H = humanoid.num_hinges
    torch.manual_seed(0)
    for m, changed in (("erd", True), ("aclstm", False)):
        net = B.BaselineNet(B.BaselineNetConfig.for_method(m, pose_dim=B.pose_dim(H), state_dim=11 + 2 * H, hidden=8,
                                                           context_dim=8, encoder=(8,) if m == "erd" else (),
                                                           decoder=(8,) if m == "erd" else ())).eval()
        cfg = B.BaselineTrainConfig(method=m, input_noise=0.0, gt_frames=1, self_frames=89)
        psi, z0, x = torch.randn(2, 30, 128), torch.randn(2, 11 + 2 * H), torch.randn(2, 91, B.pose_dim(H))
        x2 = x.clone()
        x2[:, 1:-1] = torch.randn_like(x2[:, 1:-1])
        x2[:, -1] = x[:, -1]
        # the targets x[:, 1:] differ too; compare predictions, not losses
        with torch.no_grad():
            def preds(xx):
                state = net.start(psi, z0)
                if m == "erd":
                    return net.step(xx[:, :-1], state)[0]
                return net.rollout(xx[:, 0], state, 90)
            assert (not torch.allclose(preds(x), preds(x2))) == changed


def test_bad_model_folders_are_one_clear_error(tiny, tmp_path):
    import shutil

    _, d = tiny["erd"]
    with pytest.raises(InputError, match="missing"):
        B.load_baseline(tmp_path / "nothing")
    bad = tmp_path / "trunc"
    shutil.copytree(d, bad)
    data = (bad / B.WEIGHTS_FILE).read_bytes()
    (bad / B.WEIGHTS_FILE).write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as e:
        B.load_baseline(bad)
    assert B.WEIGHTS_FILE in str(e.value)
    wrong = tmp_path / "wrong"
    shutil.copytree(d, wrong)
    import json

    cfg = json.loads((wrong / B.CONFIG_FILE).read_text())
    cfg["model"]["hidden"] = 32
    (wrong / B.CONFIG_FILE).write_text(json.dumps(cfg))
    with pytest.raises(InputError, match="does not fit"):
        B.load_baseline(wrong)


def test_predict_refuses_nan_and_wrong_sizes(tiny, humanoid):
    f = tiny["erd"][0].forecaster
    q = synthetic_clip(humanoid.nq)
    v = qvel_of(humanoid, q)
    psi = np.zeros((30, 128))
    with pytest.raises(ValueError, match="NaN"):
        f.predict(np.full((30, 128), np.nan), q[0], v[0])
    with pytest.raises(ValueError, match="nq"):
        f.predict(psi, q[0, :-1], v[0])
    with pytest.raises(ValueError, match="psi_context"):
        f.predict(np.zeros((30, 64)), q[0], v[0])
