"""The flow encoder trained end to end with F, and several seeded lab scenes per training take.

Tiny on purpose: the embedded dataset's takes cut to 40 frames, rendered at 32x32 (ego frames only) in two
lab scenes, a width-4 encoder, a few steps.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from egopose.cli import main
from egopose.data.dataset import Dataset, scene_family
from egopose.data.protocols import eval_set, training_takes, video_pool
from egopose.errors import InputError
from egopose.features.cache import features_for_take, psi_key
from egopose.features.cnn import EncoderConfig, load_encoder, save_encoder
from egopose.features.flow import FlowConfig, flow_path
from egopose.models.end_to_end import EndToEndConfig, predict, scratch_encoder, train_end_to_end
from egopose.models.regressor import RegressorConfig, RegressorTrainConfig, load_regressor

FRAMES = 40
TINY = EncoderConfig(width=4)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def short_ds(embedded_dataset, tmp_path_factory):
    """The embedded dataset with every take cut to its first 40 frames."""
    out = tmp_path_factory.mktemp("e2e") / "short"
    (out / "takes").mkdir(parents=True)
    man = json.loads((embedded_dataset.path / "manifest.json").read_text())
    for t in man["takes"]:
        with np.load(embedded_dataset.path / t["file"]) as z:
            np.savez(out / t["file"], **{k: z[k][:FRAMES] for k in z.files})
        t["num_frames"] = FRAMES
        t["segments"] = [s for s in t["segments"] if s["start"] < FRAMES]
    (out / "manifest.json").write_text(json.dumps(man))
    return Dataset(out)


@pytest.fixture(scope="module")
def videos(short_ds):
    """Every take in two lab scenes, 32x32, with its flow cached (no ψ: no encoder needed)."""
    assert main(["video", "render", str(short_ds.path), "--family", "lab", "--scenes", "2", "--size", "32x32",
                 "--ego-only"]) == 0
    assert main(["features", "compute", str(short_ds.path), "--family", "lab", "--scenes", "2", "--flow-only"]) == 0
    return short_ds


@pytest.fixture(scope="module")
def tiny_encoder(videos, tmp_path_factory):
    """A width-4 encoder pretext-trained for one epoch (the 'motion-pretext weights' of the tests)."""
    out = tmp_path_factory.mktemp("enc") / "encoder"
    assert main(["features", "train-encoder", str(videos.path), "--out", str(out), "--width", "4", "--epochs", "1",
                 "--samples", "16", "--held-out", "16", "--scenes", "2"]) == 0
    return out


def test_train_encoder_leaves_out_more_people(videos, tiny_encoder, tmp_path):
    """--leave-out drops those people's takes from the pretext training (and their test takes from its
    validation), next to --held-out's person."""
    from egopose.data.protocols import training_takes

    out = tmp_path / "enc"
    assert main(["features", "train-encoder", str(videos.path), "--out", str(out), "--width", "4", "--epochs", "1",
                 "--samples", "16", "--held-out", "16", "--leave-out", "47", "--scenes", "2"]) == 0
    both = json.loads((out / "encoder.json").read_text())["takes"]
    one = json.loads((tiny_encoder / "encoder.json").read_text())["takes"]
    expect = [n for n in training_takes(videos, "16") if videos.entry(n)["subject"] != "47"]
    assert both["train"] == 2 * len(expect) < one["train"]       # two scenes per take
    assert both["test"] < one["test"]


