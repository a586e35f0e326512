"""Every command explains itself."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from egopose.cli import build_parser


def _commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command path of the parser, groups included: (), ("demo",), ("humanoid",), ("humanoid", "build"), ..."""
    out = [prefix]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _commands(sub, prefix + (name,))
    return out


COMMANDS = _commands(build_parser())


def test_the_command_list_is_complete():
    """The walk finds every command, the ones the old hand-written list skipped among them."""
    leaves = {c for c in COMMANDS if c and not any(o[:len(c)] == c and len(o) > len(c) for o in COMMANDS)}
    assert leaves == {("demo",), ("estimate",), ("eval",), ("humanoid", "build"), ("humanoid", "info"),
                      ("mocap", "import"), ("mocap", "show"), ("data", "build"), ("data", "info"),
                      ("video", "render"), ("video", "import"), ("video", "show"), ("features", "compute"),
                      ("features", "train-encoder"), ("train", "tracker"), ("train", "regressor"),
                      ("train", "guides"), ("train", "estimator"), ("train", "forecaster"), ("train", "forecast-baseline"), ("train", "pathpose"),
                          ("forecast",),
                      ("stream",), ("view",)}
    assert {(), ("humanoid",), ("mocap",), ("data",), ("video",), ("features",), ("train",)} <= set(COMMANDS)


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "egopose")
def test_help(cmd):
    r = subprocess.run([sys.executable, "-m", "egopose", *cmd, "--help"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: egopose" + "".join(f" {c}" for c in cmd)) and len(r.stdout) > 200
    assert r.stderr == ""


def test_unknown_command_fails():
    r = subprocess.run([sys.executable, "-m", "egopose", "nonsense"], capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
