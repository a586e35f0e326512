"""The jobs behind the ``egopose`` commands: one public function per command, usable from Python and scripts.

:mod:`egopose.cli` only parses arguments and calls one of these. Each job checks its inputs, does the work
(progress bars on stderr for long work), reports what it wrote through ``echo`` (stdout by default) and
returns its main result. Bad input raises :class:`~egopose.errors.InputError`.

=========================  ===============================================================================
command                    job
=========================  ===============================================================================
``demo``                   :func:`demo`
``estimate``               :func:`estimate_video`
``eval``                   :func:`evaluate`
``stream``                 :func:`stream_video`
``view``                   :func:`view_result`
``humanoid build / info``  :func:`build_humanoid`, :func:`humanoid_info`
``mocap import / show``    :func:`import_mocap`, :func:`show_mocap` (:func:`render_mocap_take` without output)
``data build / info``      :func:`build_data`, :func:`data_info`
``video render / import``  :func:`render_video`, :func:`import_videos`
``video show``             :func:`show_video`
``features compute``       :func:`compute_features`
``features train-encoder`` :func:`train_encoder`
``train tracker``          :func:`train_tracker`
``train regressor``        :func:`train_regressor`
``train guides``           :func:`train_guides`
``train estimator``        :func:`train_estimator`
``train forecaster``       :func:`train_forecaster`
``train pathpose``         :func:`train_pathpose`
``train forecast-baseline`` :func:`train_forecast_baseline`
``eval --task forecast``   :func:`evaluate_forecast`
``forecast``               :func:`forecast_video`
=========================  ===============================================================================

Shared helpers (:mod:`egopose.pipelines.common`): :func:`default_model_dir`, :func:`open_dataset`,
:func:`read_frames`, :func:`ensure_video`.
"""

from egopose.pipelines.common import default_model_dir, ensure_video, open_dataset, read_frames
from egopose.pipelines.data import (build_data, build_humanoid, compute_features, data_info, humanoid_info,
                                    import_mocap, import_videos, render_mocap_take, render_video, show_mocap,
                                    show_video)
from egopose.pipelines.estimate import demo, estimate_video, evaluate, train_pathpose
from egopose.pipelines.forecast import evaluate_forecast, forecast_video, train_forecast_baseline
from egopose.pipelines.stream import stream_video, view_result
from egopose.pipelines.train import (ForecastRun, PPORun, RegressorRun, train_encoder, train_estimator, train_forecaster,
                                    train_guides, train_regressor, train_tracker)

__all__ = ["ForecastRun", "PPORun", "RegressorRun", "build_data", "build_humanoid", "compute_features", "data_info",
           "default_model_dir", "demo", "ensure_video", "estimate_video", "evaluate", "evaluate_forecast",
           "forecast_video", "humanoid_info", "import_mocap", "import_videos", "open_dataset", "read_frames",
           "render_mocap_take", "render_video", "show_mocap", "show_video", "stream_video", "train_encoder",
           "train_estimator", "train_forecast_baseline", "train_guides", "train_pathpose", "train_forecaster",
           "train_regressor", "train_tracker",
           "view_result"]
