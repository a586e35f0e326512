"""State regressor shapes and learning on a toy problem; PoseReg integration by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from egopose.geometry import heading_angle
from egopose.models.regressor import (RegressorConfig, RegressorTrainConfig, StateRegressor, StateScaler,
                                      integrate_states, state_std_floor, train_regressor, validation_dims)
from egopose.sim.features import StateLayout, state_vector


def test_shapes_and_bidirectional_context():
    torch.manual_seed(0)
    f = StateRegressor(RegressorConfig(feature_dim=8, context_dim=16, hidden=(32,), state_dim=5))
    psi = torch.randn(2, 4, 8)
    out = f(psi)
    assert out.shape == (2, 4, 5) and f(torch.randn(3, 50, 8)).shape == (3, 50, 5)
    # the context at frame 0 depends on the future (backward direction) — a BiLSTM, as the paper's
    psi2 = psi.clone()
    psi2[:, -1] += 10.0
    assert not torch.allclose(f(psi2)[:, 0], out[:, 0])


def test_learns_a_toy_mapping():
    torch.manual_seed(1)
    rng = np.random.default_rng(0)
    psi = torch.tensor(rng.normal(size=(8, 40, 6)), dtype=torch.float32)
    target = torch.cumsum(psi[..., :2], dim=1) / 5.0  # needs memory: an integral of the input
    f = StateRegressor(RegressorConfig(feature_dim=6, context_dim=32, hidden=(64,), state_dim=2))
    opt = torch.optim.Adam(f.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss = (f(psi) - target).pow(2).mean()
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.2 * first


def test_scaler_round_trip():
    z = np.random.default_rng(2).normal(3, 2, (100, 4))
    s = StateScaler.fit(z)
    np.testing.assert_allclose(s.decode(s.encode(z)), z)


def test_std_floor_per_block_by_hand():
    """Two hinges (S = 15): a hinge angle that never moves is standardised by half its block's median std."""
    rng = np.random.default_rng(3)
    z = rng.normal(0, 1, (4000, 15))
    lay = StateLayout(2)
    z[:, lay.hinge_pos] = np.stack([rng.normal(0, 0.2, 4000), np.full(4000, 0.7)], axis=1)  # one still hinge
    floor = state_std_floor(z, 0.5)
    assert floor.shape == (15,)
    np.testing.assert_allclose(floor[lay.hinge_pos], 0.5 * np.median(z[:, lay.hinge_pos].std(0)))
    np.testing.assert_allclose(floor[lay.hinge_vel], 0.5 * np.median(z[:, lay.hinge_vel].std(0)))
    s = StateScaler.fit(z, floor)
    assert np.isclose(s.std[lay.hinge_pos][1], 0.05, rtol=0.05)    # 0.5 × median(0.2, 0) = 0.05, not 1e-3
    assert np.isclose(s.std[lay.hinge_pos][0], 0.2, rtol=0.05)     # a moving one keeps its own std
    np.testing.assert_allclose(s.decode(s.encode(z)), z)
    assert np.all(StateScaler.fit(z).std[lay.hinge_pos][1] == 1e-3)  # without a floor: the old 1e-3


def test_std_floor_is_used_by_training_and_off_by_default():
    rng = np.random.default_rng(4)
    seqs = [(rng.normal(size=(40, 6)).astype(np.float32), rng.normal(size=(40, 15))) for _ in range(2)]
    for z in (z for _, z in seqs):
        z[:, 5] = 0.3                                                   # a still hinge angle
    cfg = dict(steps=2, window=10, pad=2, batch=2)
    off = train_regressor(seqs, RegressorTrainConfig(**cfg))
    on = train_regressor(seqs, RegressorTrainConfig(**cfg, std_floor=0.5))
    assert off.z_scaler.std[5] == 1e-3 and on.z_scaler.std[5] > 0.1


