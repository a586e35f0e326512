"""The pretrained models that ship inside the package (so a wheel install has them too).

* ``tracker/``    the PPO tracking policy (issue 4): policy, value, z-filter, config, training log
* ``estimator/``  the estimation model: flow encoder, state regressor F, estimation policy (model folder
  layout of :mod:`egopose.models.estimator`)
* ``forecaster/`` the forecasting model: model.json and the recurrent forecasting policy (model folder layout of
  :mod:`egopose.models.forecaster`)
* ``forecast_baselines/{erd,aclstm}/``  the kinematic forecasting baselines (:mod:`egopose.models.forecast_baselines`)
* ``pathpose/``   the PathPose estimation baseline's bank of training frames (:mod:`egopose.models.pathpose`; it
  reads the estimator's ψ and names that encoder by its weights' sha256)
* ``vgail/``      the VGAIL estimation baseline: an estimation model folder whose policy outputs joint torques,
  trained with a video-conditioned GAIL reward (:mod:`egopose.rl.gail`)
* ``forecast_encoder/``  the flow encoder whose ψ the three shipped forecasting models read (their ``model.json``
  / ``baseline.json`` name it by a relative path and its weights' sha256; the estimator has its own encoder)

Each folder has a README.md with the command that trained it. Find them with :func:`pretrained_dir`,
never through paths relative to a checkout.
"""

from __future__ import annotations

from pathlib import Path

#: The shipped models, by name.
NAMES = ("tracker", "estimator", "pathpose", "vgail", "forecaster", "forecast_baselines", "forecast_encoder")


def pretrained_dir(name: str) -> Path:
    """Folder of the shipped model ``name`` (one of :data:`NAMES`), wherever egopose is installed."""
    if name not in NAMES:
        raise ValueError(f"no pretrained model {name!r}; shipped: {', '.join(NAMES)}")
    return Path(__file__).resolve().parent / name
