"""The built wheel carries the pretrained models, and an install from it finds them outside the checkout."""

from __future__ import annotations

import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PRETRAINED = REPO / "egopose" / "pretrained"


def _model_files() -> list[str]:
    """Every file of the shipped models, as a path inside the package."""
    files = [p for p in PRETRAINED.rglob("*") if p.is_file() and "__pycache__" not in p.parts
             and p.suffix != ".py"]
    return sorted(str(p.relative_to(REPO)) for p in files)


def test_the_models_live_in_the_package():
    from egopose.pipelines import default_model_dir
    from egopose.pretrained import pretrained_dir

    assert pretrained_dir("estimator") == default_model_dir() == PRETRAINED / "estimator"
    for f in ("policy.safetensors", "value.safetensors", "normalizer.safetensors", "config.json"):
        assert (pretrained_dir("tracker") / f).is_file()
        assert (pretrained_dir("estimator") / "policy" / f).is_file()
    assert not (REPO / "models").exists()  # one place for the models


def test_wheel_ships_the_models_and_an_install_finds_them(tmp_path):
    # build from a copy of what a wheel is built from, so the checkout gets no build/ or egg-info
    src = tmp_path / "src"
    src.mkdir()
    for f in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(REPO / f, src / f)
    shutil.copytree(REPO / "egopose", src / "egopose", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(dist), str(src)], check=True, capture_output=True, text=True)
    (wheel,) = dist.glob("egopose-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    want = _model_files()
    assert len(want) > 20 and "egopose/pretrained/estimator/policy/policy.safetensors" in want
    assert [f for f in want if f not in names] == []

    # a fresh venv with the wheel installed; then the dependencies (torch, mujoco ...) are made visible from
    # this interpreter's site-packages through a .pth file (path lines only: an editable install of the
    # checkout there is not activated)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    (sp,) = (venv / "lib").glob("python*/site-packages")
    env = {"PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl", "HOME": str(tmp_path)}
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                    "--no-index", str(wheel)], check=True, capture_output=True, text=True, env=env)
    assert (sp / "egopose" / "pretrained" / "estimator" / "policy" / "policy.safetensors").is_file()
    (sp / "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    probe = tmp_path / "elsewhere"
    probe.mkdir()
    code = ("import egopose, sys\n"
            "from egopose.pretrained import pretrained_dir\n"
            "from egopose.pipelines import default_model_dir\n"
            "from egopose.infer.estimate import EstimationModel\n"
            "m = EstimationModel.load(default_model_dir())\n"
            "assert m.policy is not None and m.meta['held_out_subject']\n"
            "assert (pretrained_dir('tracker') / 'policy.safetensors').is_file()\n"
            "print(egopose.__file__)\n"
            "print(pretrained_dir('estimator'))\n")
    r = subprocess.run([str(py), "-c", code], cwd=probe, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    pkg, models = (Path(line) for line in r.stdout.split())
    assert pkg.is_relative_to(sp) and models.is_relative_to(sp), r.stdout  # the installed copy, not the checkout
    r = subprocess.run([str(venv / "bin" / "egopose"), "estimate", "--help"], cwd=probe, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0 and "pretrained" in r.stdout, r.stderr