def test_pose_validation_ignores_velocity_spikes():
    """With val_on="pose" the validation error sums the root tilt and hinge angles only: a spike in a
    velocity dimension of the validation take changes the "state" criterion and leaves the "pose" one."""
    lay = StateLayout(2)
    assert validation_dims(15, "pose").tolist() == [1, 2, 3, 4, 5, 6]
    assert validation_dims(15, "state").tolist() == list(range(15))
    rng = np.random.default_rng(5)
    seqs = [(rng.normal(size=(40, 6)).astype(np.float32), rng.normal(size=(40, 15))) for _ in range(2)]
    val = (rng.normal(size=(30, 6)).astype(np.float32), rng.normal(size=(30, 15)))
    spiked = (val[0], val[1].copy())
    spiked[1][7, lay.hinge_vel] = 50.0                                  # a join between two clips
    cfg = dict(steps=2, window=10, pad=2, batch=2)
    runs = {(on, name): train_regressor(seqs, RegressorTrainConfig(**cfg, val_on=on), val=[v], eval_every=1).history
            for on in ("state", "pose") for name, v in (("clean", val), ("spiked", spiked))}
    vals = lambda h: [r["val"] for r in h if "val" in r]
    np.testing.assert_allclose(vals(runs["pose", "clean"]), vals(runs["pose", "spiked"]), rtol=1e-6)
    assert vals(runs["state", "spiked"])[0] > vals(runs["state", "clean"])[0] + 10
    assert vals(runs["pose", "clean"])[0] < vals(runs["state", "clean"])[0]   # fewer dimensions summed
    with pytest.raises(ValueError):
        RegressorTrainConfig(val_on="velocity")


def test_posereg_reproduces_a_reference_from_its_own_states(embedded_dataset):
    """Integrating the exact states of a take gives back its path and heading (up to integration error)."""
    t = embedded_dataset.take("cmu047_train0")
    lay = StateLayout(t.qpos.shape[1] - 7)
    z = state_vector(t.qpos, t.qvel)
    q = integrate_states(z, lay, 30.0, start_xy=t.qpos[0, :2], start_heading=float(heading_angle(t.qpos[0, 3:7])))
    np.testing.assert_allclose(q[:, 7:], t.qpos[:, 7:])
    np.testing.assert_allclose(q[:, 2], t.qpos[:, 2])
    drift = np.linalg.norm(q[:, :2] - t.qpos[:, :2], axis=1)
    assert drift[:30].max() < 0.05 and drift.max() < 0.5  # forward differences: small, slowly growing
    dh = np.angle(np.exp(1j * (heading_angle(q[:, 3:7]) - heading_angle(t.qpos[:, 3:7]))))
    assert np.abs(dh).max() < 0.1


def test_posereg_by_hand():
    lay = StateLayout(1)
    z = np.zeros((3, lay.size))
    z[:, lay.root_height] = 0.9
    z[:, lay.root_quat] = [1, 0, 0, 0]
    z[:, lay.root_linvel] = [3.0, 0, 0]       # 3 m/s forward
    z[:, lay.root_angvel] = [0, 0, 15.0]      # 15 rad/s yaw -> 0.5 rad per frame
    q = integrate_states(z, lay, 30.0)
    np.testing.assert_allclose(q[1, :2], [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(q[2, :2], [0.1 + 0.1 * np.cos(0.5), 0.1 * np.sin(0.5)], atol=1e-12)
    assert heading_angle(q[2, 3:7]) == pytest.approx(1.0)


def test_window_context_sees_exactly_its_window_and_round_trips(tmp_path):
    """φ_t of the "window" context depends on ψ_{t−W..t+W} and nothing else; a trained F with it saves and
    loads to the same predictions; streaming refuses it (it runs the BiLSTM's state)."""
    from egopose.models.regressor import load_regressor, save_regressor
    from egopose.stream.context import LookaheadContext

    torch.manual_seed(0)
    W, t = 3, 10
    net = StateRegressor(RegressorConfig(feature_dim=6, context_dim=8, hidden=(16,), state_dim=15, context="window",
                                         half_window=W)).eval()
    psi = torch.randn(1, 25, 6)
    phi = net.context(psi)
    assert phi.shape == (1, 25, 8)
    for k, inside in ((t + W, True), (t - W, True), (t + W + 1, False), (t - W - 1, False)):
        p2 = psi.clone()
        p2[0, k] += 5.0
        changed = not torch.allclose(net.context(p2)[0, t], phi[0, t])
        assert changed == inside, (k, inside)
    with pytest.raises(ValueError):
        RegressorConfig(context="transformer")
    rng = np.random.default_rng(6)
    seqs = [(rng.normal(size=(40, 6)).astype(np.float32), rng.normal(size=(40, 15))) for _ in range(2)]
    mcfg = RegressorConfig(feature_dim=6, state_dim=15, context="window", half_window=W)
    tr = train_regressor(seqs, RegressorTrainConfig(steps=2, window=10, pad=2, batch=2), mcfg)
    save_regressor(tmp_path / "f", tr)
    back = load_regressor(tmp_path / "f")
    assert back.net.cfg.context == "window" and back.net.cfg.half_window == W
    np.testing.assert_allclose(back.predict(seqs[0][0])[0], tr.predict(seqs[0][0])[0], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="BiLSTM"):
        LookaheadContext(back)
