"""PPO pieces by hand, the z-filter, and a tiny training run that survives a kill and resumes exactly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
from safetensors.numpy import load_file

from egopose.rl.normalizer import RunningNorm
from egopose.rl.ppo import gae


def test_gae_by_hand():
    g, lam = 0.9, 0.8
    r = np.array([1.0, 0.0, 2.0, 1.0])
    v = np.array([0.5, 0.4, 0.3, 0.2])
    nv = np.array([0.4, 0.3, 0.7, 0.6])  # step 1 ends an episode by truncation: its next value is the final obs'
    term = np.array([False, False, False, True])
    end = np.array([False, True, False, True])
    adv, ret = gae(r, v, nv, term, end, g, lam)
    d3 = 1.0 - 0.2                      # terminated: no bootstrap
    d2 = 2.0 + g * 0.7 - 0.3
    d1 = 0.0 + g * 0.3 - 0.4           # truncated: bootstrap, but the recursion stops
    d0 = 1.0 + g * 0.4 - 0.5
    expect = np.array([d0 + g * lam * d1, d1, d2 + g * lam * d3, d3])
    np.testing.assert_allclose(adv, expect)
    np.testing.assert_allclose(ret, expect + v)


def test_normalizer_merge_matches_full_batch():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, (1000, 4))
    n = RunningNorm(4)
    for chunk in np.array_split(x, 7):
        n.update(chunk)
    np.testing.assert_allclose(n.mean, x.mean(0), rtol=1e-6)
    np.testing.assert_allclose(n.var, x.var(0), rtol=1e-5)
    assert np.abs(n.normalize(x)).max() <= 5.0


def _train(out, data, iterations, extra=()):
    cmd = [sys.executable, "-m", "egopose", "train", "tracker", "--data", str(data), "--out", str(out),
           "--iterations", str(iterations), "--steps", "400", "--workers", "1", "--envs", "4", "--seed", "3", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_training_changes_params_and_resumes_after_kill(tmp_path, embedded_dataset):
    data = embedded_dataset.path
    straight = tmp_path / "straight"
    p = _train(straight, data, 3)
    assert p.wait(timeout=300) == 0, p.stderr.read()
    # the same run, killed after its first checkpoint, then resumed
    broken = tmp_path / "broken"
    p = _train(broken, data, 3)
    state = broken / "checkpoint" / "state.json"
    deadline = time.time() + 240
    while time.time() < deadline and not state.exists():
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    done = json.loads(state.read_text())["iteration"]
    assert done >= 1
    p = _train(broken, data, 3)
    assert p.wait(timeout=300) == 0, p.stderr.read()
    a = load_file(str(straight / "checkpoint" / "policy.safetensors"))
    b = load_file(str(broken / "checkpoint" / "policy.safetensors"))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # and training moved the weights away from their initialisation (same seed, same construction)
    import torch

    from egopose.rl.networks import GaussianPolicy

    torch.manual_seed(3)
    init = GaussianPolicy(230, 52).state_dict()
    assert json.loads((straight / "checkpoint" / "state.json").read_text())["iteration"] == 3
    log = (straight / "train_log.csv").read_text().splitlines()
    assert len(log) == 4 and "r_pose" in log[0]
    moved = [float(np.abs(a[k] - init[k].numpy()).max()) for k in a if k != "log_std"]
    assert min(moved) > 0 and max(moved) > 1e-4
