"""PathPose (paper Sec. 4.2): the chain CRF's exact decoding, retrieval, selection, files and the shipped bank."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from egopose.errors import InputError
from egopose.models.pathpose import (BANK_FILE, CONFIG_FILE, PathPoseConfig, check_encoder, crf_decode, fit_bank,
                                     load_pathpose, motion_descriptors, path_energy, pose_part, save_pathpose,
                                     select_config, take_groups)
from egopose.sim.features import StateLayout

H = 3  # hinges of the toy states: S = 11 + 2H


def toy_take(rng, T: int, phase: float = 0.0, feat: int = 6):
    """ψ (T, feat) that encodes a smooth motion, and its states z (T, S)."""
    t = np.arange(T) / 30.0
    lay = StateLayout(H)
    z = np.zeros((T, lay.size))
    z[:, lay.root_height] = 0.9
    z[:, lay.root_quat] = [1.0, 0.0, 0.0, 0.0]
    z[:, lay.hinge_pos] = np.sin(2 * np.pi * 0.7 * t[:, None] + phase + np.arange(H))
    z[:, lay.root_linvel] = [1.0, 0.0, 0.0]
    psi = np.concatenate([np.cos(2 * np.pi * 0.7 * t[:, None] + phase + np.arange(feat // 2)),
                          np.sin(2 * np.pi * 0.7 * t[:, None] + phase + np.arange(feat - feat // 2))], 1)
    return psi + 0.01 * rng.standard_normal(psi.shape), z


def test_crf_decode_is_the_exact_minimum():
    rng = np.random.default_rng(0)
    T, K = 5, 3
    for _ in range(20):
        unary, pair = rng.random((T, K)), 3.0 * rng.random((T - 1, K, K))
        path = crf_decode(unary, pair)
        best = min(itertools.product(range(K), repeat=T), key=lambda p: path_energy(unary, pair, np.array(p)))
        assert path_energy(unary, pair, path) == pytest.approx(path_energy(unary, pair, np.array(best)))
        assert np.array_equal(crf_decode(unary, pair.__getitem__), path)  # the step-by-step form agrees
    # no pairwise term: each frame its own best label; one frame alone
    unary = rng.random((6, 4))
    assert np.array_equal(crf_decode(unary, np.zeros((5, 4, 4))), unary.argmin(1))
    assert crf_decode(unary[:1], np.zeros((0, 4, 4))).tolist() == [int(unary[0].argmin())]
    with pytest.raises(ValueError, match="pairwise must be"):
        crf_decode(unary, np.zeros((6, 4, 4)))


def test_descriptors_stack_offsets_and_repeat_the_edges():
    psi = np.arange(12, dtype=float).reshape(6, 2)
    d = motion_descriptors(psi, (-1, 0, 2))
    assert d.shape == (6, 6)
    assert d[0].tolist() == [0, 1, 0, 1, 4, 5]          # t − 1 clamps to 0
    assert d[5].tolist() == [8, 9, 10, 11, 10, 11]      # t + 2 clamps to the last frame
    z = np.zeros((2, StateLayout(H).size))
    z[:, StateLayout(H).hinge_pos] = 7.0
    assert pose_part(z).shape == (2, 4 + H) and np.all(pose_part(z)[:, 4:] == 7.0)


def test_a_training_take_retrieves_itself_frame_by_frame():
    rng = np.random.default_rng(1)
    seqs = [toy_take(rng, 90, 0.0), toy_take(rng, 120, 1.3), toy_take(rng, 60, 2.1)]
    bank = fit_bank(seqs, PathPoseConfig(offsets=(-2, 0, 2), pca_dim=8, candidates=5, smoothness=1.0))
    assert bank.desc.shape == (270, 8) and bank.states.shape == (270, StateLayout(H).size)
    assert bank.succ[89] == 89 and bank.succ[90] == 91 and bank.succ[-1] == 269  # a take's last frame: itself
    z, chosen = bank.predict(seqs[1][0])
    assert np.array_equal(chosen, np.arange(90, 210)) and np.array_equal(z, seqs[1][1])
    # λ = 0: every frame its nearest neighbour; the unaries are sorted and scaled
    idx, unary = bank.candidates(bank.describe(seqs[1][0]), 5)
    assert np.all(np.diff(unary, axis=1) >= 0) and np.all(unary[:, 0] < 1e-9)
    _, nearest = bank.predict(seqs[1][0], PathPoseConfig(offsets=(-2, 0, 2), pca_dim=8, candidates=5, smoothness=0.0))
    assert np.array_equal(nearest, idx[:, 0])
    # with that take masked out it must come from the others, and the CRF follows them for stretches
    mask = np.zeros(270, bool)
    mask[90:210] = True
    _, other = bank.predict(seqs[1][0], exclude=mask)
    assert not np.any((other >= 90) & (other < 210))
    assert np.mean(bank.succ[other[:-1]] == other[1:]) > 0.5


def test_selection_is_leave_people_out_and_picks_from_the_grid():
    rng = np.random.default_rng(2)
    seqs = [toy_take(rng, 80, p) for p in (0.0, 0.7, 1.4, 2.1)]
    people = ["a", "a", "b", "c"]
    groups = take_groups(["t0", "t1", "t2", "t3"], people)
    assert sorted(map(sorted, groups)) == [[0, 1], [2], [3]]  # a person's takes stay together
    assert take_groups(["t0", "t1"], ["a", "a"]) == [[0], [1]] and take_groups(["t0"], ["a"]) == []
    seen = []

    def frame_errors(i, z_hat):  # the held-out take's own states are the truth
        seen.append(i)
        return np.abs(pose_part(z_hat) - pose_part(seqs[i][1])).sum(1)

    cfg, table = select_config(seqs, people, ["t0", "t1", "t2", "t3"], frame_errors,
                               PathPoseConfig(offsets=(-2, 0, 2), pca_dim=6), candidates=(2, 8), smoothness=(0.0, 3.0))
    assert sorted(set(seen)) == [0, 1, 2, 3] and len(seen) == 4 * 4  # every take held out once, per (K, λ)
    assert len(table) == 4 and {(r["candidates"], r["smoothness"]) for r in table} == {(2, 0.0), (2, 3.0), (8, 0.0),
                                                                                        (8, 3.0)}
    best = min(table, key=lambda r: r["E_pose"])
    assert (cfg.candidates, cfg.smoothness) == (best["candidates"], best["smoothness"])
    assert all(np.isfinite(r["E_pose"]) and r["E_pose"] >= 0 for r in table)


def test_files_round_trip_and_bad_files_are_clear_errors(tmp_path):
    rng = np.random.default_rng(3)
    seqs = [toy_take(rng, 50, 0.0), toy_take(rng, 40, 1.0)]
    bank = fit_bank(seqs, PathPoseConfig(offsets=(0, 3), pca_dim=4, candidates=4, smoothness=2.0),
                    meta={"encoder_sha256": "ab" * 32, "training_takes": ["x", "y"]})
    save_pathpose(tmp_path / "pp", bank)
    back = load_pathpose(tmp_path / "pp")
    assert back.cfg == bank.cfg and back.meta["training_takes"] == ["x", "y"]
    assert np.array_equal(back.succ, bank.succ) and np.allclose(back.states, bank.states, atol=1e-6)
    assert np.array_equal(back.predict(seqs[0][0])[1], bank.predict(seqs[0][0])[1])
    save_pathpose(tmp_path / "pp2", back)  # float32 on disk: a second round trip is bit for bit
    assert (tmp_path / "pp2" / BANK_FILE).read_bytes() == (tmp_path / "pp" / BANK_FILE).read_bytes()
    check_encoder(back, "ab" * 32, tmp_path / "pp")
    with pytest.raises(InputError, match="egopose train pathpose"):
        check_encoder(back, "cd" * 32, tmp_path / "pp")

    data = (tmp_path / "pp" / BANK_FILE).read_bytes()
    (tmp_path / "pp" / BANK_FILE).write_bytes(data[:len(data) // 2])
    with pytest.raises(InputError, match=BANK_FILE):
        load_pathpose(tmp_path / "pp")
    meta = json.loads((tmp_path / "pp2" / CONFIG_FILE).read_text())
    (tmp_path / "pp2" / CONFIG_FILE).write_text(json.dumps({**meta, "format": "something-else"}))
    with pytest.raises(InputError, match="not a PathPose model"):
        load_pathpose(tmp_path / "pp2")
    with pytest.raises(InputError, match="missing"):
        load_pathpose(tmp_path / "nothing")


def test_the_shipped_bank_is_the_shipped_estimators_and_never_saw_the_test_person():
    from egopose.features.cnn import read_encoder_meta
    from egopose.pipelines.common import default_model_dir, default_pathpose_dir

    bank = load_pathpose(default_pathpose_dir())
    assert bank.meta["encoder_sha256"] == read_encoder_meta(default_model_dir() / "encoder")["weights_sha256"]
    held = bank.meta["held_out_subject"]
    assert held == "16" and bank.meta["training_takes"] and not any(t.startswith("cmu016") for t in
                                                                     bank.meta["training_takes"])
    grid = {(r["candidates"], r["smoothness"]) for r in bank.meta["validation"]}
    assert (bank.cfg.candidates, bank.cfg.smoothness) in grid
    assert len(bank.states) == len(bank.desc) == len(bank.succ)
