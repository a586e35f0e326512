"""The forecasting policy in the stream: the ψ context a request carries, the policy forecaster, the shipped model."""

from __future__ import annotations

import numpy as np
import pytest

from egopose.errors import InputError


class _Recorder:
    """A forecast worker that only records what it is handed."""

    def __init__(self):
        self.requests = []

    def submit(self, request) -> bool:
        self.requests.append(request)
        return True

    def poll(self):
        return []

    def close(self, wait=True):
        return []


def test_stream_requests_carry_the_last_30_psi_up_to_their_frame():
    from egopose.infer.estimate import EstimationModel
    from egopose.pipelines import default_model_dir
    from egopose.stream.estimator import StreamEstimator

    model = EstimationModel.load(default_model_dir())
    rec = _Recorder()
    st = StreamEstimator(model, lookahead=10, forecaster=None, worker=rec, forecast_every=9)
    psi = np.random.default_rng(0).standard_normal((60, model.encoder.config.feature_dim)).astype(np.float32)
    for p in psi:
        st.push_psi(p)
    st.finish()
    assert [r.frame for r in rec.requests] == [9, 18, 27, 36, 45, 54]
    for r in rec.requests:
        k = r.frame
        want = psi[max(0, k - 29):k + 1]
        np.testing.assert_array_equal(r.psi_context, want)
    assert len(rec.requests[-1].psi_context) == 30


def test_shipped_forecaster_loads_and_forecasts_a_held_out_window(embedded_dataset):
    from egopose.infer.forecast import ForecastInput
    from egopose.models.forecaster import load_forecaster
    from egopose.pretrained import pretrained_dir

    fc = load_forecaster(pretrained_dir("forecaster"))
    assert fc.name == "ours" and fc.meta["held_out_subject"] == "16"
    assert "cmu016" not in " ".join(fc.meta["training_takes"])
    rng = np.random.default_rng(0)
    ds = embedded_dataset
    t = ds.take(next(n for n in ds.take_names if ds.entry(n)["subject"] == "16"))
    q0, v0 = t.qpos[40], t.qvel[40]
    out = fc.forecast(ForecastInput(rng.standard_normal((30, 128)).astype(np.float32), q0, v0, horizon=20))
    assert out.qpos.shape == (20, q0.size) and np.isfinite(out.qpos).all()


def test_policy_forecaster_answers_stream_requests_and_checks_the_encoder(embedded_dataset):
    from egopose.stream.forecast import ForecastRequest, PolicyForecaster, make_forecaster

    t = embedded_dataset.take(embedded_dataset.take_names[0])

    class Model:  # the part of an estimation model the adapter reads
        class encoder:
            weights_sha256 = None

    pf = make_forecaster("policy", Model())
    assert isinstance(pf, PolicyForecaster) and pf.name == "policy"
    req = ForecastRequest(5, t.qpos[5], t.qvel[5], np.zeros(115), np.zeros(128), horizon=9,
                          psi_context=np.zeros((6, 128), np.float32))
    assert pf.forecast(req).shape == (9, t.qpos.shape[1])
    with pytest.raises(ValueError, match="psi_context"):
        pf.forecast(ForecastRequest(5, t.qpos[5], t.qvel[5], np.zeros(115), np.zeros(128), horizon=9))
    assert pf.encoder.weights_sha256 == pf.forecaster.meta["encoder_sha256"]  # its own, from its folder
    Model.encoder.weights_sha256 = "0" * 64
    assert PolicyForecaster(Model()).encoder.weights_sha256 == pf.encoder.weights_sha256  # not the estimator's


def test_a_forecaster_that_does_not_hold_its_encoder_must_match_the_estimators(tmp_path):
    """A model folder whose recorded encoder cannot be found falls back on the estimator's ψ only when the
    recorded weights are the estimator's; otherwise one clear error; an encoder found with other weights too."""
    import json
    import shutil

    from egopose.features.cnn import load_encoder
    from egopose.pretrained import pretrained_dir
    from egopose.stream.forecast import PolicyForecaster

    d = tmp_path / "fc"
    shutil.copytree(pretrained_dir("forecaster"), d)
    meta = json.loads((d / "model.json").read_text())
    sha = meta["encoder_sha256"]
    (d / "model.json").write_text(json.dumps({**meta, "encoder": "nowhere"}))

    class Model:
        encoder = load_encoder(pretrained_dir("forecast_encoder"))

    assert PolicyForecaster(Model(), d).encoder is Model.encoder  # the same weights: the estimator's ψ
    Model.encoder = type("E", (), {"weights_sha256": "0" * 64})()
    with pytest.raises(InputError, match=f"encoder {sha[:12]}.*000000000000"):
        PolicyForecaster(Model(), d)
    (d / "model.json").write_text(json.dumps({**meta, "encoder": str(pretrained_dir("forecast_encoder")),
                                              "encoder_sha256": "1" * 64}))
    with pytest.raises(InputError, match="model.json.*encoder 111111111111"):
        PolicyForecaster(Model(), d)
