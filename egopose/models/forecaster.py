"""The forecasting model folder and the control forecaster ("ours", paper Sec. 3.2) behind :class:`PoseForecaster`.

Layout (``MODEL/``)::

    model.json    dataset, held-out subject, training takes, the ψ encoder (path and weights sha256), f, horizon;
                  optionally ``action_filter``: α of a test-time low-pass of the PD targets, and
                  ``action_filter_upper``: its α on the trunk, neck, head and arm hinges alone (each overrides the
                  trained env's; not in the paper)
    encoder/      the flow encoder whose ψ it reads (or the folder ``model.json``'s ``encoder`` names, relative to
                  this one: the shipped models share ``egopose/pretrained/forecast_encoder/``)
    policy/       the recurrent PPO run (``policy/checkpoint/`` while training; an exported model may hold the
                  checkpoint files directly): π(a | ν, φ), V, z-filter, config, log

``egopose train forecaster`` writes it (:func:`write_model_meta`, then :class:`~egopose.rl.forecast_trainer.ForecastTrainer`
on ``MODEL/policy``). :func:`load_forecaster` reads it back, validated, as a :class:`ControlForecaster`.

Decision — no fail-safe in forecasting (the paper has none for it): when the humanoid falls during a forecast, the
simulation goes on (the forecast shows the fall and what follows); ``fell_at`` records the first frame at which the
env's fall check (head below ``head_z_min`` − the trained fall margin) fired.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from egopose.errors import InputError
from egopose.infer.forecast import ForecastInput, ForecastOutput
from egopose.io import read_json, reading, write_json
from egopose.rl.checkpoint import (CONFIG_FILE, POLICY_FILE, checkpoint_dir, read_config, read_normalizer,
                                   read_state, read_state_dicts)
from egopose.rl.forecast_nets import ForecastPolicy
from egopose.rl.forecast_trainer import config_from_json
from egopose.rl.normalizer import normalize, std_from_var

MODEL_FILE = "model.json"
POLICY_SUBDIR = "policy"


def write_model_meta(model_dir: str | Path, meta: dict) -> None:
    """``MODEL/model.json`` (atomically)."""
    Path(model_dir).mkdir(parents=True, exist_ok=True)
    write_json(Path(model_dir) / MODEL_FILE, meta)


def read_model_meta(model_dir: str | Path) -> dict:
    """``MODEL/model.json``, validated (keys and kinds); a missing file is an :class:`InputError` naming it."""
    f = Path(model_dir) / MODEL_FILE
    if not f.exists():
        raise InputError(f, "missing: not a forecasting model folder (train one: 'egopose train forecaster --out DIR')")
    meta = read_json(f)
    for key, kind in (("dataset", str), ("held_out_subject", str), ("training_takes", list), ("context_frames", int)):
        if not isinstance(meta.get(key), kind):
            raise InputError(f, f"wrong keys or values: {key} must be {kind.__name__}, got {meta.get(key)!r}")
    return meta


@dataclass
class ControlForecaster:
    """The forecasting policy under physics: :meth:`forecast` rolls its mean action out from the start state.

    ``policy``: the trained :class:`~egopose.rl.forecast_nets.ForecastPolicy`; ``obs_mean``, ``obs_std`` (S,): its
    z-filter; ``env``: the :class:`~egopose.sim.env.EnvConfig` it trained with (substeps, fall margin)."""

    policy: ForecastPolicy
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip: float
    env: object
    path: Path
    meta: dict
    name: str = "ours"
    encoder: object = None  # the TrainedEncoder of its ψ, from the model folder (None: the estimator's, checked)

    @property
    def encoder_sha256(self) -> str | None:
        """The sha256 of the ψ encoder's weights it trained on (``model.json``), if recorded."""
        return self.meta.get("encoder_sha256")

    def __post_init__(self):
        from egopose.humanoid.model import Humanoid

        self.humanoid = Humanoid.load()

    @torch.no_grad()
    def forecast(self, inp: ForecastInput) -> ForecastOutput:
        """The next ``inp.horizon`` poses (world frame), the first frame the humanoid fell at, and (a residual-force
        policy) the root force of each frame. qpos (horizon, nq)"""
        from egopose.sim.env import ImitationBatch, inference_env_config
        from egopose.sim.reference import reference_features

        h, pol = self.humanoid, self.policy
        psi = np.asarray(inp.psi_context, dtype=np.float32)
        if psi.shape[1] != pol.cfg.psi_dim:
            raise ValueError(f"psi_context has {psi.shape[1]} features, the forecaster reads {pol.cfg.psi_dim}")
        if inp.qpos0.size != h.model.nq or inp.qvel0.size != h.model.nv:
            raise ValueError(f"qpos0/qvel0 have {inp.qpos0.size}/{inp.qvel0.size} entries, the humanoid "
                             f"{h.model.nq}/{h.model.nv}")
        q0, v0 = np.asarray(inp.qpos0, float), np.asarray(inp.qvel0, float)
        # the env needs a reference: the start state's, used for nothing but the fall threshold (head_z_min)
        ref = reference_features(h, "start", q0[None], v0[None])
        if inp.head_z_min is not None:
            ref.head_z_min = float(inp.head_z_min)
        env = ImitationBatch(h, [ref], 1, inference_env_config(self.env))
        env.reset_to(0, q0, v0)
        phi = pol.context(torch.as_tensor(psi)[None])
        hc = pol.initial_state(1)
        out = np.empty((inp.horizon, h.model.nq))
        rfc = env.cfg.residual_force > 0
        force = np.zeros(inp.horizon) if rfc else None
        fell_at = None
        for j in range(inp.horizon):
            obs = env.observe()
            x = torch.as_tensor(normalize(np.nan_to_num(obs), self.obs_mean, self.obs_std, self.clip), dtype=torch.float32)
            mean, hc = pol.step(x, torch.as_tensor(pol.raw_inputs(obs), dtype=torch.float32), phi, hc)
            act = mean.numpy().astype(np.float64)
            env.apply(act)  # as env.step
            if rfc:
                force[j] = env.residual_force_bw(act)[0]
            out[j] = env.qpos[0]
            if fell_at is None and (bool(env.fallen()[0]) or not np.isfinite(env.qpos).all()):
                fell_at = j
        return ForecastOutput(out, fell_at, force)


