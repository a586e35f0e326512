"""The command line at its edges: outputs checked before any work, broken pipes, complete help, progress."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np
import pytest

from egopose.cli import build_parser, main
from egopose.pipelines import default_model_dir

MODEL = default_model_dir()


def _leaves(parser: argparse.ArgumentParser, prefix=()):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [(prefix, parser)]
    return [leaf for a in subs for name, p in a.choices.items() for leaf in _leaves(p, prefix + (name,))]


LEAVES = _leaves(build_parser())


def _no_work(monkeypatch):
    """Make every expensive first step fail loudly: a job that gets past its output check has started work."""
    import egopose.data.build
    import egopose.humanoid.model
    import egopose.infer.estimate
    import egopose.mocap.load
    import egopose.pipelines.common

    def boom(*a, **k):
        raise AssertionError("work started before the output path was checked")

    monkeypatch.setattr(egopose.infer.estimate.EstimationModel, "load", classmethod(boom))
    monkeypatch.setattr(egopose.pipelines.common, "open_dataset", boom)
    monkeypatch.setattr(egopose.data.build, "build_embedded", boom)
    monkeypatch.setattr(egopose.data.build, "build_dataset", boom)
    monkeypatch.setattr(egopose.mocap.load, "load_motions", boom)
    monkeypatch.setattr(egopose.humanoid.model.Humanoid, "load", classmethod(boom))


# ---- outputs are checked before any work ------------------------------------------------------------------
def test_estimate_into_an_existing_folder_stops_before_any_work(tmp_path, monkeypatch, capsys):
    _no_work(monkeypatch)
    video = tmp_path / "clip.npy"
    np.save(video, np.zeros((4, 16, 16, 3), np.uint8))
    assert main(["estimate", str(video), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"egopose: error: {tmp_path}: ") and "is a folder" in err and "--out" in err
    assert main(["estimate", str(video), "--out", str(tmp_path / "r.npz"), "--bvh", str(tmp_path)]) == 2
    assert "--bvh" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.npy"]


def test_humanoid_build_into_a_missing_folder_is_a_clear_error(tmp_path):
    out = tmp_path / "nonexistent" / "dir" / "x.xml"
    r = subprocess.run([sys.executable, "-m", "egopose", "humanoid", "build", "--bvh", str(tmp_path / "any.bvh"),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith(f"egopose: error: {out}: ") and str(out.parent) in r.stderr
    assert "does not exist" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "nonexistent").exists()


#: every command that writes a main output, with the least arguments it needs besides --out
OUTPUT_COMMANDS = {
    ("demo",): [], ("estimate",): ["VIDEO"], ("eval",): [], ("humanoid", "build"): ["--bvh", "IN"],
    ("mocap", "import"): ["IN"], ("mocap", "show"): ["IN"], ("data", "build"): [], ("video", "render"): ["IN"],
    ("video", "import"): ["IN"], ("video", "show"): ["IN"], ("features", "train-encoder"): ["IN"],
    ("train", "tracker"): [], ("train", "regressor"): [], ("train", "estimator"): [], ("train", "forecaster"): [],
    ("train", "forecast-baseline"): ["--method", "erd"], ("forecast",): ["VIDEO", "--at", "1"],
}


def test_every_command_with_an_output_takes_out():
    for cmd, p in LEAVES:
        flags = {s for a in p._actions for s in a.option_strings}
        if cmd in OUTPUT_COMMANDS:
            assert "--out" in flags, cmd
    assert set(OUTPUT_COMMANDS) <= {c for c, _ in LEAVES}


@pytest.mark.parametrize("cmd", sorted(OUTPUT_COMMANDS), ids=" ".join)
@pytest.mark.parametrize("where", ["missing-folder", "file-as-folder"])
def test_a_bad_output_path_stops_every_command_before_work(cmd, where, tmp_path, monkeypatch, capsys):
    _no_work(monkeypatch)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    parent = tmp_path / "missing" if where == "missing-folder" else blocker
    out = parent / "out.x"
    args = [str(tmp_path / "input") if a in ("IN", "VIDEO") else a for a in OUTPUT_COMMANDS[cmd]]
    assert main([*cmd, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    named = out.with_suffix(".mp4") if cmd == ("mocap", "show") else out  # it writes OUT.mp4 and OUT.png
    assert err.startswith(f"egopose: error: {named}: ") and str(parent) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_check_output_path(tmp_path):
    from egopose.errors import InputError
    from egopose.io import check_output_path

    f = tmp_path / "f.txt"
    assert check_output_path(f) == f and not f.exists()  # a new file in an existing folder: fine
    f.write_text("x")
    assert check_output_path(f) == f  # replacing a file: fine
    assert check_output_path(tmp_path, "dir") == tmp_path and check_output_path(tmp_path / "new", "dir")
    with pytest.raises(InputError, match="is a folder"):
        check_output_path(tmp_path)
    with pytest.raises(InputError, match="is a file"):
        check_output_path(f, "dir")
    with pytest.raises(InputError, match="not a folder"):
        check_output_path(f / "x.npz")
    with pytest.raises(InputError, match="does not exist") as e:
        check_output_path(tmp_path / "a" / "b.npz", what="--out")
    assert e.value.path == str(tmp_path / "a" / "b.npz") and "--out" in str(e.value)
    with pytest.raises(ValueError):
        check_output_path(f, "folder")


# ---- broken pipes ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("cmd", [["humanoid", "info"], ["--help"], ["data", "info", "--help"]])
def test_a_closed_pipe_ends_quietly(cmd):
    """``egopose humanoid info | head -1``: the reader is gone before the command writes."""
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-m", "egopose", *cmd], stdout=w, stderr=subprocess.PIPE, text=True,
                           timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 0 and p.stderr == ""


def test_head_of_humanoid_info():
    p = subprocess.run(f"{sys.executable} -m egopose humanoid info | head -1", shell=True, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.startswith("humanoid ") and len(p.stdout.splitlines()) == 1
    assert p.stderr == ""


# ---- help ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cmd", [c for c, _ in LEAVES] + [(), ("humanoid",), ("train",)], ids=" ".join)
def test_help_has_no_literal_percent_signs(cmd):
    r = subprocess.run([sys.executable, "-m", "egopose", *cmd, "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "%%" not in r.stdout


def test_every_positional_and_every_command_has_help():
    missing = []
    for cmd, p in LEAVES:
        for a in p._actions:
            if not a.option_strings and not a.help:
                missing.append(f"{' '.join(cmd)} {a.dest}")
    assert missing == []
    parser = build_parser()
    stack = [parser]
    while stack:
        for a in stack.pop()._actions:
            if isinstance(a, argparse._SubParsersAction):
                helped = {c.dest for c in a._choices_actions}
                assert helped == set(a.choices), set(a.choices) - helped
                stack += list(a.choices.values())


@pytest.mark.parametrize("cmd", [["train", "regressor"], ["train", "estimator"]])
def test_training_writes_to_out_and_the_old_model_flag_still_works(cmd, capsys):
    parser = build_parser()
    new = parser.parse_args([*cmd, "--out", "m"])
    assert new.out == "m"
    old = parser.parse_args([*cmd, "--model", "m"])
    assert old.out == "m" and "deprecated" in capsys.readouterr().err
    help_text = subprocess.run([sys.executable, "-m", "egopose", *cmd, "--help"], capture_output=True,
                               text=True).stdout
    assert "--out DIR" in help_text and "--model" not in help_text
    with pytest.raises(SystemExit) as e:
        parser.parse_args(cmd)
    assert e.value.code == 2 and "--out" in capsys.readouterr().err


# ---- progress ----------------------------------------------------------------------------------------------
def test_every_command_can_be_quiet():
    for cmd, p in LEAVES:
        quiet = [a for a in p._actions if "--quiet" in a.option_strings]
        assert quiet and quiet[0].default is False and quiet[0].help, cmd


@pytest.mark.skipif(not (MODEL / "policy").is_dir(), reason="no shipped estimation model")
@pytest.mark.parametrize("tty,quiet,bar", [(True, False, True), (True, True, False), (False, False, False)])
def test_estimate_shows_progress_on_a_terminal_unless_quiet(embedded_dataset, tmp_path, monkeypatch, capsys,
                                                            tty, quiet, bar):
    from egopose.video.render import render_dataset

    name = min(embedded_dataset.take_names, key=lambda n: embedded_dataset.entry(n)["num_frames"])
    take = render_dataset(embedded_dataset.path, "lab", seed=0, takes=[name], progress=False)[0]
    np.save(tmp_path / "clip.npy", np.load(take / "ego.npy")[:30])
    monkeypatch.setattr(sys.stderr, "isatty", lambda: tty)
    assert main(["estimate", str(tmp_path / "clip.npy"), "--out", str(tmp_path / "r.npz")]
                + (["--quiet"] if quiet else [])) == 0
    err = capsys.readouterr().err
    assert ("estimate:" in err and "29/29" in err) == bar, err
    assert ("flow:" in err) == bar


# ---- MuJoCo's messages ---------------------------------------------------------------------------------------
def test_a_model_mujoco_rejects_names_no_temporary_file(tmp_path, monkeypatch, capsys, bvh_dir):
    import egopose.humanoid.builder

    real = egopose.humanoid.builder.build_mjcf

    def broken(*a, **k):
        return real(*a, **k).replace('size="', 'size="0 ', 1)  # a geom size MuJoCo refuses

    monkeypatch.setattr(egopose.humanoid.builder, "build_mjcf", broken)
    out = tmp_path / "h.xml"
    assert main(["humanoid", "build", "--bvh", str(bvh_dir / "cmu_01_01.bvh"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert ".tmp" not in err and str(tmp_path) + os.sep + "." not in err
    assert err.startswith(f"egopose: error: {out}: ") and "MuJoCo" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, message", [
    (["train", "tracker", "--balance-people", "2"], "--balance-people: expected a number >= 0 and <= 1, got '2'"),
    (["train", "tracker", "--init-noise", "-0.1"], "--init-noise: expected a number >= 0, got '-0.1'"),
    (["train", "tracker", "--residual-force", "nan"], "--residual-force: expected a number >= 0"),
    (["train", "tracker", "--minutes", "0"], "--minutes: expected a number > 0"),
    (["train", "tracker", "--action-std", "x"], "--action-std: expected a number > 0, got 'x'"),
    (["train", "estimator", "--start-from-estimate", "1.5"], "--start-from-estimate: expected a number >= 0 and <= 1"),
])
def test_out_of_range_training_numbers_are_usage_errors(args, message, tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main([*args, "--out", str(out)])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
