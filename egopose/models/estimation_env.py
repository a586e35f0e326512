"""Gymnasium env of the estimation task (``egopose/Estimation-v0``): the imitation env of
:mod:`egopose.sim.gym_env` with each take's video guide (:mod:`egopose.rl.estimation`, :mod:`egopose.rl.guides`), the guides coming
from a guides file or from an estimation model's F run over the takes' video.

It lives here, beside the model folder, because computing guides needs F (:mod:`egopose.models.regressor`),
which sits above ``sim`` and ``rl`` in the data flow.
"""

from __future__ import annotations

from pathlib import Path

from egopose.sim.env import EnvConfig, Guide
from egopose.sim.gym_env import RENDER_SIZE, ImitationEnv


class EstimationEnv(ImitationEnv):
    """The estimation task (:mod:`egopose.rl.estimation`): the observation is z_t, then the video guide of
    the next frame (the state regressor F's estimate ẑ_{t+1} and its visual context φ_{t+1}); the action is a
    correction added to ẑ_{t+1}'s joint angles; rewards compare with the take's ground truth.

    Args:
        dataset, takes, humanoid, render_mode, render_size: as for :class:`~egopose.sim.gym_env.ImitationEnv`.
        guides: a guides file (:func:`~egopose.rl.guides.save_guides`, e.g. a model folder's
            ``guides_train.npz``) holding every take's guide.
        model: without ``guides``, an estimation model folder (default: the shipped one) whose F computes the
            guides from each take's ``family`` video (rendered first where the dataset has none).
        config: default :data:`~egopose.rl.estimation.ESTIMATION_ENV`.
    """

    def __init__(self, dataset: str | None = None, takes: list[str] | None = None, guides: str | None = None,
                 model: str | None = None, family: str = "lab", config: EnvConfig | None = None,
                 humanoid: str | None = None, render_mode: str | None = None,
                 render_size: tuple[int, int] = RENDER_SIZE):
        from egopose.data.build import open_dataset
        from egopose.humanoid.model import Humanoid
        from egopose.rl.estimation import ESTIMATION_ENV
        from egopose.rl.guides import load_guides

        ds = open_dataset(dataset)
        names = list(takes or ds.take_names)
        if guides is not None:
            gs = load_guides(guides, names)
        else:
            gs = guides_from_video(ds, names, Humanoid.load(humanoid).num_hinges, model, family)
        super().__init__(str(ds.path), names, config or ESTIMATION_ENV, humanoid, gs, render_mode, render_size)


def guides_from_video(ds, takes: list[str], num_hinges: int, model: str | Path | None = None,
                      family: str = "lab") -> list[Guide]:
    """Each take's guide from its ``family`` video through an estimation model's encoder and F (default: the
    shipped model); takes without rendered video are rendered first."""
    from egopose.features.cnn import load_encoder
    from egopose.models.estimator import take_psi
    from egopose.models.regressor import load_regressor
    from egopose.pretrained import pretrained_dir
    from egopose.rl.estimation import guide_from_estimate
    from egopose.sim.features import StateLayout

    d = Path(model) if model is not None else pretrained_dir("estimator")
    missing = [n for n in takes if not (ds.video_dir(family, n) / "ego.npy").exists()]
    if missing:
        from egopose.video.render import render_dataset

        render_dataset(ds.path, family, seed=0, takes=missing, progress=False)
    enc, reg = load_encoder(d / "encoder"), load_regressor(d / "regressor")
    layout = StateLayout(num_hinges)
    return [guide_from_estimate(*reg.predict(take_psi(ds, family, n, enc)), layout) for n in takes]
