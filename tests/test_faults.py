"""Faults as a user's machine makes them: a checkpoint save killed at each of its steps (injected, not timed),
full and read-only disks, damaged files the project wrote, the worker processes of a killed learner.

Killing at step k: every write step of a run (a file's bytes, half of them, a rename, a removal) goes through
:mod:`egopose.io`'s two primitives (``_write_file``, ``_commit``) or ``shutil.rmtree``; a recorder wraps them
and, just before each step (and after half a file's bytes), copies the run folder — the disk exactly as a
``kill -9`` at that step leaves it. Each copy is then resumed and must end like the uninterrupted run.
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from egopose.cli import main
from egopose.errors import InputError
from egopose.pipelines import default_model_dir

MODEL = default_model_dir()
#: the log's columns that measure time, not the run
TIMING = {"collect_s", "update_s", "samples_per_s"}
RUN_FILES = ("policy.safetensors", "value.safetensors", "optim.safetensors", "normalizer.safetensors")


@pytest.fixture
def one_thread():
    """Tiny networks train faster on one thread (the machine is shared); restored afterwards."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _cfg(ds, out, iterations=3):
    from egopose.rl.ppo import PPOConfig
    from egopose.rl.tracking import TRACKING_ENV
    from egopose.rl.trainer import PPOTrainConfig

    return PPOTrainConfig(dataset=str(ds.path), takes=("cmu047_test0", "cmu056_test0"), out=str(out),
                          iterations=iterations, steps_per_iter=120, num_workers=1, envs_per_worker=2, inline=True,
                          seed=5, env=TRACKING_ENV, ppo=dataclasses.replace(PPOConfig(), minibatch=60, epochs=2))


def _train(ds, out, iterations=3):
    from egopose.rl.trainer import Trainer

    return Trainer(_cfg(ds, out, iterations), progress=False).train()


def _log(out) -> list[dict]:
    with open(Path(out) / "train_log.csv", newline="") as f:
        return list(csv.DictReader(f))


def _same_run(got: Path, want: Path, where: str) -> None:
    """``got`` ended exactly as ``want``: bit-identical weights, optimiser, z-filter and state; one log row per
    iteration with the same numbers; nothing left of interrupted writes."""
    for f in RUN_FILES:
        assert (got / "checkpoint" / f).read_bytes() == (want / "checkpoint" / f).read_bytes(), f"{where}: {f}"
    assert json.loads((got / "checkpoint" / "state.json").read_text()) == \
        json.loads((want / "checkpoint" / "state.json").read_text()), where
    rows, ref = _log(got), _log(want)
    assert [r["iteration"] for r in rows] == [r["iteration"] for r in ref], where
    for a, b in zip(rows, ref):
        assert {k: v for k, v in a.items() if k not in TIMING} == {k: v for k, v in b.items() if k not in TIMING}, where
    assert (got / "checkpoint" / "train_log.csv").read_text() == (got / "train_log.csv").read_text(), where
    left = [p.name for p in got.iterdir() if p.name.startswith(".")]
    assert not left, f"{where}: left over {left}"


#: files also killed half-written (the others' partial temporary files are alike: a folder without state.json)
HALF_WRITTEN = ("policy.safetensors", "state.json", "train_log.csv")


