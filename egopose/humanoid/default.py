"""The default humanoid: built from the CMU 31-bone skeleton of dm_control's CMU walker.

That skeleton ships with envpool-assets (the embedded dataset's own rig), so the default can always be
rebuilt, and the embedded clips retarget onto it without any change of proportions. The shipped copy
(``assets/humanoid_cmu.xml``) is checked against a fresh build by the tests.
"""

from __future__ import annotations

from egopose.humanoid.builder import build_mjcf
from egopose.mocap.canonical import canonicalize
from egopose.mocap.epmocap import WALKER_XML, walker_rest_motion
from egopose.mocap.naming import find_roles


def build_default_mjcf() -> str:
    raw = walker_rest_motion()
    roles = find_roles(raw.names, raw.parents, raw.rest_pos, raw.source)
    motion = canonicalize(raw, roles, unit=1.0)
    return build_mjcf(motion, roles, model_name="egopose_humanoid_cmu",
                      source_note=f"source skeleton: envpool-assets 0.4.1 {WALKER_XML} (CMU 31-bone ASF rig)")
