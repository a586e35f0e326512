"""The forecasting policy's networks (paper Sec. 3.2): π(a_t | ν_t, φ) and its value, with a tracker warm start.

* φ ∈ R^128, the visual context: a forward LSTM over ψ_{−f:0} of the past f = 30 frames (its last output); it is
  computed once per rollout and kept fixed for every t (:meth:`ForecastPolicy.context`).
* ν_t ∈ R^128: a forward LSTM over the state forecasts z_{1:t} so far — the simulated humanoid's own states in its
  local heading frame (:func:`egopose.sim.features.state_vector`), z-filtered (:meth:`ForecastPolicy.step`).
* The action (PD targets of every hinge) is Gaussian with a fixed σ, like the other policies. Its mean is built in
  two stages, so that a trained *tracking* policy (π(a | s_t, z^ref_{t+1}), residual actions on the reference) can
  initialise the second:

      x̂_{t+1} = x_t + Δ(ν_t, φ)                          the forecast next target state (z-filtered units)
      μ_t     = q_t + σ_q ⊙ Δ_q  +  T([x_t, x̂_{t+1}])     PD targets: the target's joint angles + the tracker's correction

  with x_t the z-filtered z_t, q_t its raw hinge angles, Δ_q / σ_q the hinge rows of Δ / their fixed scale
  (:attr:`ForecastPolicy.target_scale`), and T a (300, 200) ReLU MLP shaped like the tracker. With
  ``velocity_lead`` (for a tracker trained with PD towards a target velocity, ``EnvConfig.velocity_target``) the mean
  also carries that law's ctrl offset for the forecast's own hinge velocities,
  μ_t += L ⊙ (q̇_t + σ_q̇ ⊙ Δ_q̇), L = kd/kp per hinge (:attr:`ForecastPolicy.lead`): the torque of
  τ = kp(a − q) + kd(q̂̇_{t+1} − q̇) on a plain PD env. With ``step_lead`` (for a tracker trained with PD towards
  the velocity of the step into its target, ``EnvConfig.velocity_target_step``) the offset is that law's for the
  forecast's own step, μ_t += L ⊙ r (q̂_{t+1} − q_t), r the policy rate (1/s, :attr:`ForecastPolicy.step_rate`)
  and q̂_{t+1} = q_t + σ_q ⊙ Δ_q the forecast target's joint angles: the tracker steered to its reference's step,
  (q^ref_f − q^ref_{f−1}) r, and here the forecast is the reference and the humanoid stands where it starts.
  Decision: the step starts at the humanoid's q_t, not at the last forecast target q̂_t — q̂_{t+1} − q̂_t holds the
  humanoid's own motion q_t − q_{t−1} (the target is relative to the state), so that lead would cancel the PD's
  damping of every moving joint; measured, a rollout with it flails within a second (docs/forecasting.md). With
  ``wrench_dim`` = 6 (a tracker trained with residual force control, ``EnvConfig.residual_force``; not in the
  paper) T's last 6 outputs are the root wrench's action, passed on as they are. Δ's last layer starts at zero, so
  the untrained policy asks the tracker to hold the current state; :func:`warm_start_from_tracker` copies the
  tracker's weights into T, folding the z-filter of its reference half into T's first layer.

The value V(ν^V_t, φ^V, x_t, t/T) has its own two LSTMs (rsl_rl's recurrent actor-critic keeps separate memories
too) and reads the forecast step t/T: the decayed reward of Eq. 7 depends on it. It is not part of the policy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from egopose.rl.networks import mlp
from egopose.sim.features import StateLayout


@dataclass(frozen=True)
class ForecastNetConfig:
    """Sizes of the forecasting networks (paper: 128-d φ and ν; MLPs (300, 200))."""

    psi_dim: int = 128
    context_dim: int = 128              # φ
    state_hidden: int = 128             # ν
    head_hidden: tuple[int, ...] = (300, 200)     # Δ(ν, φ)
    tracker_hidden: tuple[int, ...] = (300, 200)  # T(x_t, x̂_{t+1}); the tracker's own sizes for a warm start
    value_hidden: tuple[int, ...] = (300, 200)
    velocity_lead: bool = False         # PD towards the forecast's hinge velocities too (a velocity-target tracker)
    step_lead: bool = False             # PD towards the forecast's step velocity (a --velocity-target-step tracker)
    wrench_dim: int = 0                 # root wrench actions after the hinges' (6: a residual-force tracker)

    def __post_init__(self):
        if self.velocity_lead and self.step_lead:
            raise ValueError("velocity_lead and step_lead are two target-velocity laws; choose one")
        if not isinstance(self.wrench_dim, int) or isinstance(self.wrench_dim, bool) or self.wrench_dim not in (0, 6):
            raise ValueError(f"wrench_dim is 0 or 6 (a root force and torque), got {self.wrench_dim!r}")
        for name in ("psi_dim", "context_dim", "state_hidden"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("head_hidden", "tracker_hidden", "value_hidden"):
            object.__setattr__(self, name, tuple(int(h) for h in getattr(self, name)))

    @classmethod
    def from_dict(cls, d: dict) -> "ForecastNetConfig":
        import dataclasses

        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown network settings: {', '.join(sorted(unknown))}")
        return cls(**d)


Hidden = tuple[torch.Tensor, torch.Tensor]


@functools.lru_cache(maxsize=None)
def _lstm_shell(input_size: int, hidden_size: int) -> nn.LSTM:
    """A one-layer batch-first LSTM whose own parameters are never used (:func:`unroll_cell` substitutes a cell's)."""
    return nn.LSTM(input_size, hidden_size, batch_first=True)


def unroll_cell(cell: nn.LSTMCell, x: torch.Tensor, hc: Hidden | None = None) -> torch.Tensor:
    """The outputs of an LSTM cell stepped over a sequence, computed as one fused ``nn.LSTM`` that uses the cell's
    own parameters (the same function, gradients reach the cell). x (B, L, I), hc: (B, Hd) twice or None (zeros)
    -> (B, L, Hd)"""
    lstm = _lstm_shell(cell.input_size, cell.hidden_size)
    params = {"weight_ih_l0": cell.weight_ih, "weight_hh_l0": cell.weight_hh, "bias_ih_l0": cell.bias_ih,
              "bias_hh_l0": cell.bias_hh}
    state = None if hc is None else (hc[0][None].contiguous(), hc[1][None].contiguous())
    return torch.func.functional_call(lstm, params, (x,) if state is None else (x, state))[0]


def context_vector(lstm: nn.LSTM, psi: torch.Tensor) -> torch.Tensor:
    """φ: the last output of a forward LSTM over ψ_{−f:0}. psi (B, f, D) -> (B, C)"""
    out, _ = lstm(psi)
    return out[:, -1]


class ForecastPolicy(nn.Module):
    """π(a_t | ν_t, φ): see the module docstring. State size S, hinges H (``hinge_pos`` = the hinge rows of z)."""

    def __init__(self, state_dim: int, num_hinges: int, hinge_start: int, cfg: ForecastNetConfig = ForecastNetConfig(),
                 action_std: float = 0.1):
        super().__init__()
        self.cfg, self.state_dim, self.num_hinges, self.hinge_start = cfg, state_dim, num_hinges, hinge_start
        self.ctx = nn.LSTM(cfg.psi_dim, cfg.context_dim, batch_first=True)
        self.cell = nn.LSTMCell(state_dim, cfg.state_hidden)
        self.head = mlp(cfg.state_hidden + cfg.context_dim, cfg.head_hidden, state_dim)
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)       # Δ = 0: the first target is the current state
        self.tracker = mlp(2 * state_dim, cfg.tracker_hidden, num_hinges + cfg.wrench_dim)
        nn.init.zeros_(self.tracker[-1].bias)
        self.tracker[-1].weight.data.mul_(0.1)   # like GaussianPolicy: start near the zero correction
        self.register_buffer("log_std", torch.full((num_hinges + cfg.wrench_dim,), math.log(action_std)))
        self.register_buffer("target_scale", torch.ones(num_hinges))  # σ_q: raw radians per z-filtered unit
        layout = StateLayout(num_hinges)
        if layout.size != state_dim or layout.hinge_pos.start != hinge_start:
            raise ValueError(f"a state of {state_dim} numbers with hinges from {hinge_start} is not the humanoid's "
                             f"layout ({layout.size}, {layout.hinge_pos.start})")
        self.hinge_vel = layout.hinge_vel
        if cfg.velocity_lead or cfg.step_lead:
            self.register_buffer("lead", torch.zeros(num_hinges))              # L = kd/kp (s); set by the trainer
        if cfg.velocity_lead:
            self.register_buffer("target_vel_scale", torch.ones(num_hinges))   # σ_q̇: rad/s per z-filtered unit
        if cfg.step_lead:
            self.register_buffer("step_rate", torch.tensor(30.0))              # r: policy steps per second

    @property
    def action_dim(self) -> int:
        """PD targets of every hinge, then the root wrench's ``cfg.wrench_dim`` numbers."""
        return self.num_hinges + self.cfg.wrench_dim

    @property
    def hinges(self) -> slice:
        return slice(self.hinge_start, self.hinge_start + self.num_hinges)

    def context(self, psi: torch.Tensor) -> torch.Tensor:
        """φ of ψ_{−f:0}. psi (B, f, D) -> (B, C)"""
        return context_vector(self.ctx, psi)

    def raw_inputs(self, z):
        """What :meth:`step` reads of the raw state besides x: the hinge angles, and with ``velocity_lead`` also
        the hinge velocities. z (B, S) -> (B, H) or (B, 2H), a NumPy array or tensor as given."""
        q = z[:, self.hinges]
        if not self.cfg.velocity_lead:
            return q
        v = z[:, self.hinge_vel]
        return torch.cat([q, v], dim=-1) if isinstance(z, torch.Tensor) else np.concatenate([q, v], axis=1)

    def initial_state(self, batch: int) -> Hidden:
        """ν's LSTM state before z_1: zeros. Shapes: (B, 128) twice."""
        z = torch.zeros(batch, self.cfg.state_hidden)
        return z, z.clone()

    def step(self, x: torch.Tensor, q: torch.Tensor, phi: torch.Tensor, hc: Hidden) -> tuple[torch.Tensor, Hidden]:
        """One forecast step: ν_t = LSTM(x_t | hc), then the action mean μ_t.

        x (B, S): z-filtered z_t; q: :meth:`raw_inputs` of z_t ((B, H) raw hinge angles, or (B, 2H) angles and
        velocities); phi (B, C); hc: the LSTM state after
        z_{1:t−1}. Returns (μ_t (B, A), the LSTM state after z_t); A = :attr:`action_dim`."""
        h, c = self.cell(x, hc)
        return self.mean_of_head(x, q, self.head(torch.cat([h, phi], dim=-1))), (h, c)

    def target_angles(self, q: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """q̂_{t+1} = q_t + σ_q ⊙ Δ_q: the joint angles the forecast target asks for. q (B, H or 2H), Δ (B, S) -> (B, H)"""
        return q[:, :self.num_hinges] + self.target_scale * delta[:, self.hinges]

    def mean_of_head(self, x: torch.Tensor, q: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """μ_t of the head's output Δ (B, S) at x (B, S), q = :meth:`raw_inputs` (B, H or 2H) -> (B, A)."""
        H = self.num_hinges
        target = self.target_angles(q, delta)
        out = self.tracker(torch.cat([x, x + delta], dim=-1))
        mean = target + out[:, :H]
        if self.cfg.velocity_lead:
            mean = mean + self.lead * (q[:, H:] + self.target_vel_scale * delta[:, self.hinge_vel])
        elif self.cfg.step_lead:
            mean = mean + self.lead * self.step_rate * (target - q[:, :H])
        return torch.cat([mean, out[:, H:]], dim=-1) if self.cfg.wrench_dim else mean

    def head_output_per_raw(self, jac: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        """A Jacobian w.r.t. the head's output (H, S) as one w.r.t. the raw target state ẑ (Δ = (ẑ − z)/s)."""
        return jac / std[None, :]

    def log_prob_of_mean(self, mean: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """log π(act) under N(mean, diag σ²). mean, act (..., A) -> (...)"""
        z = (act - mean) / self.log_std.exp()
        return (-0.5 * z.pow(2) - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def head_regression_loss(delta: torch.Tensor, x: torch.Tensor, x_next: torch.Tensor,
                         mask: torch.Tensor | None = None) -> torch.Tensor:
    """The forecast half's regression objective (not in the paper): mean ‖Δ_t − (x*_{t+1} − x_t)‖² per state
    number, over the real steps — the head asked for the true next state from wherever the input stands.

    delta, x, x_next (..., S): the head's output, its input state and the true next state, all z-filtered; mask
    (...) of real steps (None: all). -> scalar. Used by the supervised pretraining (teacher-forced inputs) and,
    with ``ForecastTrainConfig.head_loss``, beside PPO on the states the rollouts visited."""
    err = (delta - (x_next - x)).pow(2)
    if mask is None:
        return err.mean()
    return err[mask].mean()


class ForecastValue(nn.Module):
    """V(ν^V_t, φ^V, x_t, t/T): own context and state LSTMs, an MLP (300, 200). Shapes like :class:`ForecastPolicy`."""

    def __init__(self, state_dim: int, cfg: ForecastNetConfig = ForecastNetConfig()):
        super().__init__()
        self.cfg = cfg
        self.ctx = nn.LSTM(cfg.psi_dim, cfg.context_dim, batch_first=True)
        self.cell = nn.LSTMCell(state_dim, cfg.state_hidden)
        self.net = mlp(cfg.state_hidden + cfg.context_dim + state_dim + 1, cfg.value_hidden, 1)

    def context(self, psi: torch.Tensor) -> torch.Tensor:
        """φ^V of ψ_{−f:0}. psi (B, f, D) -> (B, C)"""
        return context_vector(self.ctx, psi)

    def initial_state(self, batch: int) -> Hidden:
        z = torch.zeros(batch, self.cfg.state_hidden)
        return z, z.clone()

    def step(self, x: torch.Tensor, tau: torch.Tensor, phi: torch.Tensor, hc: Hidden) -> tuple[torch.Tensor, Hidden]:
        """x (B, S), tau (B,) = t/T, phi (B, C) -> (V (B,), the LSTM state after x)."""
        h, c = self.cell(x, hc)
        return self.net(torch.cat([h, phi, x, tau[:, None]], dim=-1)).squeeze(-1), (h, c)

    def peek(self, x: torch.Tensor, tau: torch.Tensor, phi: torch.Tensor, hc: Hidden) -> torch.Tensor:
        """V of a next state without keeping the LSTM state (bootstrapping a cut episode). -> (B,)"""
        return self.step(x, tau, phi, hc)[0]


def warm_start_from_tracker(policy: ForecastPolicy, tracker: dict[str, torch.Tensor], mean: torch.Tensor,
                            std: torch.Tensor, tracker_mean: torch.Tensor, tracker_std: torch.Tensor) -> None:
    """Initialise T from a tracking policy's MLP (state dict ``net.<k>.*`` reading [z_t, z^ref_{t+1}], 2S inputs).

    The tracker reads both halves through its own z-filter (``tracker_mean``, ``tracker_std``: (2S,)); ours reads
    x_t and x̂_{t+1} through one filter (``mean``, ``std``: (S,)). Since (ẑ − m_ref)/s_ref = x̂ · s/s_ref +
    (m − m_ref)/s_ref, the first layer becomes W' = W · diag(s/s_ref), b' = b + W (m − m_ref)/s_ref (both halves), so
    T computes the tracker's correction for the target ẑ exactly (up to the ±5 clipping). The target's hinge scale
    σ_q is set to s's hinge rows, so the PD base q_t + σ_q Δ_q is the joint angles of the target ẑ (and σ_q̇ to its
    hinge-velocity rows with ``velocity_lead``: q̇_t + σ_q̇ Δ_q̇ is the target's hinge velocities)."""
    sd = policy.tracker.state_dict()
    keys = [k for k in tracker if k.startswith("net.") and k.endswith(".weight")]
    if len(keys) != len(sd) // 2:
        raise ValueError(f"the tracker has {len(keys)} layers, the forecaster's T {len(sd) // 2}")
    for k in sd:
        src = tracker["net." + k]
        if tuple(src.shape) != tuple(sd[k].shape):
            raise ValueError(f"tracker net.{k} has shape {tuple(src.shape)}, T needs {tuple(sd[k].shape)}")
        sd[k] = src.detach().clone().float()
    w, b = sd["0.weight"].double(), sd["0.bias"].double()
    m2 = torch.cat([mean, mean]).double()
    s2 = torch.cat([std, std]).double()
    scale = s2 / tracker_std.double()
    shift = (m2 - tracker_mean.double()) / tracker_std.double()
    sd["0.bias"] = (b + w @ shift).float()
    sd["0.weight"] = (w * scale[None, :]).float()
    policy.tracker.load_state_dict(sd)
    policy.target_scale.copy_(std[policy.hinges].float())
    if policy.cfg.velocity_lead:
        policy.target_vel_scale.copy_(std[policy.hinge_vel].float())
