"""Every command explains itself."""

from __future__ import annotations

import subprocess
import sys

import pytest

COMMANDS = [[], ["demo"], ["humanoid"], ["humanoid", "build"], ["humanoid", "info"], ["mocap"], ["mocap", "import"],
            ["mocap", "show"], ["data"], ["data", "build"], ["data", "info"], ["video"], ["video", "render"],
            ["video", "import"], ["video", "show"], ["features"], ["features", "compute"],
            ["features", "train-encoder"], ["train"], ["train", "tracker"]]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "egopose")
def test_help(cmd):
    r = subprocess.run([sys.executable, "-m", "egopose", *cmd, "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    assert "usage: egopose" in r.stdout and len(r.stdout) > 200


def test_unknown_command_fails():
    r = subprocess.run([sys.executable, "-m", "egopose", "nonsense"], capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
