"""The main job, reduced: ``egopose demo`` on a fresh EGOPOSE_HOME."""

from __future__ import annotations

import os
import subprocess
import sys


def test_demo_runs_end_to_end(tmp_path):
    env = {**os.environ, "EGOPOSE_HOME": str(tmp_path / "home")}
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "egopose", "demo", "--out", str(out), "--frames", "20"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "subject" in r.stdout and "demo done" in r.stdout
    assert "| Ours |" in r.stdout and "| PoseReg |" in r.stdout and "| PathPose |" in r.stdout and "| VGAIL |" in r.stdout and "N_reset" in r.stdout
    names = sorted(p.name for p in out.iterdir())
    assert any(n.endswith(".mp4") for n in names) and any(n.endswith("_video.png") for n in names)
    assert any(n.endswith("_estimate.mp4") for n in names) and "estimation.md" in names
    rows = (out / "estimation.csv").read_text().splitlines()
    assert rows[0].startswith("protocol,method,E_pose") and len(rows) == 8  # Ours, PoseReg, PathPose, VGAIL, 3 ablations
    # the forecasting table: the shipped baselines and the zero-velocity reference on the held-out subject
    assert "| ERD |" in r.stdout and "| acLSTM |" in r.stdout and "| Hold start pose |" in r.stdout
    assert {"forecast.md", "forecast.csv", "forecast_horizons.md", "forecast_horizons.png"} <= set(names)
    assert any(n.endswith("_forecast.mp4") for n in names)
    rows = (out / "forecast.csv").read_text().splitlines()
    assert rows[0].startswith("protocol,method,E_pose,E_pose(3s)") and len(rows) >= 4
    video = tmp_path / "home" / "datasets" / "cmu-embedded" / "video"
    assert (video / "lab").is_dir() and (video / "wild").is_dir()
