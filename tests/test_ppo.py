"""PPO pieces by hand, the z-filter, and a tiny training run that survives a kill and resumes exactly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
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


def test_policy_smoothness_loss_by_hand():
    import torch

    from egopose.rl.ppo import policy_smoothness_loss

    mean = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    nxt = torch.tensor([[1.0, 0.0], [1.0, 3.0]])      # row 1 ends its episode: not counted
    pert = torch.tensor([[0.0, 2.0], [1.0, 1.0]])
    got = policy_smoothness_loss(mean, nxt, torch.tensor([True, False]), pert, lam_t=0.5, lam_s=0.25)
    assert float(got) == 0.5 * 1.0 + 0.25 * (4.0 + 0.0) / 2


def test_gae_of_envs_side_by_side_is_gae_of_each():
    rng = np.random.default_rng(1)
    T, n = 50, 4
    r, v, nv = rng.normal(size=(T, n)), rng.normal(size=(T, n)), rng.normal(size=(T, n))
    term = rng.random((T, n)) < 0.1
    end = term | (rng.random((T, n)) < 0.1)
    end[-1] = True
    adv, ret = gae(r, v, nv, term, end, 0.95, 0.9)
    for i in range(n):
        a, b = gae(r[:, i], v[:, i], nv[:, i], term[:, i], end[:, i], 0.95, 0.9)
        np.testing.assert_array_equal(adv[:, i], a)
        np.testing.assert_array_equal(ret[:, i], b)


def test_rollout_next_observation_is_the_same_envs_next_step(embedded_dataset):
    from egopose.rl.normalizer import RunningNorm
    from egopose.rl.rollout import RolloutWorker, WorkerSpec, next_observations
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    cfg = PPOTrainConfig(dataset=str(embedded_dataset.path), takes=tuple(embedded_dataset.take_names[:2]), out="unused",
                      num_workers=1, envs_per_worker=3, inline=True)
    w = RolloutWorker(WorkerSpec(cfg.dataset, cfg.takes, cfg.env, 3), seed=0)
    b = w.collect(Trainer(cfg, progress=False).params(), 60, 0.95, 0.95)
    n = 3
    nxt = np.flatnonzero(b["has_next"])
    assert len(nxt) > 0 and not b["has_next"][-n:].any()  # the iteration's last step has no next
    obs_next = next_observations(b)
    assert obs_next.shape == b["obs"].shape and obs_next.dtype == b["obs"].dtype and not obs_next[-n:].any()
    np.testing.assert_array_equal(obs_next[nxt], b["obs"][nxt + n])
    # the z-filter's moments stand for the raw observations: 60 samples of 3 envs
    mean, var, count = b["obs_moments"]
    assert count == 60 and mean.shape == var.shape == (b["obs"].shape[1],) and (var >= 0).all()
    z = RunningNorm(mean.size)
    z.merge(mean, var, count)
    assert np.isfinite(z.normalize(mean[None])).all()


def test_smoothness_term_makes_the_policy_mean_smoother():
    import torch

    from egopose.rl.networks import GaussianPolicy, ValueNet
    from egopose.rl.ppo import PPOConfig, ppo_update

    def change(policy, obs, obs_next):
        with torch.no_grad():
            return float((policy(obs) - policy(obs_next)).pow(2).sum(-1).mean())

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(512, 6)).astype(np.float32)
    batch = {"obs": obs, "obs_next": rng.normal(size=(512, 6)).astype(np.float32), "has_next": np.ones(512, bool),
             "act": rng.normal(size=(512, 3)).astype(np.float32), "logp": np.zeros(512), "adv": rng.normal(size=512),
             "ret": np.zeros(512)}
    after = {}
    for lam in (0.0, 10.0):
        torch.manual_seed(0)
        pi, v = GaussianPolicy(6, 3), ValueNet(6)
        pi.net[-1].weight.data.mul_(10.0)  # start from a mean that changes between the two states
        before = change(pi, torch.as_tensor(obs), torch.as_tensor(batch["obs_next"]))
        stats = ppo_update(pi, v, torch.optim.Adam(pi.parameters(), 1e-3), torch.optim.Adam(v.parameters(), 1e-3),
                           batch, PPOConfig(epochs=5, minibatch=128, smooth_temporal=lam), np.random.default_rng(0))
        assert abs(stats["action_change"] - before) < 1e-5  # logged for the policy that collected the batch
        after[lam] = change(pi, torch.as_tensor(obs), torch.as_tensor(batch["obs_next"]))
    assert after[10.0] < 0.5 * after[0.0]


def test_train_log_gains_new_columns_without_shifting_old_rows(tmp_path):
    import csv

    from egopose.rl.trainlog import append_log_row

    log = tmp_path / "train_log.csv"
    append_log_row(log, {"iteration": 1, "reward": 0.5})
    append_log_row(log, {"iteration": 2, "reward": 0.6})
    append_log_row(log, {"iteration": 3, "reward": 0.7, "action_change": 4.5})  # a newer version's columns
    rows = list(csv.DictReader(log.open()))
    assert [r["iteration"] for r in rows] == ["1", "2", "3"]
    assert [r["reward"] for r in rows] == ["0.5", "0.6", "0.7"]
    assert [r["action_change"] for r in rows] == ["", "", "4.5"]


def test_training_stages_continue_each_others_sample_count(tmp_path):
    from egopose.rl.trainlog import append_log_row
    from egopose.viz.training_curve import concat_stages, plot_training_curve

    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for i in (1, 2):
        append_log_row(a, {"iteration": i, "samples": 100 * i, "reward": 0.1, "episode_len": 5})
    for i in (1, 2, 3):
        append_log_row(b, {"iteration": i, "samples": 50 * i, "reward": 0.2, "episode_len": 6, "action_change": 1.0})
    rows, bounds = concat_stages([(a, "one"), (b, "two")])
    assert [r["samples"] for r in rows] == [100.0, 200.0, 250.0, 300.0, 350.0]
    assert bounds == [(0.0, "one"), (200.0, "two")]
    png = plot_training_curve([(a, "one"), (b, "two")], tmp_path / "c.png", "t")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from egopose.viz.training_curve import HEALTH_PANELS, plot_ppo_runs

    panels = (("episode_len", "length"),) + HEALTH_PANELS[1:]
    png = plot_ppo_runs({"a": a, "b": b}, tmp_path / "runs.png", "t", panels=panels)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not list(tmp_path.glob("*.tmp*"))


def test_action_magnitude_loss_by_hand_and_it_shrinks_the_mean():
    import torch

    from egopose.rl.networks import GaussianPolicy, ValueNet
    from egopose.rl.ppo import PPOConfig, action_magnitude_loss, ppo_update

    got = action_magnitude_loss(torch.tensor([[1.0, 2.0], [0.0, 3.0]]), lam=0.5)
    assert float(got) == 0.5 * (5.0 + 9.0) / 2

    rng = np.random.default_rng(1)
    obs = rng.normal(size=(512, 6)).astype(np.float32)
    batch = {"obs": obs, "act": rng.normal(size=(512, 3)).astype(np.float32), "logp": np.zeros(512),
             "adv": rng.normal(size=512), "ret": np.zeros(512)}
    size = {}
    for lam in (0.0, 10.0):
        torch.manual_seed(0)
        pi, v = GaussianPolicy(6, 3), ValueNet(6)
        pi.net[-1].bias.data[:] = 1.0  # a mean far from zero
        stats = ppo_update(pi, v, torch.optim.Adam(pi.parameters(), 1e-3), torch.optim.Adam(v.parameters(), 1e-3),
                           batch, PPOConfig(epochs=5, minibatch=128, action_l2=lam), np.random.default_rng(0))
        with torch.no_grad():
            size[lam] = float(pi(torch.as_tensor(obs)).pow(2).sum(-1).mean())
        assert stats["action_l2"] > 0  # logged either way
    assert size[10.0] < 0.5 * size[0.0]


def _overlap_trainer(data, **kw):
    from egopose.rl.ppo import PPOConfig
    from egopose.rl.trainer import PPOTrainConfig, Trainer

    cfg = PPOTrainConfig(dataset=str(data.path), takes=tuple(data.take_names[:2]), out=kw.pop("out", "unused"),
                         num_workers=1, envs_per_worker=3, inline=True, steps_per_iter=60, seed=1,
                         ppo=PPOConfig(epochs=2, minibatch=32, policy_lr=1e-3), **kw)
    return Trainer(cfg, progress=False)


def _same_params(a, b) -> bool:
    from egopose.rl.checkpoint import params_tensors

    x, y = params_tensors(a), params_tensors(b)
    return x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)


def test_overlap_collects_each_batch_with_the_previous_iterations_parameters(embedded_dataset):
    from egopose.rl.rollout import mlp_forward

    tr = _overlap_trainer(embedded_dataset, overlap=True)
    started, batches = [], []
    start, finish = tr.pool.start_collect, tr.pool.finish_collect

    def record_start(p, *args):
        started.append(p)
        start(p, *args)

    def record_finish():
        batches.append(finish())
        return batches[-1]

    tr.pool.start_collect, tr.pool.finish_collect = record_start, record_finish
    theta = []  # the parameters at the start of each iteration
    for _ in range(3):
        theta.append(tr.params())
        tr.iterate()
    # batches 0 and 1 come from θ_0, batch 2 from θ_1 (not θ_2); batch 3 (in flight) from θ_2
    assert len(started) == 4 and len(batches) == 3
    assert _same_params(started[0], theta[0]) and _same_params(started[1], theta[0])
    assert _same_params(started[2], theta[1]) and _same_params(started[3], theta[2])
    assert not _same_params(theta[1], theta[2])

    def logp(p, b):  # log-probability of the batch's actions under p's policy (its obs are p's normalised ones)
        mean = mlp_forward(p.policy, b["obs"].astype(np.float64))
        z = (b["act"] - mean) / np.exp(p.log_std)
        return (-0.5 * z ** 2 - p.log_std - 0.5 * np.log(2 * np.pi)).sum(-1)

    b = batches[2][0]
    own, newer = np.abs(logp(theta[1], b) - b["logp"]).max(), np.abs(logp(theta[2], b) - b["logp"]).max()
    assert own < 1e-3 < newer


def test_overlapped_training_is_deterministic_and_warns_on_a_serial_checkpoint(tmp_path, embedded_dataset, capsys):
    from egopose.rl.checkpoint import read_pending

    runs = []
    for name in ("a", "b"):
        tr = _overlap_trainer(embedded_dataset, overlap=True, out=str(tmp_path / name))
        for _ in range(2):
            tr.iterate()
        tr.save()
        runs.append(tr)
    pa, pb = runs[0].policy.state_dict(), runs[1].policy.state_dict()
    assert all(torch_equal(pa[k], pb[k]) for k in pa)
    assert _same_params(read_pending(tmp_path / "a"), runs[0]._next)  # the collection in flight is saved
    serial = _overlap_trainer(embedded_dataset, out=str(tmp_path / "s"))
    serial.iterate()
    serial.save()
    assert read_pending(tmp_path / "s") is None
    _overlap_trainer(embedded_dataset, overlap=True, out=str(tmp_path / "s"))
    assert "without overlap" in capsys.readouterr().err
    _overlap_trainer(embedded_dataset, out=str(tmp_path / "a"))
    assert "written by an overlapped run" in capsys.readouterr().err


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))


def test_overlapped_training_resumes_after_kill(tmp_path, embedded_dataset):
    data = embedded_dataset.path
    extra = ("--overlap", "--workers", "2")
    straight = tmp_path / "straight"
    p = _train(straight, data, 3, extra)
    assert p.wait(timeout=300) == 0, p.stderr.read()
    broken = tmp_path / "broken"
    p = _train(broken, data, 3, extra)
    state = broken / "checkpoint" / "state.json"
    deadline = time.time() + 240
    while time.time() < deadline and not state.exists():
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)  # a collection is in flight: a checkpoint exists only after an iteration
    p.wait()
    assert json.loads(state.read_text())["iteration"] >= 1
    p = _train(broken, data, 3, extra)
    assert p.wait(timeout=300) == 0, p.stderr.read()
    for f in ("policy", "value"):
        a = load_file(str(straight / "checkpoint" / f"{f}.safetensors"))
        b = load_file(str(broken / "checkpoint" / f"{f}.safetensors"))
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    skip = {"collect_s", "update_s", "samples_per_s"}
    rows = [[{k: v for k, v in r.items() if k not in skip} for r in csv_rows(d / "train_log.csv")]
            for d in (straight, broken)]
    assert rows[0] == rows[1] and len(rows[0]) == 3


def csv_rows(path):
    import csv

    return list(csv.DictReader(path.open()))


def test_torch_threads_is_a_process_setting():
    import torch

    from egopose.cli import build_parser
    from egopose.pipelines.train import PPORun

    before = torch.get_num_threads()
    try:
        PPORun(torch_threads=1).set_threads()
        assert torch.get_num_threads() == 1
        PPORun().set_threads()  # None leaves it alone
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="at least 1"):
        PPORun(torch_threads=0).set_threads()
    args = build_parser().parse_args(["train", "tracker", "--out", "x", "--torch-threads", "1"])
    assert args.torch_threads == 1
