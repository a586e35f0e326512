"""The forecasting evaluation (egopose.eval.forecasting) with tiny fake forecasters and hand-computed numbers."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from egopose.eval import forecasting as F
from egopose.infer.forecast import ForecastOutput

SLOPE = 0.01  # rad per frame of the fake take's one moving hinge


def fake_gt(nq: int, T: int) -> np.ndarray:
    """Standing upright, walking along x, hinge 0 = SLOPE · frame, every other joint still."""
    q = np.zeros((T, nq))
    q[:, 0] = 0.04 * np.arange(T)
    q[:, 2] = 0.9
    q[:, 3] = 1.0
    q[:, 7] = SLOPE * np.arange(T)
    return q


@dataclass
class FakeTake:
    qpos: np.ndarray
    qvel: np.ndarray


class FakeDataset:
    fps = 30.0

    def __init__(self, root: Path, takes: dict):
        self.root, self.takes = root, takes

    def take(self, name):
        return self.takes[name]

    def video_dir(self, family, take):
        return self.root / family / take


class Truth:
    """Knows the whole take; finds the window from the start state (the truth's frame s − 1)."""

    name = "truth"

    def __init__(self, gt):
        self.gt = gt

    def forecast(self, inp):
        s = int(np.argmin(np.abs(self.gt - inp.qpos0).sum(1))) + 1
        return ForecastOutput(self.gt[s:s + inp.horizon].copy(), None)


class Hold:
    """Holds the start pose; ``fell_at`` as given."""

    def __init__(self, name="still", fell_at=None):
        self.name, self.fell_at = name, fell_at

    def forecast(self, inp):
        return ForecastOutput(np.repeat(inp.qpos0[None], inp.horizon, 0), self.fell_at)


class Kinematic(Hold):
    kinematic = True


class Pushed(Hold):
    """Holds the start pose with a root force of 0.03 body weights over the first half, 0.06 over the second."""

    def __init__(self):
        super().__init__("pushed")

    def forecast(self, inp):
        half = inp.horizon // 2
        force = np.r_[np.full(half, 0.03), np.full(inp.horizon - half, 0.06)]
        return ForecastOutput(np.repeat(inp.qpos0[None], inp.horizon, 0), None, force)


@pytest.fixture
def setup(humanoid, tmp_path, monkeypatch):
    import egopose.models.estimator

    T = 209
    gt = fake_gt(humanoid.nq, T)
    ds = FakeDataset(tmp_path, {"a": FakeTake(gt, np.zeros((T, humanoid.model.nv)))})
    monkeypatch.setattr(egopose.models.estimator, "take_psi", lambda d, fam, take, enc: np.zeros((T, 128), np.float32))

    class Est:
        encoder = None

    Est.humanoid = humanoid
    return ds, gt, Est()


def test_windows_every_second_that_fit_3_s():
    assert F.window_starts(209) == [30, 60, 90]
    assert F.window_starts(120) == [30] and F.window_starts(119) == []
    assert F.window_starts(240) == [30, 60, 90, 120, 150]


def test_the_truth_scores_zero_and_holding_still_scores_by_hand(setup):
    ds, gt, est = setup
    cfg = F.ForecastEvalConfig(start="truth")
    res = F.evaluate_take([Truth(gt), Hold("still", None), Hold("falls", 10), Kinematic("kin")], ds, "a", "lab", est, cfg)
    assert [r.take for r in res] == ["a@30", "a@60", "a@90"]
    table = F.combine(res)
    t = table["truth"]
    assert t["E_pose"] == 0 and t["E_pose(3s)"] == 0 and t["E_vel"] == 0 and t["stayed up"] == 1.0
    assert all(t[h] == 0 for h in F.HORIZONS)
    h = table["still"]
    # forecast frame k (0-based) is off by SLOPE · (k + 1) in one hinge: the mean over the first n frames is
    # SLOPE · (n + 1) / 2
    assert h["E_pose"] == pytest.approx(SLOPE * 15.5) and h["E_pose(3s)"] == pytest.approx(SLOPE * 45.5)
    for name, n in {"1/3 s": 10, "2/3 s": 20, "1 s": 30, "2 s": 60, "3 s": 90}.items():
        assert h[name] == pytest.approx(SLOPE * (n + 1) / 2)
    assert h["E_vel"] == pytest.approx(SLOPE * 30)  # the truth moves 0.3 rad/s, the forecast not at all
    assert h["A_accl"] == 0 and np.isnan(h["E_key"])
    assert table["falls"]["stayed up"] == 0.0 and np.isnan(table["kin"]["stayed up"])
    assert table["still"]["root force"] == 0.0 and np.isnan(table["kin"]["root force"])
    pushed = F.combine(F.evaluate_take([Pushed()], ds, "a", "lab", est, cfg))["pushed"]
    assert pushed["root force"] == pytest.approx(0.045)  # the mean over the frames, then over the windows


def test_each_forecaster_reads_the_psi_of_its_own_encoder(setup, monkeypatch):
    """ψ per encoder: a forecaster that carries its own encoder gets that encoder's ψ as context; one without gets
    the estimator's; one that recorded other weights than the estimator's and carries none is refused."""
    import egopose.models.estimator
    from egopose.errors import InputError

    ds, gt, est = setup
    T = len(gt)

    class Enc:
        def __init__(self, sha):
            self.weights_sha256 = sha

    est.encoder = Enc("e" * 64)
    calls = []

    def take_psi(d, fam, take, enc):
        calls.append(enc.weights_sha256)
        return np.full((T, 128), float(ord(enc.weights_sha256[0])), np.float32) + np.arange(T, dtype=np.float32)[:, None]

    monkeypatch.setattr(egopose.models.estimator, "take_psi", take_psi)

    class Seeing(Hold):
        def __init__(self, name, encoder=None, sha=None):
            super().__init__(name)
            self.encoder, self.encoder_sha256, self.seen = encoder, sha, []

        def forecast(self, inp):
            self.seen.append(inp.psi_context.copy())
            return super().forecast(inp)

    own, plain = Seeing("own", Enc("f" * 64)), Seeing("plain", sha="e" * 64)
    F.evaluate_take([own, plain], ds, "a", "lab", est, F.ForecastEvalConfig(start="truth"))
    assert sorted(calls) == ["e" * 64, "f" * 64]  # each encoder's ψ once per take
    for s, a, b in zip(F.window_starts(T), own.seen, plain.seen):
        np.testing.assert_array_equal(a[:, 0], ord("f") + np.arange(s - 30, s))
        np.testing.assert_array_equal(b[:, 0], ord("e") + np.arange(s - 30, s))
    with pytest.raises(InputError, match="encoder ffffffffffff.*eeeeeeeeeeee"):
        F.evaluate_take([Seeing("stale", sha="f" * 64)], ds, "a", "lab", est, F.ForecastEvalConfig(start="truth"))


def test_a_wrong_forecast_shape_is_refused(setup):
    ds, gt, est = setup

    class Short(Hold):
        def forecast(self, inp):
            return ForecastOutput(np.repeat(inp.qpos0[None], 10, 0))

    with pytest.raises(ValueError, match="'still'.*frame 30"):
        F.evaluate_take([Short()], ds, "a", "lab", est, F.ForecastEvalConfig(start="truth"))


def test_frames_caps_the_windows(setup):
    ds, gt, est = setup
    res = F.evaluate_take([Hold()], ds, "a", "lab", est, F.ForecastEvalConfig(start="truth", frames=150))
    assert [r.take for r in res] == ["a@30", "a@60"]


def test_the_tables_have_the_estimation_writers_outputs(setup, tmp_path, humanoid):
    ds, gt, est = setup
    res = F.evaluate_take([Truth(gt), Hold()], ds, "a", "lab", est, F.ForecastEvalConfig(start="truth"))
    tables = {"cross-subject": F.combine(res)}
    paths = F.write_forecast_tables(tmp_path / "out", tables, {"cross-subject": res}, {"command": "test"}, humanoid)
    names = sorted(p.name for p in paths)
    assert names == sorted(["forecast.md", "forecast.csv", "forecast_per_window.csv", "forecast_horizons.md",
                            "forecast_horizons.csv", "forecast_horizons.png", "forecast_horizons_per_window.csv",
                            "per_joint_forecast_cross-subject.png"])
    rows = (tmp_path / "out" / "forecast.csv").read_text().splitlines()
    assert rows[0] == "protocol,method,E_pose,E_pose(3s),E_vel,A_accl,E_key,stayed up,root force" and len(rows) == 3
    assert rows[2].startswith("cross-subject,still,0.155,0.455,0.3,0,")
    per = (tmp_path / "out" / "forecast_per_window.csv").read_text().splitlines()
    assert per[0].startswith("protocol,window,frames,method") and len(per) == 1 + 3 * 2
    hz = (tmp_path / "out" / "forecast_horizons.csv").read_text().splitlines()
    assert hz[0] == "protocol,method,1/3 s,2/3 s,1 s,2 s,3 s" and hz[2].startswith("cross-subject,still,0.055,0.105,0.155")
    md = (tmp_path / "out" / "forecast_horizons.md").read_text()
    assert "| still | 0.055 | 0.105 | 0.155 | 0.305 | 0.455 |" in md
    # every window's horizon columns, read back: their mean over windows is Table 3's row
    per_h = F.read_horizons_per_window(tmp_path / "out" / F.HORIZONS_PER_WINDOW)
    assert set(per_h) == {("cross-subject", "truth"), ("cross-subject", "still")}
    still = per_h[("cross-subject", "still")]
    assert sorted(still) == [r.take for r in res] and all(v.shape == (len(F.HORIZONS),) for v in still.values())
    np.testing.assert_allclose(np.mean(list(still.values()), axis=0), [0.055, 0.105, 0.155, 0.305, 0.455], atol=1e-6)
    np.testing.assert_allclose(np.mean(list(per_h[("cross-subject", "truth")].values()), axis=0), 0, atol=1e-9)


def test_per_window_horizons_bad_files_name_the_file_and_line(tmp_path):
    from egopose.errors import InputError

    with pytest.raises(InputError, match="missing"):
        F.read_horizons_per_window(tmp_path / "none.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("protocol,window,method,1 s\n")
    with pytest.raises(InputError, match="line 1"):
        F.read_horizons_per_window(bad)
    bad.write_text("protocol,window,method,1/3 s,2/3 s,1 s,2 s,3 s\ncross-subject,a@30,Ours,0.1,0.2,x,0.4,0.5\n")
    with pytest.raises(InputError, match=r"bad\.csv.*line 2"):
        F.read_horizons_per_window(bad)
    bad.write_text("protocol,window,method,1/3 s,2/3 s,1 s,2 s,3 s\ncross-subject,a@30,Ours,0.1\n")
    with pytest.raises(InputError, match="line 2"):
        F.read_horizons_per_window(bad)


def test_paired_difference_arithmetic_and_determinism():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    b = np.array([1.5, 2.5, 2.0, 4.5])  # differences -0.5, -0.5, +1, -0.5: mean -0.125, a lower in 3 of 4
    r = F.paired_difference(a, b, resamples=2000, seed=3)
    assert r["mean"] == pytest.approx(-0.125) and r["a_better"] == 0.75 and r["windows"] == 4
    assert -0.5 <= r["low"] <= r["mean"] <= r["high"] <= 1.0  # the resampled means lie between min and max
    assert r == F.paired_difference(a, b, resamples=2000, seed=3)  # seeded: the same interval every run
    c = F.paired_difference(a + 0.2, a)  # a constant difference has a zero-width interval
    assert c["low"] == pytest.approx(0.2) and c["high"] == pytest.approx(0.2) and c["a_better"] == 0
    assert F.paired_difference(b, a)["mean"] == pytest.approx(0.125)  # antisymmetric
    with pytest.raises(ValueError):
        F.paired_difference(a, b[:3])


def test_ours_is_loaded_only_when_its_code_and_model_exist(monkeypatch, tmp_path):
    import sys

    from egopose.errors import InputError
    from egopose.infer import forecasters as FS

    monkeypatch.setitem(sys.modules, "egopose.models.forecaster", None)  # the policy's code is not installed
    assert "ours" not in FS.available_methods() and "hold" in FS.available_methods()
    with pytest.raises(InputError, match="not part of this egopose"):
        FS.load_method("ours", tmp_path)
    with pytest.raises(InputError, match="unknown forecasting method"):
        FS.load_method("nope")
    with pytest.raises(InputError, match="missing"):
        FS.load_method("erd", tmp_path / "none")


def test_hold_start_pose_repeats_the_start(humanoid):
    from egopose.infer.forecast import ForecastInput
    from egopose.infer.forecasters import HoldStartPose

    q0 = humanoid.model.qpos0.copy()
    out = HoldStartPose().forecast(ForecastInput(np.zeros((30, 128)), q0, np.zeros(humanoid.model.nv), 90))
    assert out.qpos.shape == (90, humanoid.nq) and (out.qpos == q0).all() and out.fell_at is None


def test_side_keypoints_of_a_window_use_its_frames_of_the_camera_path(humanoid, tmp_path):
    """E_key of a window starting at frame s projects through the side camera's poses s, s + 1, … ."""
    import json

    from egopose.eval.experiments import side_keypoints

    T = 40
    gt = fake_gt(humanoid.nq, T)
    pos = np.stack([np.array([0.04 * t, -4.0, 1.0]) for t in range(T)])  # a camera tracking the walker
    xmat = np.broadcast_to(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), (T, 3, 3)).copy()
    xmat[T // 2:, :, 0] *= -1  # a different camera orientation in the second half: offsets matter
    np.savez(tmp_path / "side_camera.npz", pos=pos, xmat=xmat)
    (tmp_path / "meta.json").write_text(json.dumps({"side": {"size": [160, 120], "focal_px": 100.0}}))
    full = side_keypoints(humanoid, gt, tmp_path)
    np.testing.assert_allclose(side_keypoints(humanoid, gt[15:30], tmp_path, 15), full[15:30])
    assert not np.allclose(side_keypoints(humanoid, gt[15:30], tmp_path, 0), full[15:30])


def test_non_finite_features_are_one_error_naming_the_take_and_frame(setup, monkeypatch):
    import egopose.models.estimator
    from egopose.errors import InputError

    ds, gt, est = setup
    psi = np.zeros((len(gt), 128), np.float32)
    psi[77, 3] = np.nan
    monkeypatch.setattr(egopose.models.estimator, "take_psi", lambda d, fam, take, enc: psi)
    with pytest.raises(InputError) as e:
        F.evaluate_take([Hold()], ds, "a", "lab", est, F.ForecastEvalConfig(start="truth"))
    assert e.value.frame == 77 and str(ds.video_dir("lab", "a")) in str(e.value)


def test_the_start_velocity_is_the_mean_over_the_last_frames(humanoid, monkeypatch):
    """estimate_past: qpos0 is the estimate's last frame, qvel0 its mean velocity over the last K frames (a hinge
    moving with constant acceleration: the finite difference over K frames, by hand), K clipped to the frames."""
    import egopose.infer.estimate
    from egopose.infer.forecasters import START_VELOCITY_FRAMES, estimate_past

    T = 10
    q = np.tile(humanoid.model.qpos0, (T, 1))
    q[:, 7] = 0.01 * np.arange(T) ** 2          # one hinge, accelerating
    q[:, 0] = 0.1 * np.arange(T) / 30.0          # the root moving at 0.1 m/s along x
    monkeypatch.setattr(egopose.infer.estimate, "simulate_estimate",
                        lambda m, z, phi, mode, **k: type("E", (), {"qpos": q[:len(z)]})())

    class Est:
        class regressor:
            @staticmethod
            def predict(psi):
                return np.zeros((len(psi), 3)), np.zeros((len(psi), 2))

    Est.humanoid = humanoid
    for k in (1, 3, 20):
        _, q0, v0 = estimate_past(Est(), np.zeros((T, 4)), velocity_frames=k)
        kk = min(k, T - 1)
        np.testing.assert_allclose(q0, q[-1])
        assert v0[6] == pytest.approx(30.0 * (q[-1, 7] - q[-1 - kk, 7]) / kk)
        assert v0[0] == pytest.approx(0.1)
    assert START_VELOCITY_FRAMES == 3
    with pytest.raises(ValueError, match="velocity_frames"):
        estimate_past(Est(), np.zeros((T, 4)), velocity_frames=0)
