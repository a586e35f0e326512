"""Rig conventions: the offset between two pools' upper-body poses (egopose.models.conventions)."""

import numpy as np
import pytest

from egopose.models.conventions import convention_offset, upper_body_state_dims
from egopose.sim.features import StateLayout


def test_upper_body_dims_are_the_hinges_outside_the_lower_groups():
    layout = StateLayout(4)
    groups = ["root", "root", "hip", "shoulder", "knee", "elbow"]
    dims = upper_body_state_dims(groups, layout, ("root", "hip", "knee"))
    assert dims.tolist() == [layout.hinge_pos.start + 1, layout.hinge_pos.start + 3]
    with pytest.raises(ValueError):
        upper_body_state_dims(groups[:-1], layout, ("root",))


def test_offset_is_the_median_difference_on_the_chosen_dims_only():
    rng = np.random.default_rng(0)
    ref = [rng.normal(size=(50, 6)) + 2.0, rng.normal(size=(31, 6)) + 2.0]
    src = [rng.normal(size=(41, 6)) - 1.0]
    dims = np.array([1, 4])
    off = convention_offset(ref, src, dims)
    r, s = np.concatenate(ref), src[0]
    np.testing.assert_allclose(off[dims], np.median(r[:, dims], 0) - np.median(s[:, dims], 0))
    assert np.all(off[[0, 2, 3, 5]] == 0)
    # shifted by it, the source's medians on those dims are the reference's
    np.testing.assert_allclose(np.median((s + off)[:, dims], 0), np.median(r[:, dims], 0))
    with pytest.raises(ValueError):
        convention_offset([], src, dims)
