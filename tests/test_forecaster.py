"""The forecasting policy (paper Sec. 3.2): Eq. 7 by hand, the context starts, recurrent PPO's replay of the
collection, determinism, exact resume, the tracker warm start, the model folder and its forecasts."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from egopose.errors import InputError
from egopose.rl.forecast_trainer import CONTEXT, FORECAST_ENV, HORIZON, ForecastTrainConfig, ForecastTrainer

TRACKER = "checkpoints/tracker-paper-scale/paper"


@pytest.fixture()
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _psi(ds, takes, dim=128):
    """Synthetic ψ per take (the test dataset has no rendered video): fixed random features."""
    return [np.random.default_rng(k).standard_normal((ds.take(n).num_frames, dim)).astype(np.float32)
            for k, n in enumerate(takes)]


def _takes(ds):
    return [n for n in ds.take_names if ds.take(n).num_frames >= CONTEXT + HORIZON + 2][:2]


def _cfg(ds, out, **kw):
    base = dict(dataset=str(ds.path), takes=tuple(_takes(ds)), out=str(out), steps_per_iter=96, num_envs=4, chunk=7,
                iterations=2, seed=5,
                ppo=dataclasses.replace(ForecastTrainConfig.__dataclass_fields__["ppo"].default, epochs=2, minibatch=64))
    base.update(kw)
    return ForecastTrainConfig(**base)


def _trainer(ds, out, **kw):
    cfg = _cfg(ds, out, **kw)
    return ForecastTrainer(cfg, psi=_psi(ds, cfg.takes), progress=False)


def test_protocol_constants_match_the_contract():
    from egopose.infer import forecast

    assert (CONTEXT, HORIZON) == (forecast.CONTEXT_FRAMES, forecast.HORIZON_FRAMES)
    w = FORECAST_ENV.weights
    assert (w.pose, w.end_effector, w.root_pose, w.root_velocity) == (0.3, 0.5, 0.1, 0.1)
    assert FORECAST_ENV.decay and not FORECAST_ENV.obs_reference and not FORECAST_ENV.residual_action


def test_forecast_episodes_start_after_the_context_and_last_the_horizon(embedded_dataset, humanoid):
    from egopose.sim.env import ImitationBatch
    from egopose.sim.reference import load_references

    refs = load_references(embedded_dataset, _takes(embedded_dataset), humanoid)
    env = ImitationBatch(humanoid, refs, 8, FORECAST_ENV, seed=1)
    starts = []
    for _ in range(5):
        env.reset()
        starts += list(env.start)
        assert (env.start >= CONTEXT - 1).all() and (env.limit == HORIZON).all()
        assert (env.start + env.limit <= np.array([refs[k].num_frames - 2 for k in env.take])).all()
    assert len(set(starts)) > 5  # random starts, not always the first allowed one
    with pytest.raises(ValueError, match="min_start"):
        dataclasses.replace(FORECAST_ENV, min_start=-1)


@pytest.mark.parametrize("decay", [True, False])
def test_decayed_reward_by_hand(embedded_dataset, humanoid, decay):
    """Eq. 7: r̃_t = (T − t)/T · Eq. 2 with the forecasting weights, t = 0, 1, 2 … steps since the start; with
    ``decay`` off (``--no-decay``) Eq. 2 alone."""
    from egopose.sim.env import ImitationBatch
    from egopose.sim.reference import load_references

    refs = load_references(embedded_dataset, _takes(embedded_dataset), humanoid)
    env = ImitationBatch(humanoid, refs, 2, dataclasses.replace(FORECAST_ENV, decay=decay), seed=0)
    env.reset()
    for t in range(4):
        rows = env._rows(env.frame() + 1)
        _, rew, term, trunc, info = env.step(env._ref["qpos"][rows, 7:])  # PD targets: the next true pose
        assert not term.any() and not trunc.any()
        e = info["terms"]
        r2 = 0.3 * e["pose"] + 0.5 * e["end_effector"] + 0.1 * e["root_pose"] + 0.1 * e["root_velocity"]
        np.testing.assert_allclose(rew, r2 * ((90 - t) / 90 if decay else 1.0), rtol=1e-12)


def test_segments_cut_at_episode_ends_and_chunks_with_their_first_states():
    from egopose.rl.recurrent import SEQ_KEYS, STATE_KEYS, segments

    T, n = 7, 1
    arr = {k: np.arange(T, dtype=float).reshape(T, n) for k in SEQ_KEYS}
    for k in STATE_KEYS:
        arr[k] = np.arange(T, dtype=float).reshape(T, n, 1) * 10
    arr["end"] = np.array([0, 0, 1, 0, 0, 0, 0], bool).reshape(T, n)
    arr["ep"] = np.array([0, 0, 0, 1, 1, 1, 1]).reshape(T, n)
    out = segments(arr, 3)
    # spans: [0,3) ends an episode; [3,6) a full chunk; [6,7) the iteration's end
    np.testing.assert_array_equal(out["mask"].sum(1), [3, 3, 1])
    np.testing.assert_array_equal(out["x"][:, 0], [0, 3, 6])
    np.testing.assert_array_equal(out["hp"][:, 0], [0, 30, 60])
    np.testing.assert_array_equal(out["ep"], [0, 1, 1])
    assert out["x"][2, 1] == 0 and not out["mask"][2, 1]


def test_replay_gives_the_stored_log_probs_and_needs_the_stored_states(embedded_dataset, tmp_path, one_thread):
    from egopose.rl.recurrent import recompute_log_probs

    tr = _trainer(embedded_dataset, tmp_path / "run")
    with torch.no_grad():  # a policy whose memory matters (the untrained head's last layer is zero: Δ = 0)
        torch.nn.init.normal_(tr.policy.head[-1].weight, std=0.05)
    b = tr.collect()
    got = recompute_log_probs(tr.policy, b)
    np.testing.assert_allclose(got, b["logp"] * b["mask"], atol=1e-5)
    # sequences that start inside an episode replay from their stored LSTM states; zero states would differ
    later = b["mask"].all(1) & (np.abs(b["hp"]).sum(1) > 0)
    assert later.any()
    zeroed = {**b, "hp": np.zeros_like(b["hp"]), "cp": np.zeros_like(b["cp"])}
    diff = np.abs(recompute_log_probs(tr.policy, zeroed) - got)[later]
    assert diff.max() > 1e-3


def test_first_minibatch_ratio_is_one_and_the_update_moves_the_policy(embedded_dataset, tmp_path, one_thread):
    tr = _trainer(embedded_dataset, tmp_path / "run")
    before = {k: v.clone() for k, v in tr.policy.state_dict().items()}
    row = tr.iterate()
    assert row["ratio0"] <= 1e-5
    for k in ("reward", "episode_len", "stays_up", "kl", "clip_frac"):
        assert np.isfinite(row[k]), k
    moved = max(float((tr.policy.state_dict()[k] - before[k]).abs().max()) for k in before)
    assert moved > 0


def test_one_floor_rate_adam_step_moves_the_warm_started_mean_little(embedded_dataset, tmp_path, one_thread):
    """Conditioning: one step of a fresh Adam at the adaptive rule's floor (1e-6: every parameter moves by about
    1e-6) changes the warm-started policy's means by a KL (Σ Δμ² / 2σ²) of less than 4e-4 = 0.01 / 25: even 5
    such steps in one direction (KL ∝ steps²) stay under the 0.01 target, so the floor is a rate at which the
    rule can hold the target. Measured on real batches (docs/forecasting.md): 8e-6 warm-started from the
    1.7 M-sample tracker (iteration 171), 5.9e-5 from the 4.9 M-sample one now in checkpoints/ (iteration 490)."""
    from egopose.rl.ppo import gaussian_kl
    from egopose.rl.recurrent import _tensors, unroll_policy

    tr = _trainer(embedded_dataset, tmp_path / "run", init_from=TRACKER)
    with torch.no_grad():  # a trained-looking head (the untrained one's last layer is zero)
        torch.nn.init.normal_(tr.policy.head[-1].weight, std=0.01)
    b = tr.collect()
    t = _tensors(b)
    m = t["mask"]
    pol = tr.policy

    def means():
        return unroll_policy(pol, t["x"], t["q"], t["psi"][t["ep"]], (t["hp"], t["cp"]))

    before = means()
    adv = t["adv"][m]
    ratio = torch.exp(pol.log_prob_of_mean(before, t["act"])[m] - t["logp"][m])
    loss = -(ratio * (adv - adv.mean()) / (adv.std() + 1e-8)).mean()
    opt = torch.optim.Adam(pol.parameters(), lr=1e-6)
    loss.backward()
    opt.step()
    with torch.no_grad():
        kl = float(gaussian_kl(before.detach()[m], means()[m], pol.log_std))
    assert 0 < kl < 0.01 / 25


def test_logged_policy_rate_is_the_rate_the_steps_used(embedded_dataset, tmp_path, one_thread):
    """Per-minibatch adaptation (rsl_rl's) with a KL far under the target multiplies the rate by 1.5 before every
    minibatch (but the first, whose KL is 0): the log's policy_lr is the mean of those rates, policy_lr_max the last, policy_lr_next what the next
    update starts with (the old log showed only the last rate, which hid the climb and fall within each update)."""
    from egopose.rl.ppo import PPOConfig

    ppo = PPOConfig(action_std=0.1, epochs=2, minibatch=64, desired_kl=100.0, policy_lr=1e-6, kl_adapt="minibatch")
    tr = _trainer(embedded_dataset, tmp_path / "run", ppo=ppo)
    row = tr.iterate()
    n = row["policy_steps"]
    rates = [1e-6 * 1.5 ** k for k in range(n)]    # the first minibatch's KL is 0: the rule leaves the rate
    assert n >= 4
    np.testing.assert_allclose(row["policy_lr"], np.mean(rates), rtol=1e-9)
    np.testing.assert_allclose([row["policy_lr_max"], row["policy_lr_next"]], [rates[-1]] * 2, rtol=1e-9)
    assert tr.opt_pi.param_groups[0]["lr"] == row["policy_lr_next"]


def test_per_iteration_adaptation_holds_one_rate_and_stops_the_policy_epochs(embedded_dataset, tmp_path,
                                                                           one_thread):
    """kl_adapt="iteration": one rate for the whole update; a KL over twice the target stops the policy's steps
    (the value's go on); the next rate is the rule applied once to the update's final KL."""
    from egopose.rl.ppo import PPOConfig, adapt_learning_rate

    ppo = PPOConfig(action_std=0.1, epochs=2, minibatch=64, desired_kl=1e-12, policy_lr=1e-4, kl_adapt="iteration")
    tr = _trainer(embedded_dataset, tmp_path / "run", ppo=ppo)
    v0 = {k: x.clone() for k, x in tr.value.state_dict().items()}
    row = tr.iterate()
    assert row["policy_steps"] == 1        # the first minibatch's KL is 0; the second's is over 2e-12
    assert row["policy_lr"] == row["policy_lr_max"] == 1e-4 and row["kl_final"] > 2e-12
    assert row["policy_lr_next"] == adapt_learning_rate(1e-4, row["kl_final"], 1e-12, ppo.lr_min, ppo.lr_max)
    assert row["policy_lr_next"] == pytest.approx(1e-4 / 1.5)
    assert any(not torch.equal(x, v0[k]) for k, x in tr.value.state_dict().items())
    ppo = dataclasses.replace(ppo, desired_kl=1e3)   # never stops: every minibatch of both epochs, rate × 1.5 after
    row = _trainer(embedded_dataset, tmp_path / "b", ppo=ppo).iterate()
    assert row["policy_steps"] >= 4 and row["policy_lr"] == row["policy_lr_max"] == 1e-4
    assert row["policy_lr_next"] == pytest.approx(1.5e-4)
    with pytest.raises(ValueError, match="kl_adapt"):
        PPOConfig(kl_adapt="epoch")


def test_same_seed_same_first_update(embedded_dataset, tmp_path, one_thread):
    a = _trainer(embedded_dataset, tmp_path / "a")
    b = _trainer(embedded_dataset, tmp_path / "b")
    ra, rb = a.iterate(), b.iterate()
    assert ra["reward"] == rb["reward"] and ra["policy_loss"] == rb["policy_loss"]
    for k, v in a.policy.state_dict().items():
        assert torch.equal(v, b.policy.state_dict()[k]), k
    c = _trainer(embedded_dataset, tmp_path / "c", seed=6)
    assert c.iterate()["reward"] != ra["reward"]


def test_resumed_run_repeats_the_uninterrupted_one(embedded_dataset, tmp_path, one_thread):
    from safetensors.numpy import load_file

    straight = _trainer(embedded_dataset, tmp_path / "straight")
    straight.train()
    first = _trainer(embedded_dataset, tmp_path / "broken", iterations=1)
    first.train()  # as if killed after iteration 1's checkpoint
    resumed = _trainer(embedded_dataset, tmp_path / "broken")
    assert resumed.iteration == 1
    resumed.train()
    for f in ("policy.safetensors", "value.safetensors", "optim.safetensors"):
        a = load_file(str(tmp_path / "straight" / "checkpoint" / f))
        b = load_file(str(tmp_path / "broken" / "checkpoint" / f))
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f} {k}")
    log = (tmp_path / "broken" / "train_log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in log[1:]] == ["1", "2"] and "stays_up" in log[0]


def test_warm_start_computes_the_trackers_correction(embedded_dataset, tmp_path, one_thread):
    """With Δ = 0 (the head's start) the policy's mean is q_t + T([x_t, x_t]) = q_t + tracker([z_t, z_t]) through
    the tracker's own z-filter."""
    from egopose.rl.checkpoint import load_policy

    tr = _trainer(embedded_dataset, tmp_path / "run", init_from=TRACKER)
    tracker = load_policy(TRACKER)
    assert tr.warm_started_from and tr.norm.mean.size * 2 == tracker.obs_dim
    # states well inside both z-filters' ±5 clipping (where the fold is exact): near the reference half's mean
    S = tr.norm.mean.size
    m_ref, s_ref = tracker.params.obs_mean[S:], tracker.params.obs_std[S:]
    z = m_ref + 0.2 * np.minimum(s_ref, tr.norm.std) * np.random.default_rng(0).standard_normal((6, S))
    assert np.abs((z - tr.norm.mean) / tr.norm.std).max() < 5 and np.abs((z - m_ref) / s_ref).max() < 5
    x = torch.as_tensor(tr.norm.normalize(z), dtype=torch.float32)
    q = torch.as_tensor(z[:, tr.policy.hinges], dtype=torch.float32)
    phi = tr.policy.context(torch.zeros(len(z), CONTEXT, 128))
    with torch.no_grad():
        mean, _ = tr.policy.step(x, q, phi, tr.policy.initial_state(len(z)))
    want = z[:, tr.policy.hinges] + tracker.act(np.concatenate([z, z], axis=1))
    np.testing.assert_allclose(mean.numpy(), want, atol=2e-4)
    fresh = _trainer(embedded_dataset, tmp_path / "fresh")
    assert not torch.equal(fresh.policy.tracker[0].weight, tr.policy.tracker[0].weight)


def test_velocity_lead_is_the_velocity_trackers_pd_law(embedded_dataset, tmp_path, one_thread):
    """Warm-started from a tracker trained with PD towards a target velocity, with Δ = 0 the mean is what that
    tracker's env commands for the reference z_t: ctrl = q_t + (kd/kp)·q̇_t + tracker([z_t, z_t]); a Δ on the
    velocity rows moves the mean by (kd/kp)·σ_q̇·Δ_q̇. Without the lead the same tracker is refused."""
    from egopose.rl.checkpoint import load_policy
    from egopose.rl.forecast_nets import ForecastNetConfig

    vt = "checkpoints/tracker-paper-scale/velocity"
    with pytest.raises(InputError, match="target velocity"):
        _trainer(embedded_dataset, tmp_path / "nolead", init_from=vt)
    tr = _trainer(embedded_dataset, tmp_path / "run", init_from=vt, net=ForecastNetConfig(velocity_lead=True))
    tracker = load_policy(vt)
    kd_over_kp = tr.collector.env.kd_over_kp
    assert np.allclose(tr.policy.lead.numpy(), kd_over_kp) and (kd_over_kp > 0.05).all()
    S = tr.norm.mean.size
    m_ref, s_ref = tracker.params.obs_mean[S:], tracker.params.obs_std[S:]
    z = m_ref + 0.2 * np.minimum(s_ref, tr.norm.std) * np.random.default_rng(1).standard_normal((6, S))
    x = torch.as_tensor(tr.norm.normalize(z), dtype=torch.float32)
    raw = torch.as_tensor(tr.policy.raw_inputs(z), dtype=torch.float32)
    assert raw.shape == (6, 2 * tr.policy.num_hinges)
    phi = tr.policy.context(torch.zeros(len(z), CONTEXT, 128))
    with torch.no_grad():
        mean, _ = tr.policy.step(x, raw, phi, tr.policy.initial_state(len(z)))
        delta = torch.zeros(len(z), S)
        delta[:, tr.policy.hinge_vel] = 1.0
        moved = tr.policy.mean_of_head(x, raw, delta) - tr.policy.mean_of_head(x, raw, torch.zeros(len(z), S))
    lay = tr.layout
    want = z[:, lay.hinge_pos] + kd_over_kp * z[:, lay.hinge_vel] + tracker.act(np.concatenate([z, z], axis=1))
    np.testing.assert_allclose(mean.numpy(), want, atol=2e-4)
    # the velocity rows act through the lead alone here: T's input changes too, so compare with T's own change
    with torch.no_grad():
        xt = torch.cat([x, x + delta], dim=-1)
        t_moved = tr.policy.tracker(xt) - tr.policy.tracker(torch.cat([x, x], dim=-1))
    np.testing.assert_allclose((moved - t_moved).numpy(),
                               np.broadcast_to(kd_over_kp * tr.norm.std[lay.hinge_vel], (6, lay.num_hinges)),
                               rtol=1e-4, atol=1e-5)


def _near_both_filters(tr, tracker, seed):
    """States well inside both z-filters' ±5 clipping (where the fold is exact): near the reference half's mean."""
    S = tr.norm.mean.size
    m_ref, s_ref = tracker.params.obs_mean[S:], tracker.params.obs_std[S:]
    z = m_ref + 0.2 * np.minimum(s_ref, tr.norm.std) * np.random.default_rng(seed).standard_normal((6, S))
    assert np.abs((z - tr.norm.mean) / tr.norm.std).max() < 5 and np.abs((z - m_ref) / s_ref).max() < 5
    return z


STEP_TRACKER = "checkpoints/tracker-paper-scale/velocity-step"
RFC_STEP_TRACKER = "checkpoints/tracker-paper-scale/rfc-step"


def test_step_lead_is_the_step_trackers_pd_law(embedded_dataset, tmp_path, one_thread):
    """Warm-started from a tracker trained with PD towards the velocity of the step into its target, the mean is
    that tracker's ctrl with the forecast as its reference and the humanoid's pose as the step's start:
    q̂_{t+1} + L·r·(q̂_{t+1} − q_t) + tracker([z_t, ẑ_{t+1}]). With Δ = 0 there is no lead (q_t + tracker([z_t,
    z_t])); a Δ on the hinge rows moves the base by (1 + L·r)·σ_q·Δ. That tracker is refused without the flag, and
    the flag with a tracker of the target frame's velocity."""
    from egopose.rl.checkpoint import load_policy
    from egopose.rl.forecast_nets import ForecastNetConfig

    step = ForecastNetConfig(step_lead=True)
    with pytest.raises(InputError, match="velocity-target-step"):
        _trainer(embedded_dataset, tmp_path / "lead", init_from=STEP_TRACKER, net=ForecastNetConfig(velocity_lead=True))
    with pytest.raises(InputError, match="target frame"):
        _trainer(embedded_dataset, tmp_path / "frame", init_from="checkpoints/tracker-paper-scale/velocity", net=step)
    with pytest.raises(ValueError, match="choose one"):
        ForecastNetConfig(step_lead=True, velocity_lead=True)
    tr = _trainer(embedded_dataset, tmp_path / "run", init_from=STEP_TRACKER, net=step)
    tracker = load_policy(STEP_TRACKER)
    L = tr.collector.env.kd_over_kp
    assert np.allclose(tr.policy.lead.numpy(), L) and float(tr.policy.step_rate) == pytest.approx(30.0)
    z = _near_both_filters(tr, tracker, 2)
    x = torch.as_tensor(tr.norm.normalize(z), dtype=torch.float32)
    raw = torch.as_tensor(tr.policy.raw_inputs(z), dtype=torch.float32)
    assert raw.shape == (6, tr.policy.num_hinges)
    phi = tr.policy.context(torch.zeros(len(z), CONTEXT, 128))
    S = tr.norm.mean.size
    with torch.no_grad():
        mean, _ = tr.policy.step(x, raw, phi, tr.policy.initial_state(len(z)))
        delta = torch.zeros(len(z), S)
        delta[:, tr.policy.hinges] = 0.5
        moved = tr.policy.mean_of_head(x, raw, delta) - tr.policy.mean_of_head(x, raw, torch.zeros(len(z), S))
        t_moved = tr.policy.tracker(torch.cat([x, x + delta], -1)) - tr.policy.tracker(torch.cat([x, x], -1))
    np.testing.assert_allclose(mean.numpy(), z[:, tr.policy.hinges] + tracker.act(np.concatenate([z, z], 1)),
                               atol=2e-4)
    np.testing.assert_allclose((moved - t_moved).numpy(),
                               np.broadcast_to((1 + 30.0 * L) * 0.5 * tr.norm.std[tr.policy.hinges], raw.shape),
                               rtol=1e-4, atol=1e-5)


def test_a_residual_force_tracker_passes_its_wrench_on(embedded_dataset, tmp_path, one_thread):
    """From a residual-force tracker the policy's last 6 outputs are the tracker's wrench for the forecast target;
    the collection samples and the replay scores all 58 actions alike, the env applies and logs the wrench; a
    residual force other than the tracker's is refused, and a wrench without the env's residual force."""
    from egopose.rl.checkpoint import load_policy
    from egopose.rl.forecast_nets import ForecastNetConfig
    from egopose.rl.recurrent import recompute_log_probs

    net = ForecastNetConfig(step_lead=True, wrench_dim=6)
    env = dataclasses.replace(FORECAST_ENV, residual_force=0.5)
    with pytest.raises(InputError, match="residual root force"):
        _trainer(embedded_dataset, tmp_path / "none", init_from=RFC_STEP_TRACKER, net=ForecastNetConfig(step_lead=True))
    with pytest.raises(ValueError, match="wrench"):
        _trainer(embedded_dataset, tmp_path / "half", init_from=RFC_STEP_TRACKER, net=net)
    tr = _trainer(embedded_dataset, tmp_path / "run", init_from=RFC_STEP_TRACKER, net=net, env=env)
    tracker = load_policy(RFC_STEP_TRACKER)
    H = tr.policy.num_hinges
    assert tr.policy.action_dim == H + 6 == tr.collector.env.action_dim
    z = _near_both_filters(tr, tracker, 4)
    x = torch.as_tensor(tr.norm.normalize(z), dtype=torch.float32)
    phi = tr.policy.context(torch.zeros(len(z), CONTEXT, 128))
    with torch.no_grad():
        mean, _ = tr.policy.step(x, torch.as_tensor(tr.policy.raw_inputs(z), dtype=torch.float32), phi,
                                 tr.policy.initial_state(len(z)))
    own = tracker.act(np.concatenate([z, z], axis=1))
    assert own.shape == (6, H + 6)
    np.testing.assert_allclose(mean.numpy(), np.concatenate([z[:, tr.policy.hinges] + own[:, :H], own[:, H:]], 1),
                               atol=2e-4)
    with torch.no_grad():
        torch.nn.init.normal_(tr.policy.head[-1].weight, std=0.05)
    b = tr.collect()
    assert b["act"].shape[-1] == b["mean"].shape[-1] == H + 6
    noise = (b["act"] - b["mean"])[b["mask"]][:, H:]
    assert np.sqrt((noise ** 2).mean()) == pytest.approx(0.1, rel=0.15)  # the wrench explores with σ too
    np.testing.assert_allclose(recompute_log_probs(tr.policy, b), b["logp"] * b["mask"], rtol=1e-6, atol=1e-5)
    row = tr.iterate()                                  # the wrench's size and its penalty term are logged
    assert 0 < row["r_force_bw"] < 1 and 0 < row["r_residual_force"] <= 1 and row["ratio0"] <= 1e-4


def test_head_from_takes_a_forecasters_forecast_half_onto_a_trackers_T(embedded_dataset, tmp_path, one_thread):
    """--head-from: φ's and ν's LSTMs, the head, σ_q, the value and the z-filter are the forecaster's; T is the new
    tracker folded into that z-filter (its correction for the forecast target, exactly, inside both filters)."""
    from egopose.rl.checkpoint import load_policy, read_normalizer, read_state_dicts
    from egopose.rl.forecast_nets import ForecastNetConfig

    src = "egopose/pretrained/forecaster/policy"
    tr = _trainer(embedded_dataset, tmp_path / "run", init_from=STEP_TRACKER, head_from=src,
                  net=ForecastNetConfig(step_lead=True))
    pol, val = read_state_dicts(src)
    nm = read_normalizer(src)
    sd = tr.policy.state_dict()
    for k in pol:
        if k.split(".")[0] in ("ctx", "cell", "head", "target_scale"):
            assert torch.equal(sd[k], pol[k]), k
    assert not torch.equal(sd["tracker.0.weight"], pol["tracker.0.weight"])
    for k, v in tr.value.state_dict().items():
        assert torch.equal(v, val[k]), k
    np.testing.assert_array_equal(tr.norm.mean, nm["mean"])
    tracker = load_policy(STEP_TRACKER)
    z = _near_both_filters(tr, tracker, 5)
    x = torch.as_tensor(tr.norm.normalize(z), dtype=torch.float32)
    with torch.no_grad():
        got = tr.policy.tracker(torch.cat([x, x], -1)).numpy()
    np.testing.assert_allclose(got, tracker.act(np.concatenate([z, z], axis=1)), atol=2e-4)
    assert "forecast half" in tr.warm_started_from
    with pytest.raises(ValueError, match="init_from"):
        _trainer(embedded_dataset, tmp_path / "alone", head_from=src, net=ForecastNetConfig(step_lead=True))


def test_a_residual_force_forecaster_applies_its_wrench(embedded_dataset, tmp_path, one_thread):
    """The model folder's rollout of a residual-force policy is deterministic and pushes the root: the same policy
    with the force scaled to nothing ends elsewhere."""
    from egopose.infer.forecast import ForecastInput
    from egopose.models.forecaster import load_forecaster, write_model_meta
    from egopose.rl.forecast_nets import ForecastNetConfig

    model = tmp_path / "model"
    env = dataclasses.replace(FORECAST_ENV, residual_force=0.5)
    _trainer(embedded_dataset, model / "policy", iterations=1, init_from=RFC_STEP_TRACKER, env=env,
             net=ForecastNetConfig(step_lead=True, wrench_dim=6)).train()
    write_model_meta(model, {"dataset": str(embedded_dataset.path), "held_out_subject": "x",
                             "training_takes": list(_takes(embedded_dataset)), "context_frames": CONTEXT})
    fc = load_forecaster(model)
    assert fc.policy.action_dim == fc.policy.num_hinges + 6
    t = embedded_dataset.take(_takes(embedded_dataset)[0])
    inp = ForecastInput(_psi(embedded_dataset, _takes(embedded_dataset))[0][10:40], t.qpos[39], t.qvel[39], horizon=8)
    a = fc.forecast(inp)
    np.testing.assert_array_equal(a.qpos, fc.forecast(inp).qpos)
    assert a.force_bw.shape == (8,) and (a.force_bw > 0).all() and (a.force_bw < 2).all()  # body weights per frame
    fc.env = dataclasses.replace(fc.env, residual_force=1e-9)
    assert np.abs(fc.forecast(inp).qpos[-1, :3] - a.qpos[-1, :3]).max() > 1e-4


def test_warm_start_from_a_non_tracker_is_refused(embedded_dataset, tmp_path, one_thread):
    with pytest.raises(InputError, match="config.json"):
        _trainer(embedded_dataset, tmp_path / "run", init_from="egopose/pretrained/estimator/policy")


def test_warm_start_from_a_tracker_of_another_pd_law_is_refused(embedded_dataset, tmp_path, one_thread):
    """The forecaster's velocity lead is the target frame's own and it holds its PD targets for the step: a tracker
    that steered to the step's velocity, or moved its targets within the step, is refused, naming its config."""
    import json
    import shutil

    from egopose.rl.forecast_nets import ForecastNetConfig

    lead = ForecastNetConfig(velocity_lead=True)
    with pytest.raises(InputError, match="velocity-target-step"):
        _trainer(embedded_dataset, tmp_path / "a", net=lead, init_from="checkpoints/tracker-paper-scale/velocity-step")
    src = tmp_path / "moved"
    shutil.copytree("checkpoints/tracker-paper-scale/velocity/checkpoint", src)
    conf = json.loads((src / "config.json").read_text())
    conf["env"]["pd_interpolate"] = True
    (src / "config.json").write_text(json.dumps(conf))
    with pytest.raises(InputError, match="pd-interpolate"):
        _trainer(embedded_dataset, tmp_path / "b", net=lead, init_from=str(src))


def test_model_folder_loads_and_forecasts_deterministically(embedded_dataset, tmp_path, one_thread):
    from egopose.infer.forecast import ForecastInput
    from egopose.models.forecaster import load_forecaster, write_model_meta

    model = tmp_path / "model"
    _trainer(embedded_dataset, model / "policy", iterations=1).train()
    write_model_meta(model, {"dataset": str(embedded_dataset.path), "held_out_subject": "x",
                             "training_takes": list(_takes(embedded_dataset)), "context_frames": CONTEXT})
    fc = load_forecaster(model)
    assert fc.name == "ours" and callable(fc.forecast)
    t = embedded_dataset.take(_takes(embedded_dataset)[0])
    inp = ForecastInput(_psi(embedded_dataset, _takes(embedded_dataset))[0][10:40], t.qpos[39], t.qvel[39], horizon=12)
    a, b = fc.forecast(inp), fc.forecast(inp)
    assert a.qpos.shape == (12, t.qpos.shape[1]) and np.isfinite(a.qpos).all() and a.force_bw is None
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert a.fell_at == b.fell_at and (a.fell_at is None or 0 <= a.fell_at < 12)
    assert not np.allclose(a.qpos[-1], t.qpos[39])  # the humanoid moved under physics
    # a very high fall threshold: the first frame already counts as fallen, the simulation goes on
    low = fc.forecast(dataclasses.replace(inp, head_z_min=10.0))
    assert low.fell_at == 0 and low.qpos.shape == (12, t.qpos.shape[1])


def test_a_forecaster_with_an_action_filter_rolls_out_the_filtered_targets(embedded_dataset, tmp_path, one_thread):
    """A forecaster whose env has α = 0.5 simulates, from the same start, exactly what the plain rollout gives when
    its PD targets are replaced by the low-passed policy means (the first frame's target is the mean itself)."""
    import torch

    from egopose.infer.forecast import ForecastInput
    from egopose.models.forecaster import load_forecaster, write_model_meta
    from egopose.sim.env import low_pass_action

    model = tmp_path / "model"
    _trainer(embedded_dataset, model / "policy", iterations=1).train()
    write_model_meta(model, {"dataset": str(embedded_dataset.path), "held_out_subject": "x",
                             "training_takes": list(_takes(embedded_dataset)), "context_frames": CONTEXT})
    plain = load_forecaster(model)
    filt = load_forecaster(model)
    filt.env = dataclasses.replace(filt.env, action_filter=0.5)
    t = embedded_dataset.take(_takes(embedded_dataset)[0])
    inp = ForecastInput(_psi(embedded_dataset, _takes(embedded_dataset))[0][10:40], t.qpos[39], t.qvel[39], horizon=6)
    means, real = [], plain.policy.step

    def spy(*a):  # the policy's means in the filtered rollout
        m, hc = real(*a)
        means.append(m.numpy().astype(np.float64))
        return m, hc

    filt.policy.step = spy
    out = filt.forecast(inp)
    filt.policy.step = real
    applied = [means[0]]
    for m in means[1:]:
        applied.append(low_pass_action(applied[-1], m, 0.5, np.zeros(1, bool)))
    assert not np.allclose(applied[-1], means[-1])  # the filter changed the targets
    feed = iter(applied)
    plain.policy.step = lambda *a: (torch.as_tensor(next(feed)), real(*a)[1])
    ref = plain.forecast(inp)
    np.testing.assert_array_equal(out.qpos, ref.qpos)
    assert not np.allclose(out.qpos, load_forecaster(model).forecast(inp).qpos)  # and the filter mattered
    # the same filter recorded in model.json (a test-time setting) reaches the env; a bad one names the file
    meta = json.loads((model / "model.json").read_text())
    (model / "model.json").write_text(json.dumps({**meta, "action_filter": 0.5}))
    assert load_forecaster(model).env.action_filter == 0.5
    np.testing.assert_array_equal(load_forecaster(model).forecast(inp).qpos, out.qpos)
    (model / "model.json").write_text(json.dumps({**meta, "action_filter": 1.5}))
    with pytest.raises(InputError, match="model.json"):
        load_forecaster(model)
    # the upper body's own α, recorded the same way: it reaches the env and changes the forecast
    (model / "model.json").write_text(json.dumps({**meta, "action_filter": 0.5, "action_filter_upper": 0.9}))
    upper = load_forecaster(model)
    assert upper.env.action_filter == 0.5 and upper.env.action_filter_upper == 0.9
    assert not np.allclose(upper.forecast(inp).qpos, out.qpos)
    (model / "model.json").write_text(json.dumps({**meta, "action_filter_upper": -0.2}))
    with pytest.raises(InputError, match="action_filter_upper"):
        load_forecaster(model)


def test_damaged_model_files_name_the_file(embedded_dataset, tmp_path, one_thread):
    from egopose.models.forecaster import load_forecaster

    run = tmp_path / "run"
    _trainer(embedded_dataset, run, iterations=1).train()
    ck = run / "checkpoint"
    (ck / "policy.safetensors").write_bytes(b"not a tensor file")
    with pytest.raises(InputError, match="policy.safetensors"):
        load_forecaster(run)
    (ck / "config.json").unlink()
    with pytest.raises(InputError, match="config.json"):
        load_forecaster(run)
    with pytest.raises(InputError, match="model.json"):
        from egopose.models.forecaster import read_model_meta

        read_model_meta(tmp_path)


def test_train_forecaster_without_rendered_video_is_one_clear_error(embedded_dataset, tmp_path, capsys):
    from egopose.cli import main

    out = tmp_path / "model"
    assert main(["train", "forecaster", "--data", str(embedded_dataset.path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no rendered lab video" in err[0] and "egopose video render" in err[0]
    assert not out.exists()  # nothing written


def test_pose_half_angle_reaches_the_forecasting_env(monkeypatch):
    """``train forecaster --pose-half-angle --pose-sharpness K --ee-sharpness K --action-filter A --init-noise S
    --no-decay --action-filter-upper U`` set Eq. 3's half-angle variant, its k, Eq. 4's k, the PD targets' low-pass
    (and the upper body's), the start noise and Eq. 7's decay in the env it trains on, and only those; without the flags the env is the paper's (full angle,
    k = 2, k_e = 20, no filter, no noise, decayed)."""
    import egopose.pipelines as P
    from egopose.cli import main
    from egopose.pipelines.train import ForecastRun, forecast_env
    from egopose.rl.forecast_trainer import FORECAST_ENV

    seen = []
    monkeypatch.setattr(P, "train_forecaster", lambda out, data, held, init, enc, run, progress: seen.append(run))
    assert main(["train", "forecaster", "--out", "x", "--pose-half-angle", "--start-from-estimate", "0.5",
                 "--pose-sharpness", "0.5", "--ee-sharpness", "5", "--action-filter", "0.4",
                 "--init-noise", "0.05", "--no-decay", "--action-filter-upper", "0.8"]) in (0, None)
    assert main(["train", "forecaster", "--out", "x"]) in (0, None)
    assert [(r.pose_half_angle, r.pose_sharpness, r.ee_sharpness, r.action_filter, r.init_noise, r.decay)
            for r in seen] == [(True, 0.5, 5.0, 0.4, 0.05, False), (False, 2.0, 20.0, 0.0, 0.0, True)]
    half, full = forecast_env(seen[0]), forecast_env(seen[1])
    assert half.pose_half_angle and not full.pose_half_angle and not FORECAST_ENV.pose_half_angle
    assert half.init_from_start == 0.5 and full.init_from_start == 0.0
    assert half.pose_sharpness == 0.5 and full.pose_sharpness == FORECAST_ENV.pose_sharpness == 2.0
    assert half.ee_sharpness == 5.0 and full.ee_sharpness == FORECAST_ENV.ee_sharpness == 20.0
    assert half.action_filter == 0.4 and full.action_filter == FORECAST_ENV.action_filter == 0.0
    assert half.action_filter_upper == 0.8 and full.action_filter_upper is FORECAST_ENV.action_filter_upper is None
    assert half.init_noise == 0.05 and full.init_noise == FORECAST_ENV.init_noise == 0.0
    assert not half.decay and full.decay and FORECAST_ENV.decay
    assert dataclasses.replace(half, pose_half_angle=False, init_from_start=0.0, pose_sharpness=2.0,
                               ee_sharpness=20.0, action_filter=0.0, action_filter_upper=None, init_noise=0.0,
                               decay=True) == full \
        == FORECAST_ENV
    assert forecast_env(ForecastRun()) == FORECAST_ENV


def test_a_resume_with_other_data_is_refused(embedded_dataset, tmp_path, capsys):
    from egopose.cli import main
    from egopose.models.forecaster import write_model_meta

    out = tmp_path / "model"
    write_model_meta(out, {"dataset": "/elsewhere", "held_out_subject": "16", "training_takes": ["a"],
                           "context_frames": 30, "encoder_sha256": "x"})
    assert main(["train", "forecaster", "--data", str(embedded_dataset.path), "--out", str(out), "--quiet"]) == 2
    assert "model.json" in capsys.readouterr().err


_RUN = """
import sys, dataclasses, numpy as np, torch
torch.set_num_threads(1)
from egopose.data.dataset import Dataset
from egopose.rl.forecast_trainer import FORECAST_PPO, ForecastTrainConfig, ForecastTrainer
ds = Dataset(sys.argv[1])
takes = [n for n in ds.take_names if ds.take(n).num_frames >= 122][:2]
psi = [np.random.default_rng(k).standard_normal((ds.take(n).num_frames, 128)).astype(np.float32)
       for k, n in enumerate(takes)]
cfg = ForecastTrainConfig(dataset=str(ds.path), takes=tuple(takes), out=sys.argv[2], steps_per_iter=96, num_envs=4,
                          chunk=7, iterations=int(sys.argv[3]), seed=5,
                          ppo=dataclasses.replace(FORECAST_PPO, epochs=2, minibatch=64))
ForecastTrainer(cfg, psi=psi, progress=False).train()
"""


def test_a_killed_run_resumes_to_the_uninterrupted_weights(embedded_dataset, tmp_path):
    """SIGKILL after the first checkpoint (a real process), then the same command again."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    from safetensors.numpy import load_file

    def run(out, its):
        return subprocess.Popen([sys.executable, "-c", _RUN, str(embedded_dataset.path), str(out), str(its)],
                                stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})

    p = run(tmp_path / "straight", 3)
    assert p.wait(timeout=600) == 0, p.stderr.read()
    p = run(tmp_path / "broken", 3)
    state = tmp_path / "broken" / "checkpoint" / "state.json"
    deadline = time.time() + 300
    while time.time() < deadline and not state.exists():
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert 1 <= json.loads(state.read_text())["iteration"] <= 3
    p = run(tmp_path / "broken", 3)
    assert p.wait(timeout=600) == 0, p.stderr.read()
    for f in ("policy.safetensors", "value.safetensors", "normalizer.safetensors"):
        a = load_file(str(tmp_path / "straight" / "checkpoint" / f))
        b = load_file(str(tmp_path / "broken" / "checkpoint" / f))
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f} {k}")
    rows = (tmp_path / "broken" / "train_log.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["1", "2", "3"]


def _start_states(refs, humanoid, every=3, shift=0.05):
    """Start states on every ``every``-th frame from the context on: the reference state with every hinge
    moved by ``shift`` and the root 1 m along x (so that a start in them is told from one in the reference)."""
    from egopose.sim.env import StartStates

    out = []
    for r in refs:
        q = np.full(r.qpos.shape, np.nan)
        v = np.full((r.num_frames, humanoid.model.nv), np.nan)
        rows = np.arange(CONTEXT - 1, r.num_frames, every)
        q[rows], v[rows] = r.qpos[rows], r.qvel[rows]
        q[rows, 7:] += shift
        q[rows, 0] += 1.0
        out.append(StartStates(q, v))
    return out


def test_episodes_start_in_the_given_states(embedded_dataset, humanoid):
    """init_from_start = 1: every episode starts in a given state at a frame that has one (x, heading and
    hinges as given; only raised out of the floor), the horizon still fits the take; 0: the starts and states
    of an env without start states, draw for draw."""
    from egopose.sim.env import ImitationBatch
    from egopose.sim.reference import load_references

    refs = load_references(embedded_dataset, _takes(embedded_dataset), humanoid)
    starts = _start_states(refs, humanoid)
    env = ImitationBatch(humanoid, refs, 6, dataclasses.replace(FORECAST_ENV, init_from_start=1.0), seed=3,
                         start_states=starts)
    for _ in range(3):
        env.reset()
        for i in range(env.n):
            st, s0 = starts[env.take[i]], int(env.start[i])
            assert np.isfinite(st.qpos[s0]).all() and s0 >= CONTEXT - 1
            keep = np.r_[0:2, 3:st.qpos.shape[1]]
            np.testing.assert_allclose(env.qpos[i, keep], st.qpos[s0, keep], atol=1e-9)
            assert env.qpos[i, 2] >= st.qpos[s0, 2] - 1e-9
            assert 1 <= env.limit[i] <= HORIZON and s0 + env.limit[i] <= refs[env.take[i]].num_frames - 2
    plain = ImitationBatch(humanoid, refs, 6, FORECAST_ENV, seed=3)
    off = ImitationBatch(humanoid, refs, 6, FORECAST_ENV, seed=3, start_states=starts)
    for _ in range(3):
        np.testing.assert_array_equal(plain.reset(), off.reset())
        np.testing.assert_array_equal(plain.start, off.start)


def test_half_the_episodes_start_in_the_given_states(embedded_dataset, humanoid):
    from egopose.sim.env import ImitationBatch
    from egopose.sim.reference import load_references

    refs = load_references(embedded_dataset, _takes(embedded_dataset), humanoid)
    starts = _start_states(refs, humanoid)
    env = ImitationBatch(humanoid, refs, 8, dataclasses.replace(FORECAST_ENV, init_from_start=0.5), seed=4,
                         start_states=starts)
    given = []
    for _ in range(25):
        env.reset()
        given += [abs(env.qpos[i, 0] - refs[env.take[i]].qpos[env.start[i], 0]) > 0.5 for i in range(env.n)]
    assert 0.35 < np.mean(given) < 0.65


def test_start_noise_perturbs_only_the_ground_truth_starts(embedded_dataset, humanoid):
    """``init_noise`` with half the starts estimated: a ground-truth start has the reference's root and its hinge
    angles plus noise of that std; an estimated start is the given state, hinges untouched."""
    from egopose.sim.env import ImitationBatch
    from egopose.sim.reference import load_references

    refs = load_references(embedded_dataset, _takes(embedded_dataset), humanoid)
    starts = _start_states(refs, humanoid)
    env = ImitationBatch(humanoid, refs, 8, dataclasses.replace(FORECAST_ENV, init_from_start=0.5, init_noise=0.1),
                         seed=4, start_states=starts)
    noise, given = [], 0
    for _ in range(10):
        env.reset()
        for i in range(env.n):
            ref, s0 = refs[env.take[i]].qpos[env.start[i]], int(env.start[i])
            if abs(env.qpos[i, 0] - ref[0]) > 0.5:         # an estimated start (its x is shifted by 1 m)
                given += 1
                np.testing.assert_allclose(env.qpos[i, 7:], starts[env.take[i]].qpos[s0, 7:], atol=1e-9)
            else:
                np.testing.assert_allclose(env.qpos[i, [0, 1]], ref[[0, 1]], atol=1e-9)
                noise.append(env.qpos[i, 7:] - ref[7:])
    noise = np.concatenate(noise)
    assert given > 10 and noise.size > 1000
    assert abs(noise.mean()) < 0.01 and 0.09 < noise.std() < 0.11


def test_start_states_are_checked(embedded_dataset, humanoid):
    from egopose.sim.env import ImitationBatch, StartStates
    from egopose.sim.reference import load_references

    refs = load_references(embedded_dataset, _takes(embedded_dataset), humanoid)
    cfg = dataclasses.replace(FORECAST_ENV, init_from_start=0.5)
    with pytest.raises(ValueError, match="needs start_states"):
        ImitationBatch(humanoid, refs, 1, cfg)
    with pytest.raises(ValueError, match="one StartStates per reference"):
        ImitationBatch(humanoid, refs, 1, cfg, start_states=_start_states(refs, humanoid)[:1])
    empty = [StartStates(np.full(r.qpos.shape, np.nan), np.full((r.num_frames, humanoid.model.nv), np.nan))
             for r in refs]
    with pytest.raises(ValueError, match="no take has a start state"):
        ImitationBatch(humanoid, refs, 1, cfg, start_states=empty)
    with pytest.raises(ValueError, match="probability"):
        dataclasses.replace(FORECAST_ENV, init_from_start=1.5)


def test_estimated_start_states_are_the_estimators_and_cached(embedded_dataset, tmp_path, monkeypatch, one_thread):
    """The training starts are the shipped estimator's state at the end of each 3rd window's context (the same
    function the evaluation's starts come from), NaN elsewhere; a second call reads the cache, another estimator's
    key makes it estimate again."""
    import egopose.pipelines.forecast as fc
    from egopose.infer.estimate import EstimationModel
    from egopose.infer.forecasters import estimate_past
    from egopose.pipelines.train import START_STATES_FILE, forecaster_start_states
    from egopose.pretrained import pretrained_dir

    est_dir = pretrained_dir("estimator")
    name = min((n for n in embedded_dataset.take_names if embedded_dataset.take(n).num_frames >= CONTEXT + HORIZON + 4),
               key=lambda n: embedded_dataset.take(n).num_frames)
    take = embedded_dataset.take(name)
    psi = _psi(embedded_dataset, [name])
    got = forecaster_start_states(tmp_path, embedded_dataset, [name], psi, est_dir, progress=False, echo=lambda m: None)
    rows = [s - 1 for s in range(CONTEXT, take.num_frames - HORIZON + 1, fc.START_STRIDE)]
    assert got[0].frames().tolist() == rows
    s = rows[-1] + 1
    from egopose.geometry import heading_angle

    _, q, v = estimate_past(EstimationModel.load(est_dir), psi[0][s - CONTEXT:s], take.qpos[s - CONTEXT, :2],
                            float(heading_angle(take.qpos[s - CONTEXT, 3:7])), embedded_dataset.fps)
    np.testing.assert_allclose(got[0].qpos[s - 1], q)
    np.testing.assert_allclose(got[0].qvel[s - 1], v)
    assert np.abs(got[0].qpos[s - 1, 7:] - take.qpos[s - 1, 7:]).max() > 1e-3   # an estimate, not the truth

    def boom(*a, **k):
        raise AssertionError("estimated again")

    monkeypatch.setattr(fc, "start_states", boom)
    again = forecaster_start_states(tmp_path, embedded_dataset, [name], psi, est_dir, progress=False,
                                    echo=lambda m: None)
    np.testing.assert_array_equal(again[0].qpos, got[0].qpos)
    with pytest.raises(AssertionError, match="estimated again"):
        forecaster_start_states(tmp_path, embedded_dataset, [name, name], psi * 2, est_dir, progress=False,
                                echo=lambda m: None)
    assert (tmp_path / START_STATES_FILE).exists()


def _count_estimations(monkeypatch) -> list:
    """Count the calls of the start-state estimation (:func:`egopose.pipelines.forecast.start_states`); the list
    grows by one per take estimated."""
    import egopose.pipelines.forecast as fc

    calls, real = [], fc.start_states

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(fc, "start_states", counted)
    return calls


def test_start_state_cache_is_keyed_by_psi(embedded_dataset, tmp_path, monkeypatch, one_thread):
    """Other ψ for the same takes (another encoder) must not reuse the cached start states."""
    from egopose.pipelines.train import forecaster_start_states
    from egopose.pretrained import pretrained_dir

    name = min((n for n in embedded_dataset.take_names if embedded_dataset.take(n).num_frames >= CONTEXT + HORIZON + 4),
               key=lambda n: embedded_dataset.take(n).num_frames)
    psi = _psi(embedded_dataset, [name])
    calls = _count_estimations(monkeypatch)
    est = pretrained_dir("estimator")
    forecaster_start_states(tmp_path, embedded_dataset, [name], psi, est, progress=False, echo=lambda m: None)
    forecaster_start_states(tmp_path, embedded_dataset, [name], psi, est, progress=False, echo=lambda m: None)
    assert len(calls) == 1
    forecaster_start_states(tmp_path, embedded_dataset, [name], [psi[0] + 1.0], est, progress=False,
                            echo=lambda m: None)
    assert len(calls) == 2


def test_warm_start_from_a_forecaster_copies_policy_value_and_filter(embedded_dataset, tmp_path, one_thread):
    """A forecasting run warm-started from another forecaster (other ψ, e.g. a retrained encoder) starts with its
    weights and z-filter exactly, and fresh optimisers and log."""
    src = _trainer(embedded_dataset, tmp_path / "src", iterations=1)
    src.train()
    tr = _trainer(embedded_dataset, tmp_path / "run", init_from=str(tmp_path / "src"), seed=9)
    assert tr.iteration == 0 and tr.warm_started_from.endswith("checkpoint") and not tr.log_rows
    for a, b in ((src.policy, tr.policy), (src.value, tr.value)):
        for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(x, y), k
    np.testing.assert_array_equal(tr.norm.mean, src.norm.mean)
    np.testing.assert_array_equal(tr.norm.var, src.norm.var)
    assert tr.norm.count == src.norm.count
    assert all(not st for st in tr.opt_pi.state.values())
    other = _cfg(embedded_dataset, tmp_path / "other", init_from=str(tmp_path / "src"))
    other = dataclasses.replace(other, net=dataclasses.replace(other.net, state_hidden=64))
    with pytest.raises(InputError, match="network config"):
        ForecastTrainer(other, psi=_psi(embedded_dataset, other.takes), progress=False)


def test_pretraining_fits_the_forecast_half_only(embedded_dataset, tmp_path, one_thread):
    """The supervised fit of Δ(ν, φ) learns the next state better than holding it (on smooth synthetic motion it
    must: the next state is the current one plus its velocity), leaves T and the buffers as they were, and is
    deterministic."""
    from egopose.rl.forecast_nets import ForecastPolicy
    from egopose.rl.forecast_pretrain import HeadPretrainConfig, pretrain_forecast_head, window_starts
    from egopose.sim.features import StateLayout

    assert window_starts([10, 5], 2, 4) == [(0, 2), (0, 3), (0, 4), (0, 5)]
    lay = StateLayout(4)
    rng = np.random.default_rng(0)
    t = np.arange(80)[:, None]
    states = [np.sin(0.1 * t + rng.uniform(0, 6, lay.size)) for _ in range(2)]  # (80, S) smooth
    psi = [rng.standard_normal((80, 8)).astype(np.float32) for _ in states]
    from egopose.rl.forecast_nets import ForecastNetConfig

    cfg = ForecastNetConfig(psi_dim=8, context_dim=16, state_hidden=16, head_hidden=(32,), tracker_hidden=(16,),
                            value_hidden=(16,))

    def fit(steps):
        torch.manual_seed(0)
        pol = ForecastPolicy(lay.size, 4, lay.hinge_pos.start, cfg)
        before = {k: v.clone() for k, v in pol.state_dict().items()}
        rows = pretrain_forecast_head(pol, states, psi, np.zeros(lay.size), np.full(lay.size, 0.5), 5.0, 5, 4,
                                      HeadPretrainConfig(steps=steps, batch=8, length=20, input_noise=0.0))
        return pol, before, rows

    pol, before, rows = fit(150)
    assert len(rows) == 150 and rows[0]["loss"] == pytest.approx(rows[0]["hold_loss"])  # Δ starts at 0
    assert np.mean([r["loss"] for r in rows[-10:]]) < 0.3 * np.mean([r["hold_loss"] for r in rows[-10:]])
    after = pol.state_dict()
    for k in before:
        same = torch.equal(before[k], after[k])
        assert same == (k.startswith("tracker.") or k in ("log_std", "target_scale")), k
    again, _, rows2 = fit(150)
    assert [r["loss"] for r in rows2] == [r["loss"] for r in rows]
    # the fused teacher-forced unroll is the cell step by step: a schedule whose own-input frames never come
    # (a cycle longer than the window) gives the same fit
    torch.manual_seed(0)
    looped = ForecastPolicy(lay.size, 4, lay.hinge_pos.start, cfg)
    rows3 = pretrain_forecast_head(looped, states, psi, np.zeros(lay.size), np.full(lay.size, 0.5), 5.0, 5, 4,
                                   HeadPretrainConfig(steps=20, batch=8, length=20, input_noise=0.0, gt_frames=25,
                                                      self_frames=1))
    np.testing.assert_allclose([r["loss"] for r in rows3], [r["loss"] for r in rows[:20]], rtol=1e-4)
    # auto-conditioned: the own-input frames' targets are relative to the forecast
    torch.manual_seed(0)
    ac = ForecastPolicy(lay.size, 4, lay.hinge_pos.start, cfg)
    rows4 = pretrain_forecast_head(ac, states, psi, np.zeros(lay.size), np.full(lay.size, 0.5), 5.0, 5, 4,
                                   HeadPretrainConfig(steps=60, batch=8, length=20, input_noise=0.0, gt_frames=3,
                                                      self_frames=3))
    # with Δ = 0 an own input holds the state, which drifts further from the truth than one ground-truth step
    assert rows4[0]["hold_loss"] > 2 * rows[0]["hold_loss"]
    assert np.mean([r["loss"] for r in rows4[-10:]]) < np.mean([r["hold_loss"] for r in rows4[-10:]])
    with pytest.raises(ValueError, match="nothing to pretrain"):
        pretrain_forecast_head(pol, states, psi, np.zeros(lay.size), np.ones(lay.size), 5.0, 5, 70,
                               HeadPretrainConfig(steps=1, length=20))


def test_a_pretrained_run_checkpoints_before_ppo_and_resumes_without_refitting(embedded_dataset, tmp_path,
                                                                               one_thread):
    from egopose.rl.forecast_trainer import PRETRAIN_LOG

    tr = _trainer(embedded_dataset, tmp_path / "run", pretrain_steps=3, iterations=1)
    log = (tmp_path / "run" / PRETRAIN_LOG).read_text().splitlines()
    assert log[0] == "step,loss,hold_loss" and len(log) == 4 and tr.iteration == 0
    w = tr.policy.head[-1].weight.detach().clone()
    assert w.abs().sum() > 0  # the head's zero start moved
    resumed = _trainer(embedded_dataset, tmp_path / "run", pretrain_steps=3, iterations=1)
    assert torch.equal(resumed.policy.head[-1].weight, w)
    (tmp_path / "run" / PRETRAIN_LOG).unlink()
    _trainer(embedded_dataset, tmp_path / "run", pretrain_steps=3, iterations=1)
    assert not (tmp_path / "run" / PRETRAIN_LOG).exists()  # a resume does not fit again
    resumed.train()
    assert resumed.iteration == 1


def test_head_regression_loss_by_hand():
    from egopose.rl.forecast_nets import head_regression_loss

    x = torch.tensor([[[0.0, 1.0], [2.0, 2.0]]])        # (1, 2, 2)
    x_next = torch.tensor([[[1.0, 1.0], [2.0, 5.0]]])
    delta = torch.tensor([[[1.0, 2.0], [0.0, 0.0]]])
    # step 1: Δ − (x* − x) = (0, 2); step 2: (0, −3)
    assert float(head_regression_loss(delta, x, x_next)) == pytest.approx((0 + 4 + 0 + 9) / 4)
    assert float(head_regression_loss(delta, x, x_next, torch.tensor([[True, False]]))) == pytest.approx(2.0)


def test_collected_regression_targets_are_the_references_next_frames(embedded_dataset, tmp_path, one_thread):
    from egopose.rl.normalizer import normalize

    tr = _trainer(embedded_dataset, tmp_path / "run")
    env, seen = tr.collector.env, {}
    reset = env.reset

    def spy():
        obs = reset()
        seen.update(take=env.take.copy(), start=env.start.copy())
        return obs

    env.reset = spy
    b = tr.collect()
    for i in range(env.n):  # each env's first sequence starts at its episode's first step
        m = int(np.flatnonzero(b["ep"] == i)[0])
        L = int(b["mask"][m].sum())
        k, s0 = seen["take"][i], seen["start"][i]
        want = normalize(tr.references[k].state[s0 + 1:s0 + 1 + L], tr.norm.mean, tr.norm.std, tr.norm.clip)
        np.testing.assert_allclose(b["x_next"][m, :L], want, atol=1e-5)


def test_head_loss_pulls_the_forecast_targets_to_the_next_states(embedded_dataset, tmp_path, one_thread):
    """With every advantage zero PPO's surrogate has no gradient: the policy moves only by the head's regression
    (head_loss > 0), and that regression's error on the batch falls; with head_loss = 0 nothing moves."""
    import copy

    from egopose.rl.forecast_nets import head_regression_loss
    from egopose.rl.recurrent import _tensors, recurrent_ppo_update, unroll_policy

    tr = _trainer(embedded_dataset, tmp_path / "run")
    b = tr.collect()
    b["adv"] = np.zeros_like(b["adv"])
    ppo = dataclasses.replace(tr.cfg.ppo, desired_kl=0.0, epochs=20)

    def regression_error(pol):
        t = _tensors(b)
        with torch.no_grad():
            _, delta = unroll_policy(pol, t["x"], t["q"], t["psi"][t["ep"]], (t["hp"], t["cp"]), with_head=True)
            return float(head_regression_loss(delta, t["x"], t["x_next"], t["mask"]))

    out = {}
    for w in (0.0, 10.0):
        pol, val = copy.deepcopy(tr.policy), copy.deepcopy(tr.value)
        before = {k: v.clone() for k, v in pol.state_dict().items()}
        opt_pi = torch.optim.Adam(pol.parameters(), lr=1e-3)
        opt_v = torch.optim.Adam(val.parameters(), lr=1e-3)
        stats = recurrent_ppo_update(pol, val, opt_pi, opt_v, b, ppo, np.random.default_rng(0), head_loss=w)
        assert np.isfinite(stats["head_mse"]) and stats["head_mse"] > 0
        moved = max(float((pol.state_dict()[k] - before[k]).abs().max()) for k in before)
        out[w] = (moved, regression_error(pol))
    start = regression_error(tr.policy)
    assert out[0.0][0] == 0.0 and out[0.0][1] == pytest.approx(start)
    assert out[10.0][0] > 0 and out[10.0][1] < 0.9 * start
    with pytest.raises(ValueError, match="head_loss"):
        _trainer(embedded_dataset, tmp_path / "bad", head_loss=-1.0)


def test_estimated_starts_only_for_the_chosen_takes(embedded_dataset, tmp_path, monkeypatch, one_thread):
    """``estimate`` leaves the unflagged takes without start states (every row NaN, the estimator not run on them),
    keeps the flagged take's states those of an unmasked call, and keys the cache by the mask."""
    from egopose.pipelines.train import forecaster_start_states
    from egopose.pretrained import pretrained_dir

    names = _takes(embedded_dataset)
    psi = _psi(embedded_dataset, names)
    est = pretrained_dir("estimator")
    calls = _count_estimations(monkeypatch)
    quiet = dict(progress=False, echo=lambda m: None)
    got = forecaster_start_states(tmp_path / "m", embedded_dataset, names, psi, est, estimate=[True, False], **quiet)
    assert len(calls) == 1
    T = [embedded_dataset.take(n).num_frames for n in names]
    assert got[1].qpos.shape == (T[1], 59) and got[1].qvel.shape == (T[1], 58)
    assert np.isnan(got[1].qpos).all() and np.isnan(got[1].qvel).all() and got[1].frames().size == 0
    full = forecaster_start_states(tmp_path / "m", embedded_dataset, names, psi, est, **quiet)  # other key: again
    assert len(calls) == 3
    np.testing.assert_array_equal(got[0].qpos, full[0].qpos)
    assert full[1].frames().size > 0
    with pytest.raises(ValueError, match="one flag per take"):
        forecaster_start_states(tmp_path / "m", embedded_dataset, names, psi, est, estimate=[True], **quiet)


def test_take_weights_reach_the_forecasting_env_and_its_config(embedded_dataset, tmp_path, one_thread):
    """``take_weights`` scale each take's episode-start probability (∝ frames × weight) and survive the config's
    JSON round trip (a resume)."""
    from egopose.rl.forecast_trainer import config_from_json
    from egopose.sim.env import take_probabilities

    tr = _trainer(embedded_dataset, tmp_path / "run", take_weights=(1.0, 3.0))
    lengths = np.array([r.num_frames for r in tr.references], dtype=float)
    np.testing.assert_allclose(tr.collector.env._take_p, take_probabilities(lengths, np.array([1.0, 3.0])))
    assert tr.collector.env._take_p[1] / tr.collector.env._take_p[0] == pytest.approx(3 * lengths[1] / lengths[0])
    assert config_from_json(dataclasses.asdict(tr.cfg)) == tr.cfg
    plain = _trainer(embedded_dataset, tmp_path / "plain")
    np.testing.assert_allclose(plain.collector.env._take_p, lengths / lengths.sum())


def test_pool_options_reach_the_run_and_bad_subjects_are_refused(embedded_dataset, tmp_path, monkeypatch, capsys):
    """``--estimated-start-subjects`` and ``--balance-people`` reach the run; a subject with no training take, or the
    option without ``--start-from-estimate``, is one error naming it, exit 2, nothing written."""
    import egopose.pipelines as P
    from egopose.cli import main

    seen = []
    real = P.train_forecaster
    monkeypatch.setattr(P, "train_forecaster", lambda out, data, held, init, enc, run, progress: seen.append(run))
    assert main(["train", "forecaster", "--out", "x", "--start-from-estimate", "0.5", "--leave-out-takes", "a", "b",
                 "--estimated-start-subjects", "47", "69", "--balance-people", "0.5"]) in (0, None)
    assert main(["train", "forecaster", "--out", "x"]) in (0, None)
    assert (seen[0].estimated_start_subjects, seen[0].person_balance, seen[0].leave_out_takes) == (
        ("47", "69"), 0.5, ("a", "b"))
    assert (seen[1].estimated_start_subjects, seen[1].person_balance, seen[1].leave_out_takes) == (None, 0.0, ())
    monkeypatch.setattr(P, "train_forecaster", real)
    capsys.readouterr()
    for extra, msg in ((["--start-from-estimate", "0.5", "--estimated-start-subjects", "16"], "'16' has no training"),
                       (["--estimated-start-subjects", "47"], "needs --start-from-estimate"),
                       (["--leave-out-takes", "cmu016_train0"], "'cmu016_train0' is not a training take")):
        out = tmp_path / "model"
        assert main(["train", "forecaster", "--data", str(embedded_dataset.path), "--out", str(out), "--quiet",
                     *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
        assert not out.exists()


def test_left_out_takes_are_not_trained_on(embedded_dataset, tmp_path, monkeypatch):
    """``leave_out_takes`` removes those takes from the training takes the run reads (and nothing else)."""
    import egopose.rl.forecast_trainer as ft
    from egopose.data.protocols import training_takes
    from egopose.pipelines.train import ForecastRun, train_forecaster

    read = []

    class Stop(Exception):
        pass

    def fake_psi(ds, takes, enc, family="lab"):
        read.append(list(takes))
        raise Stop

    monkeypatch.setattr(ft, "load_training_psi", fake_psi)
    all_takes = training_takes(embedded_dataset, "16")
    for left in ((), (all_takes[1],)):
        with pytest.raises(Stop):
            train_forecaster(tmp_path / f"m{len(left)}", embedded_dataset.path, "16",
                             run=ForecastRun(leave_out_takes=left), progress=False, echo=lambda m: None)
    assert read == [all_takes, [n for n in all_takes if n != all_takes[1]]]