class KillPoints:
    """Wraps the write primitives; before every write step under ``root`` (and after half of some files' bytes)
    copies ``root`` to ``snaps/<n>`` and records what the step was."""

    def __init__(self, root: Path, snaps: Path, monkeypatch, only=lambda i: True):
        import egopose.io as eio

        self.root, self.snaps, self.steps, self.only = root, snaps, [], only
        self.iteration = lambda: 0
        write, commit, rmtree = eio._write_file, eio._commit, shutil.rmtree
        self._copy = lambda dst: shutil.copytree(root, dst, symlinks=True)

        def w(path, data):
            if self._mine(path):
                self._kill_here(f"before writing {self._rel(path)}")
                if any(n in Path(path).name for n in HALF_WRITTEN):
                    write(path, data[:len(data) // 2])
                    self._kill_here(f"half of {self._rel(path)} written")
            write(path, data)

        def c(tmp, path):
            if self._mine(path):
                self._kill_here(f"before renaming {self._rel(tmp)} to {self._rel(path)}")
            commit(tmp, path)

        def r(path, *a, **k):
            if self._mine(path):
                self._kill_here(f"before removing {self._rel(path)}")
            rmtree(path, *a, **k)

        monkeypatch.setattr(eio, "_write_file", w)
        monkeypatch.setattr(eio, "_commit", c)
        monkeypatch.setattr(shutil, "rmtree", r)
        self.rmtree = rmtree

    def _mine(self, path) -> bool:
        return Path(path).resolve().is_relative_to(self.root.resolve())

    def _rel(self, path) -> str:
        return str(Path(path).resolve().relative_to(self.root.resolve()))

    def _kill_here(self, what: str) -> None:
        it = self.iteration()
        if self.only(it):
            dst = self.snaps / str(len(self.steps))
            self._copy(dst)
            self.steps.append((dst, f"iteration {it}: {what}"))


def test_a_save_killed_at_any_step_resumes_like_an_uninterrupted_run(embedded_dataset, tmp_path, monkeypatch,
                                                                      one_thread):
    """The log row and the checkpoint of an iteration land together; between the renames of a save (no
    ``checkpoint/``), after a finished temporary folder, after half a file: the resume takes the newest complete
    checkpoint, removes the leftovers, and ends with one row per iteration and bit-identical weights."""
    from egopose.rl.trainer import Trainer

    run, snaps = tmp_path / "run", tmp_path / "snaps"
    snaps.mkdir()
    trainer = Trainer(_cfg(embedded_dataset, run), progress=False)
    # every step of the saves of iterations 1 (no checkpoint before it) and 2 (one before it)
    kp = KillPoints(run, snaps, monkeypatch, only=lambda it: it in (1, 2))
    kp.iteration = lambda: trainer.iteration
    trainer.train()
    monkeypatch.undo()
    steps = kp.steps
    kinds = {s.split(": ")[1].split(" ")[0] for _, s in steps}
    assert {"before", "half"} <= kinds and any("to checkpoint" in s for _, s in steps)
    assert any(".checkpoint.old" in s for _, s in steps) and len(steps) > 35
    for snap, what in steps:
        _train(embedded_dataset, snap)
        _same_run(snap, run, what)
        shutil.rmtree(snap)


class Killed(BaseException):
    """A kill, in process: not an Exception, so nothing handles it."""


def test_a_kill_during_the_save_does_not_log_the_iteration_twice(embedded_dataset, tmp_path, monkeypatch, one_thread):
    """Killed as the save of iteration 2 starts: the old trainer had already appended row 2, and the resume
    (from iteration 1) logged it again (rows 1, 2, 2, 3)."""
    import egopose.rl.trainer as trainer_mod

    save = trainer_mod.save_checkpoint

    def killed_at_2(folder, *a, **k):
        if json.loads((Path(folder) / "checkpoint" / "state.json").read_text())["iteration"] == 1:
            raise Killed
        return save(folder, *a, **k)

    run = tmp_path / "run"
    _train(embedded_dataset, run, 1)
    monkeypatch.setattr(trainer_mod, "save_checkpoint", killed_at_2)
    with pytest.raises(Killed):
        _train(embedded_dataset, run, 3)
    monkeypatch.undo()
    _train(embedded_dataset, run, 3)
    assert [r["iteration"] for r in _log(run)] == ["1", "2", "3"]


def test_between_the_renames_of_a_save_the_resume_does_not_start_over(embedded_dataset, tmp_path, one_thread):
    """The disk a kill between the two renames of a save leaves: ``.checkpoint.old`` (iteration 1), the finished
    new checkpoint still as ``.checkpoint.*.tmp`` (iteration 2), no ``checkpoint/``, the log up to iteration 2 —
    and a partial temporary folder of an earlier kill. The old trainer started over from iteration 0 here
    (rows 1, 2, 1, 2, 3); the resume must end like the uninterrupted run."""
    full, one, run = tmp_path / "full", tmp_path / "one", tmp_path / "run"
    _train(embedded_dataset, full, 3)
    _train(embedded_dataset, one, 1)
    _train(embedded_dataset, run, 2)
    (run / "checkpoint").rename(run / ".checkpoint.k2j3h4.tmp")
    shutil.copytree(one / "checkpoint", run / ".checkpoint.old")
    (run / ".checkpoint.zzzzzz.tmp").mkdir()  # a save killed after its first bytes
    (run / ".checkpoint.zzzzzz.tmp" / "policy.safetensors").write_bytes(b"\0" * 10)
    _train(embedded_dataset, run, 3)
    for f in RUN_FILES:
        assert (run / "checkpoint" / f).read_bytes() == (full / "checkpoint" / f).read_bytes(), f
    assert [r["iteration"] for r in _log(run)] == ["1", "2", "3"]
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint", "tb", "train_log.csv"]


def test_an_old_checkpoint_without_its_log_repairs_a_cut_last_line(embedded_dataset, tmp_path, capsys, one_thread):
    """A checkpoint of an older version (no log inside): the run's CSV is the log; a last line cut by a kill is
    dropped (not appended to), a repeated iteration keeps its last row, rows past the checkpoint go."""
    full, run = tmp_path / "full", tmp_path / "run"
    _train(embedded_dataset, full, 3)
    _train(embedded_dataset, run, 2)
    (run / "checkpoint" / "train_log.csv").unlink(missing_ok=True)
    lines = (run / "train_log.csv").read_text().splitlines(keepends=True)
    (run / "train_log.csv").write_text(lines[0] + lines[1] + lines[1] + lines[2] + lines[2][:15])
    _train(embedded_dataset, run, 3)
    rows, ref = _log(run), _log(full)
    assert [r["iteration"] for r in rows] == ["1", "2", "3"]
    assert [r["reward"] for r in rows] == [r["reward"] for r in ref]
    assert "line 5 is damaged" in capsys.readouterr().err


def test_a_log_damaged_in_the_middle_is_refused(embedded_dataset, tmp_path, one_thread):
    from egopose.rl.trainer import Trainer

    run = tmp_path / "run"
    _train(embedded_dataset, run, 2)
    (run / "checkpoint" / "train_log.csv").unlink()
    lines = (run / "train_log.csv").read_text().splitlines(keepends=True)
    (run / "train_log.csv").write_text(lines[0] + lines[1][:10] + "\n" + lines[2])
    with pytest.raises(InputError, match=r"train_log.csv, line 2: damaged row"):
        Trainer(_cfg(embedded_dataset, run), progress=False)


def test_parse_log_rules():
    from egopose.rl.trainlog import parse_log, render_log

    text = render_log([{"iteration": 1, "r": 0.5}, {"iteration": 2, "r": 0.25}])
    assert parse_log(text, "x") == [{"iteration": "1", "r": "0.5"}, {"iteration": "2", "r": "0.25"}]
    notes = []
    assert len(parse_log(text[:-3], "x", notes=notes)) == 1 and "line 3" in notes[0]  # cut last line
    with pytest.raises(InputError, match="line 3"):
        parse_log(text[:-3], "x", repair=False)
    with pytest.raises(InputError, match="first column"):
        parse_log("a,b\r\n1,2\r\n", "x")
    assert parse_log("", "x") == []


# ---- damaged checkpoints -------------------------------------------------------------------------------------
def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[:len(data) // 3])
    elif how == "random":
        path.write_bytes(np.random.default_rng(0).bytes(len(data)))
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "flipped":  # one byte of the tensor data (the header stays valid)
        b = bytearray(data)
        b[-5] ^= 0xFF
        path.write_bytes(bytes(b))


@pytest.fixture(scope="module")
def two_iterations(embedded_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("faults") / "run"
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _train(embedded_dataset, out, 2)
    finally:
        torch.set_num_threads(n)
    return out


CHECKPOINT_DAMAGE = [(f, how) for f in RUN_FILES for how in ("truncated", "random", "flipped")] + [
    ("state.json", "truncated"), ("state.json", "random"), ("state.json", "empty"),
    ("state.json", {"iteration": "two"}), ("state.json", {"worker_rng": [{"env": 1, "act": 2}]}),
    ("state.json", {"torch_rng": [1, 2, 3]}), ("state.json", {"learner_rng": {"bit_generator": "PCG64"}}),
    ("train_log.csv", "truncated"),
    ("optim.safetensors", "legacy-partial"), ("policy.safetensors", "legacy-random")]


@pytest.mark.parametrize("name,how", CHECKPOINT_DAMAGE, ids=[f"{f}-{h if isinstance(h, str) else next(iter(h))}"
                                                             for f, h in CHECKPOINT_DAMAGE])
def test_a_damaged_checkpoint_is_one_message_naming_the_file(two_iterations, tmp_path, embedded_dataset, name, how):
    from egopose.rl.trainer import Trainer

    run = tmp_path / "run"
    shutil.copytree(two_iterations, run)
    ck = run / "checkpoint"
    if isinstance(how, dict):
        st = json.loads((ck / name).read_text())
        st.update(how)
        (ck / name).write_text(json.dumps(st))
    elif how.startswith("legacy-"):  # a checkpoint without checksums (an older version): the contents are checked
        st = json.loads((ck / "state.json").read_text())
        del st["sha256"]
        (ck / "state.json").write_text(json.dumps(st))
        if how == "legacy-partial":  # the moments of one parameter only
            from safetensors.torch import load_file, save_file

            save_file({k: v for k, v in load_file(str(ck / name)).items() if k.startswith("pi.0.")}, str(ck / name))
        else:
            _damage(ck / name, "random")
    else:
        _damage(ck / name, how)
    with pytest.raises(InputError) as e:
        Trainer(_cfg(embedded_dataset, run), progress=False)
    assert name in str(e.value) and "\n" not in str(e.value)


def test_a_damaged_checkpoint_exits_2_from_the_command_line(two_iterations, tmp_path, embedded_dataset, capsys):
    run = tmp_path / "run"
    shutil.copytree(two_iterations, run)
    _damage(run / "checkpoint" / "policy.safetensors", "truncated")
    assert main(["train", "tracker", "--data", str(embedded_dataset.path), "--out", str(run), "--iterations", "3",
                 "--steps", "120", "--workers", "1", "--envs", "2"]) == 2
    err = capsys.readouterr().err
    assert "policy.safetensors" in err and "Traceback" not in err and err.count("\n") == 1


def test_a_checkpoint_folder_with_a_file_missing_is_refused_not_restarted(two_iterations, tmp_path, embedded_dataset):
    from egopose.rl.trainer import Trainer

    run = tmp_path / "run"
    shutil.copytree(two_iterations, run)
    (run / "checkpoint" / "optim.safetensors").unlink()
    with pytest.raises(InputError, match="optim.safetensors: missing"):
        Trainer(_cfg(embedded_dataset, run), progress=False)


# ---- full and read-only disks ------------------------------------------------------------------------------------
def _fail_writes(monkeypatch, code: int, where=lambda p: True):
    """Every write step (a file's bytes, a rename) for which ``where(path)`` holds raises ``OSError(code)``."""
    import egopose.io as eio

    write, commit = eio._write_file, eio._commit

    def w(path, data):
        if where(str(path)):
            raise OSError(code, os.strerror(code), str(path))
        write(path, data)

    def c(tmp, path):
        if where(str(path)):
            raise OSError(code, os.strerror(code), str(tmp))
        commit(tmp, path)

    monkeypatch.setattr(eio, "_write_file", w)
    monkeypatch.setattr(eio, "_commit", c)


def _one_message(err: str, *words) -> None:
    """stderr holds one error line (progress bars and notes aside), no traceback, and it names ``words``."""
    errors = [x for x in err.replace("\r", "\n").split("\n") if "error" in x.lower()]
    assert "Traceback" not in err and len(errors) == 1 and errors[0].startswith("egopose: error:"), err
    for w in words:
        assert w in err, err


def test_a_full_disk_during_training_is_exit_2_and_one_message(embedded_dataset, tmp_path, monkeypatch, capsys,
                                                              one_thread):
    out = tmp_path / "run"
    _fail_writes(monkeypatch, errno.ENOSPC, lambda p: "checkpoint" in p)
    assert main(["train", "tracker", "--data", str(embedded_dataset.path), "--out", str(out), "--iterations", "2",
                 "--steps", "120", "--workers", "1", "--envs", "2"]) == 2
    _one_message(capsys.readouterr().err, str(out / "checkpoint"), "no space left", "errno 28")
    assert not (out / "checkpoint").exists() and not [p for p in out.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("code", [errno.EACCES, errno.EROFS, errno.ENOSPC])
def test_unwritable_outputs_are_refused_before_any_work(tmp_path, monkeypatch, capsys, code):
    """``eval``, ``demo``, ``estimate --bvh`` and ``train`` check where they will write first (a read-only folder,
    a read-only mount, a full disk), so a long job never fails at its end."""
    from egopose.infer.estimate import EstimationModel

    def no_work(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(EstimationModel, "load", no_work)
    ro = tmp_path / "ro"
    ro.mkdir()
    _fail_writes(monkeypatch, code, lambda p: p.startswith(str(ro)))
    ok = tmp_path / "ok"
    ok.mkdir()
    (ok / "frames.npy").write_bytes(b"")
    for argv, named in [(["eval", "--out", str(ro / "tables")], ro / "tables"),
                        (["demo", "--out", str(ro / "demo")], ro / "demo"),
                        (["estimate", str(ok / "frames.npy"), "--out", str(ok / "r.npz"), "--bvh", str(ro / "r.bvh")],
                         ro / "r.bvh"),
                        (["estimate", str(ok / "frames.npy"), "--out", str(ro / "r.npz")], ro / "r.npz"),
                        (["train", "tracker", "--out", str(ro / "run")], ro / "run")]:
        assert main(argv) == 2, argv
        _one_message(capsys.readouterr().err, str(named), "cannot write", f"errno {code}")
    assert sorted(p.name for p in ok.iterdir()) == ["frames.npy"] and not list(ro.iterdir())


@pytest.fixture(scope="module")
def mini_dataset(embedded_dataset, tmp_path_factory):
    """The embedded dataset with every take cut to 24 frames (same subjects and splits): evaluation in seconds."""
    src = embedded_dataset.path
    dst = tmp_path_factory.mktemp("mini") / "cmu"
    (dst / "takes").mkdir(parents=True)
    mf = json.loads((src / "manifest.json").read_text())
    for t in mf["takes"]:
        with np.load(src / t["file"]) as z:
            np.savez(dst / t["file"], **{k: z[k][:24] for k in z.files})
        t["num_frames"] = 24
    (dst / "manifest.json").write_text(json.dumps(mf))
    from egopose.data.dataset import Dataset

    return Dataset(dst)


@pytest.mark.skipif(not (MODEL / "policy").is_dir(), reason="no shipped estimation model")
def test_a_full_disk_during_eval_is_exit_2_and_one_message(mini_dataset, tmp_path, monkeypatch, capsys):
    out = tmp_path / "tables"
    _fail_writes(monkeypatch, errno.ENOSPC, lambda p: p.startswith(str(out)) and "egopose-probe" not in p)
    assert main(["eval", "--out", str(out), "--protocol", "cross-subject", "--data", str(mini_dataset.path),
                 "--frames", "12", "--no-ablation", "--model", str(MODEL)]) == 2
    _one_message(capsys.readouterr().err, str(out), "no space left")
    assert not out.exists() or not list(out.iterdir())


# ---- damaged model folders -----------------------------------------------------------------------------------------
def _edit_json(path: Path, **changes) -> None:
    d = json.loads(path.read_text())
    for k, v in changes.items():
        node, *rest = k.split("__")
        if rest:
            d[node][rest[0]] = v
        else:
            d[k] = v
    path.write_text(json.dumps(d))


MODEL_DAMAGE = {
    "policy-truncated": ("policy/policy.safetensors", lambda p: _damage(p, "truncated")),
    "value-random": ("policy/value.safetensors", lambda p: _damage(p, "random")),
    "normalizer-empty": ("policy/normalizer.safetensors", lambda p: _damage(p, "empty")),
    "policy-config-substeps": ("policy/config.json", lambda p: _edit_json(p, env__substeps=-3)),
    "policy-config-invalid": ("policy/config.json", lambda p: p.write_text("{\"env\": ")),
    "policy-state-invalid": ("policy/state.json", lambda p: p.write_text("[1, 2")),
    "regressor-truncated": ("regressor/regressor.safetensors", lambda p: _damage(p, "truncated")),
    "regressor-sizes": ("regressor/regressor.json", lambda p: _edit_json(p, model__hidden=[301, 200])),
    "regressor-values": ("regressor/regressor.json", lambda p: _edit_json(p, model__dropout="lots")),
    "regressor-huge": ("regressor/regressor.json", lambda p: _edit_json(p, model__hidden=[10 ** 7, 10 ** 7])),
    "encoder-config": ("encoder/encoder.json", lambda p: _edit_json(p, encoder__width=-4)),
    "model-json-invalid": ("model.json", lambda p: p.write_text("{\"dataset\": 3,")),
    "model-json-values": ("model.json", lambda p: _edit_json(p, training_takes=5)),
}


@pytest.fixture
def model_copy(tmp_path):
    dst = tmp_path / "model"
    shutil.copytree(MODEL, dst)
    return dst


@pytest.mark.skipif(not (MODEL / "policy").is_dir(), reason="no shipped estimation model")
@pytest.mark.parametrize("kind", sorted(MODEL_DAMAGE))
def test_a_damaged_model_folder_is_one_message_naming_the_file(model_copy, kind):
    from egopose.infer.estimate import EstimationModel

    rel, damage = MODEL_DAMAGE[kind]
    damage(model_copy / rel)
    with pytest.raises(InputError) as e:
        EstimationModel.load(model_copy)
    assert Path(rel).name in str(e.value) and "\n" not in str(e.value)


@pytest.mark.skipif(not (MODEL / "policy").is_dir(), reason="no shipped estimation model")
def test_model_json_that_does_not_fit_the_dataset_is_exit_2(model_copy, embedded_dataset, tmp_path, capsys):
    _edit_json(model_copy / "model.json", held_out_subject="99")
    assert main(["eval", "--out", str(tmp_path / "t"), "--model", str(model_copy), "--data",
                 str(embedded_dataset.path)]) == 2
    _one_message(capsys.readouterr().err, "model.json", "'99'")
    _edit_json(model_copy / "model.json", held_out_subject="16", training_takes=["cmu999_train0"],
               dataset=str(embedded_dataset.path))
    assert main(["train", "estimator", "--out", str(model_copy), "--iterations", "1", "--workers", "2"]) == 2
    _one_message(capsys.readouterr().err, "model.json", "cmu999_train0")


@pytest.mark.skipif(not (MODEL / "policy").is_dir(), reason="no shipped estimation model")
def test_the_policy_config_substeps_are_the_physics_of_the_estimate(model_copy):
    from egopose.infer.estimate import EstimationModel, estimate

    psi = np.random.default_rng(0).normal(size=(6, 128)).astype(np.float32)
    m = EstimationModel.load(model_copy)
    assert m.policy.env.substeps == 15
    a = estimate(m, psi=psi).qpos
    _edit_json(model_copy / "policy" / "config.json", env__substeps=5)
    b = estimate(EstimationModel.load(model_copy), psi=psi).qpos
    assert np.allclose(a[0], b[0]) and not np.allclose(a[1:], b[1:])


def test_a_damaged_feature_cache_is_recomputed(tmp_path):
    from egopose.features.flow import cached_array

    calls = []

    def compute():
        calls.append(1)
        return np.arange(12, dtype=np.float32).reshape(3, 4)

    out = tmp_path / "psi_x.npy"
    first = cached_array(out, "sha", compute)
    _damage(out, "truncated")
    np.testing.assert_array_equal(cached_array(out, "sha", compute), first)
    out.with_suffix(".json").write_text("[]")
    np.testing.assert_array_equal(cached_array(out, "sha", compute), first)
    assert len(calls) == 3 and np.array_equal(np.load(out), first)


def test_a_damaged_guides_file_is_one_message(tmp_path):
    from egopose.rl.guides import guide_dim, load_guides

    f = tmp_path / "guides_train.npz"
    np.savez(f, **{"obs/a": np.zeros((5, 3)), "base/a": np.zeros((4, 2))})
    with pytest.raises(InputError, match="base/a has shape"):
        load_guides(f, ["a"])
    with pytest.raises(InputError, match="no guides for b"):
        load_guides(f, ["b"])
    _damage(f, "truncated")
    with pytest.raises(InputError, match="guides_train.npz: not a readable .npz archive"):
        guide_dim(f)


def test_write_errors_name_the_output_not_the_temporary_folder(tmp_path, monkeypatch):
    from egopose.errors import OutputError
    from egopose.io import atomic_dir, write_json

    _fail_writes(monkeypatch, errno.ENOSPC, lambda p: "state" in p)
    with pytest.raises(OutputError) as e:
        with atomic_dir(tmp_path / "ck") as tmp:
            write_json(tmp / "state.json", {})
    assert e.value.path == str(tmp_path / "ck" / "state.json") and "no space left" in str(e.value)
    assert list(tmp_path.iterdir()) == []


# ---- videos under the size rule -------------------------------------------------------------------------------------
def _video(path: Path, size: tuple[int, int], n: int = 12) -> Path:
    """An mp4 of any size (4:4:4 chroma: no even-size rule)."""
    import imageio.v2 as imageio

    w, h = size
    with imageio.get_writer(path, format="FFMPEG", mode="I", fps=30, codec="libx264", pixelformat="yuv444p",
                            macro_block_size=1, ffmpeg_log_level="error") as wr:
        for i in range(n):
            wr.append_data(np.full((h, w, 3), 8 * i, np.uint8))
    return path


@pytest.mark.parametrize("size,ok", [((1, 1), False), ((15, 40), False), ((16, 16), True), ((40, 16), True)])
def test_one_size_rule_for_a_video_file_and_an_ego_npy(tmp_path, size, ok):
    """Frames under 16 px a side are refused by both input paths (before: an mp4 was upscaled to 128 px first
    and accepted, an ego.npy of the same size refused)."""
    from egopose.features.flow import check_frames
    from egopose.pipelines.common import read_frames

    w, h = size
    npy = tmp_path / "ego.npy"
    np.save(npy, np.full((12, h, w, 3), 7, np.uint8))
    for src in (npy, _video(tmp_path / "v.mp4", size)):
        if ok:
            check_frames(np.asarray(read_frames(src)), src)
        else:
            with pytest.raises(InputError, match="too small"):
                check_frames(np.asarray(read_frames(src)), src)


# ---- workers of a killed learner ----------------------------------------------------------------------------------
WORKER_SCRIPT = textwrap.dedent("""
    import sys

    from egopose.rl.tracking import TRACKING_ENV
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    cfg = PPOTrainConfig(dataset=sys.argv[1], takes=("cmu047_test0",), out=sys.argv[2], iterations=1000,
                         steps_per_iter=4000, num_workers=2, envs_per_worker=2, env=TRACKING_ENV)
    tr = Trainer(cfg, progress=False)
    print(" ".join(str(p.pid) for p in tr.pool.procs), flush=True)
    tr.train()
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead: its parent (the test's child, now gone) has not reaped it yet
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def test_workers_die_with_their_learner_quietly(embedded_dataset, tmp_path):
    """A learner killed with SIGKILL mid-collection: its worker processes exit within a second or two and
    write no traceback (before: they ran on, and wrote BrokenPipe/EOF tracebacks into the log)."""
    p = subprocess.Popen([sys.executable, "-c", WORKER_SCRIPT, str(embedded_dataset.path), str(tmp_path / "run")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    pids = [int(x) for x in p.stdout.readline().split()]
    assert len(pids) == 2, p.stderr.read()
    time.sleep(1.5)  # the workers are collecting
    p.send_signal(signal.SIGKILL)
    p.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(q) for q in pids):
        time.sleep(0.1)
    assert not any(_alive(q) for q in pids)
    err = p.stderr.read()  # returns once every writer (the workers too) has closed it
    assert "Traceback" not in err and "Error" not in err, err


def test_an_input_error_in_a_worker_reaches_the_learner_as_it_is(embedded_dataset, tmp_path):
    from egopose.rl.pool import ProcessPool
    from egopose.rl.rollout import WorkerSpec
    from egopose.rl.tracking import TRACKING_ENV

    bad = tmp_path / "guides.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    spec = WorkerSpec(str(embedded_dataset.path), ("cmu047_test0",), TRACKING_ENV, 1, guides=str(bad))
    with pytest.raises(InputError, match="guides.npz: not a readable .npz archive"):
        ProcessPool(spec, 1, 0)
