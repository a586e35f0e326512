"""egopose: ego-pose estimation and forecasting as real-time PD control (Yuan & Kitani, ICCV 2019).

Data flows one way (see README's module map)::

    mocap/ -> humanoid/ -> data/ -> (video/, features/, sim/, rl/, infer/, eval/) -> viz/
"""

import os as _os

# Headless rendering through Mesa unless the user chose a backend; MuJoCo reads this at import time.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