# ---- end-to-end training on synthetic flow -------------------------------------------------------------
def _synthetic(n: int = 2, T: int = 24, size: int = 32, seed: int = 0):
    """Flow fields of random constant motion per frame; the state is that motion (learnable from flow)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        uv = rng.standard_normal((T, 2))
        flow = np.broadcast_to(uv[:, None, None, :], (T, size, size, 2)) + 0.1 * rng.standard_normal((T, size, size, 2))
        out.append((flow.astype(np.float16), np.concatenate([uv, -uv, uv ** 2], axis=1)))
    return out


def test_end_to_end_moves_the_encoder_and_lowers_the_loss():
    clips = _synthetic()
    start = scratch_encoder(TINY, seed=3)
    before = {k: v.clone() for k, v in start.encoder.state_dict().items()}
    cfg = RegressorTrainConfig(steps=12, window=24, pad=0, batch=2, lr=3e-3, input_noise=0.0)
    enc, reg = train_end_to_end(clips, start, cfg, EndToEndConfig(encoder_lr=3e-3, eval_every=1),
                                RegressorConfig(feature_dim=128, state_dim=6, dropout=0.0), val=clips[:1])
    losses = [r["loss"] for r in reg.history if "loss" in r]
    assert len(losses) == 12 and np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])
    changed = [k for k, v in enc.encoder.state_dict().items() if v.dtype.is_floating_point
               and not torch.equal(v, before[k])]
    assert any(k.startswith("stem.0") for k in changed) and any(k.startswith("fc.") for k in changed)
    for k, v in start.encoder.state_dict().items():  # the starting encoder is left as it was
        assert torch.equal(v, before[k]), k
    z, phi = predict(enc, reg, clips[0][0])
    assert z.shape == (24, 6) and phi.shape == (24, 128)
    assert reg.history[-1]["best_step"] >= 1  # the validation picked a step


def test_end_to_end_is_deterministic_for_a_seed():
    clips = _synthetic(1, T=12, size=16)
    cfg = RegressorTrainConfig(steps=2, window=8, pad=2, batch=2)
    a = train_end_to_end(clips, scratch_encoder(TINY), cfg)[1]
    b = train_end_to_end(clips, scratch_encoder(TINY), cfg)[1]
    for (ka, va), (kb, vb) in zip(a.net.state_dict().items(), b.net.state_dict().items()):
        assert torch.equal(va, vb), ka


# ---- several scenes per take, and the pool training reads ------------------------------------------------
def test_scene_folders_and_the_training_pool(short_ds):
    assert [scene_family("lab", k) for k in range(3)] == ["lab", "lab-1", "lab-2"]
    train = training_takes(short_ds)
    test = list(eval_set(short_ds, "single-subject").takes)
    pool = video_pool(short_ds, train, test, scenes=3)
    for n in train:  # every scene of a training take
        assert pool[n] == [short_ds.video_root / f / n for f in ("lab", "lab-1", "lab-2")]
    for n in test:  # only the original scene of a test (validation) take
        assert pool[n] == [short_ds.video_dir("lab", n)]
    for proto in ("single-subject", "cross-subject", "wild"):  # the protocols score scene 0 only
        assert eval_set(short_ds, proto).family in ("lab", "wild")
    with pytest.raises(InputError, match="both a training and a test take"):
        video_pool(short_ds, train, train[:1])
    with pytest.raises(InputError, match="at least 1"):
        video_pool(short_ds, train, scenes=0)


def test_pretext_encoder_pools_the_scenes_of_train_takes_only(videos, tiny_encoder):
    meta = json.loads((tiny_encoder / "encoder.json").read_text())
    train = training_takes(videos, "16")
    test = [n for n in eval_set(videos, "single-subject", "16").takes]
    assert meta["scenes"] == 2 and meta["takes"] == {"train": 2 * len(train), "test": len(test)}


@pytest.mark.parametrize("argv", [["video", "render", "DATA", "--scenes", "0"],
                                  ["train", "regressor", "--data", "DATA", "--out", "OUT", "--scenes", "0"],
                                  ["features", "compute", "DATA", "--scenes", "0", "--flow-only"]])
def test_zero_scenes_is_one_clear_error(short_ds, tmp_path, capsys, argv):
    argv = [str(short_ds.path) if a == "DATA" else str(tmp_path / "m") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--scenes must be at least 1" in err and "Traceback" not in err
    assert not (tmp_path / "m").exists()


# ---- the estimation model folder, end to end -------------------------------------------------------------
E2E_ARGS = ["--steps", "3", "--window", "8", "--batch", "2", "--eval-every", "1", "--val-frames", "64",
            "--scenes", "2"]


def test_train_regressor_end_to_end_saves_a_pair_the_system_loads(videos, tiny_encoder, tmp_path):
    from egopose.infer.estimate import EstimationModel

    ds = videos
    model = tmp_path / "model"
    assert main(["train", "regressor", "--data", str(ds.path), "--out", str(model), "--finetune-encoder",
                 "--encoder", str(tiny_encoder), *E2E_ARGS]) == 0
    start, new = load_encoder(tiny_encoder), load_encoder(model / "encoder")
    assert new.config == start.config and new.flow == start.flow
    assert new.weights_sha256 != start.weights_sha256
    assert not torch.equal(new.encoder.stem[0].weight, start.encoder.stem[0].weight)  # the CNN was trained
    meta = json.loads((model / "model.json").read_text())
    takes = training_takes(ds)
    assert meta["scenes"] == 2 and meta["training_takes"] == takes
    assert meta["regressor"]["end_to_end"]["start"] == str(tiny_encoder)
    assert meta["regressor"]["end_to_end"]["start_sha256"] == start.weights_sha256
    with np.load(model / "guides_train.npz") as g:
        assert g[f"obs/{takes[0]}"].shape == (FRAMES, 115 + 128)
    m = EstimationModel.load(model, require_policy=False)  # what estimation loads
    d = ds.video_dir("lab", takes[0])
    old_psi = features_for_take(d, start)
    psi = features_for_take(d, m.encoder)  # a new encoder: a new ψ cache beside the old one
    assert psi_key(new.flow, new) != psi_key(start.flow, start)
    assert (d / f"psi_{psi_key(new.flow, new)}.npy").exists() and not np.allclose(psi, old_psi)
    z, phi = m.regressor.predict(psi)
    assert z.shape == (FRAMES, 115) and phi.shape == (FRAMES, 128)
    z2, _ = predict(m.encoder, load_regressor(model / "regressor"), np.load(flow_path(d, FlowConfig())))
    np.testing.assert_allclose(z2, z, rtol=1e-4, atol=1e-4)  # cached ψ and the pair on the flow agree


def test_train_regressor_from_a_scratch_encoder(videos, tmp_path):
    model = tmp_path / "model"
    assert main(["train", "regressor", "--data", str(videos.path), "--out", str(model), "--scratch-encoder",
                 "--encoder-width", "4", *E2E_ARGS]) == 0
    enc = load_encoder(model / "encoder")
    assert enc.config.width == 4 and json.loads((model / "encoder" / "encoder.json").read_text())[
        "end_to_end"]["start"] == "scratch"
    assert load_regressor(model / "regressor").net.cfg.feature_dim == 128


def test_missing_flow_cache_is_one_clear_error(videos, tiny_encoder, tmp_path, capsys):
    take = training_takes(videos)[1]
    f = flow_path(videos.video_dir("lab-1", take), FlowConfig())
    moved = tmp_path / "flow.npy"
    shutil.move(f, moved)
    try:
        assert main(["train", "regressor", "--data", str(videos.path), "--out", str(tmp_path / "m"),
                     "--finetune-encoder", "--encoder", str(tiny_encoder), *E2E_ARGS]) == 2
    finally:
        shutil.move(moved, f)
    err = capsys.readouterr().err
    assert str(f) in err and "features compute" in err and "Traceback" not in err
    assert not (tmp_path / "m").exists()
    assert main(["train", "regressor", "--data", str(videos.path), "--out", str(tmp_path / "m"),
                 "--finetune-encoder", "--encoder", str(tiny_encoder), *E2E_ARGS[:-1], "3"]) == 2
    assert "lab-2" in capsys.readouterr().err  # a scene that was never rendered is named too


def test_scratch_and_finetune_together_is_refused(videos, tmp_path, capsys):
    assert main(["train", "regressor", "--data", str(videos.path), "--out", str(tmp_path / "m"),
                 "--finetune-encoder", "--scratch-encoder"]) == 2
    assert "give one of them" in capsys.readouterr().err


def test_train_guides_by_person_replaces_only_the_guides(videos, tiny_encoder, tmp_path, capsys):
    """``train guides --by person``: every training take's guide from an F that never saw its person, F and the
    encoder untouched, deterministic, recorded in model.json; an end-to-end model is refused untouched."""
    model = tmp_path / "model"
    args = ["--steps", "3", "--window", "8", "--batch", "2", "--scenes", "2"]
    assert main(["train", "regressor", "--data", str(videos.path), "--out", str(model), "--encoder",
                 str(tiny_encoder), *args]) == 0
    before = {f: (model / f).read_bytes() for f in ("regressor/regressor.safetensors", "encoder/encoder.safetensors")}
    with np.load(model / "guides_train.npz") as g:
        old = {k: g[k] for k in g.files}
    capsys.readouterr()
    assert main(["train", "guides", "--out", str(model), "--by", "person", "-q"]) == 0
    assert "never saw its person (4 folds of" in capsys.readouterr().out
    assert all((model / f).read_bytes() == b for f, b in before.items())
    with np.load(model / "guides_train.npz") as g:
        new = {k: g[k] for k in g.files}
    assert new.keys() == old.keys()
    assert all(new[k].shape == old[k].shape for k in new) and not all(np.allclose(new[k], old[k]) for k in new)
    rec = json.loads((model / "model.json").read_text())["guides"]
    assert rec["by"] == "person" and rec["groups"] == ["47", "56", "69", "77"]
    assert rec["steps"] == load_regressor(model / "regressor").train.steps
    assert rec["replaced_mse_standardised"]["all"] > 0 and rec["mse_standardised"]["pose"] > 0
    first = (model / "guides_train.npz").read_bytes()
    assert main(["train", "guides", "--out", str(model), "-q"]) == 0
    assert (model / "guides_train.npz").read_bytes() == first  # the same folds, seeds and steps: the same guides
    assert main(["train", "guides", "--out", str(model), "--by", "piece", "--align-context", "-q"]) == 0
    rec = json.loads((model / "model.json").read_text())["guides"]
    assert rec["by"] == "piece" and rec["align_context"] and rec["folds"] == 3 and "groups" not in rec
    with np.load(model / "guides_train.npz") as g:
        assert all(g[k].shape == old[k].shape and np.isfinite(g[k]).all() for k in old)

    e2e = tmp_path / "e2e"
    assert main(["train", "regressor", "--data", str(videos.path), "--out", str(e2e), "--finetune-encoder",
                 "--encoder", str(tiny_encoder), *E2E_ARGS]) == 0
    kept = (e2e / "guides_train.npz").read_bytes()
    capsys.readouterr()
    assert main(["train", "guides", "--out", str(e2e)]) == 2
    err = capsys.readouterr().err
    assert "regressor.json" in err and "end to end" in err and "Traceback" not in err
    assert (e2e / "guides_train.npz").read_bytes() == kept