def load_forecaster(folder: str | Path) -> ControlForecaster:
    """The control forecaster of a model folder (``MODEL/policy``) or of a policy folder itself, validated: missing
    or damaged files, weights that do not fit the config's networks, wrong config values are an
    :class:`InputError` naming the file."""
    folder = Path(folder)
    meta = read_model_meta(folder) if (folder / MODEL_FILE).exists() else {}
    ck = checkpoint_dir(folder / POLICY_SUBDIR if (folder / POLICY_SUBDIR).is_dir() else folder)
    if not (ck / CONFIG_FILE).exists():
        raise InputError(ck / CONFIG_FILE, "missing: not a trained forecasting policy folder")
    cfg = config_from_json(read_config(ck), ck / CONFIG_FILE)
    read_state(ck)
    pol_sd, _ = read_state_dicts(ck)
    norm = read_normalizer(ck)
    from egopose.humanoid.model import Humanoid
    from egopose.sim.env import is_low_pass_alpha
    from egopose.sim.features import StateLayout

    layout = StateLayout(Humanoid.load().num_hinges)
    if norm["mean"].size != layout.size:
        raise InputError(ck / "normalizer.safetensors", f"z-filter of {norm['mean'].size} inputs, the humanoid's "
                         f"state has {layout.size}")
    policy = ForecastPolicy(layout.size, layout.num_hinges, layout.hinge_pos.start, cfg.net, cfg.ppo.action_std)
    with reading(ck / POLICY_FILE, "weights do not fit the forecasting policy of its config"):
        policy.load_state_dict(pol_sd)
    policy.eval()
    from egopose.features.cnn import recorded_encoder

    encoder = (recorded_encoder(folder, meta.get("encoder"), meta.get("encoder_sha256"), folder / MODEL_FILE)
               if meta else None)
    env = cfg.env
    for key in ("action_filter", "action_filter_upper"):  # a test-time low-pass of the PD targets, recorded
        if key in meta:                                     # in the model folder (all hinges, or the upper body)
            af = meta[key]
            if not is_low_pass_alpha(af):
                raise InputError(folder / MODEL_FILE, f"{key} is α of a low-pass in [0, 1), got {af!r}")
            env = dataclasses.replace(env, **{key: float(af)})
    return ControlForecaster(policy, np.asarray(norm["mean"], float), std_from_var(np.asarray(norm["var"], float)),
                             5.0, env, ck, meta, encoder=encoder)
