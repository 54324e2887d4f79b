"""grasp_on_region: did the fingers take the object by the queried part?"""

import numpy as np
import pytest

from voxafford_core.grasping.pick import grasp_on_region


def _mug():
    """A body ring at the origin (radius 4 cm, z = 0) and a handle bar along x at y = 0, from
    x = 5 to 7 cm, 1 cm thick in y; the handle is the region."""
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    body = np.stack([0.04 * np.cos(t), 0.04 * np.sin(t), np.zeros_like(t)], 1)
    x = np.linspace(0.05, 0.07, 30)
    handle = np.concatenate(
        [np.stack([x, np.full(30, y), np.zeros(30)], 1) for y in (-0.005, 0.005)]
    )
    return np.concatenate([body, handle]), np.r_[np.zeros(120, bool), np.ones(60, bool)]


def _pose(position, closing):
    """A top-down TCP at ``position`` closing along ``closing`` (unit, horizontal)."""
    y = np.asarray(closing, float)
    z = np.array([0.0, 0.0, -1.0])
    pose = np.eye(4)
    pose[:3, :3] = np.stack([np.cross(y, z), y, z], 1)
    pose[:3, 3] = position
    return pose


def test_fingers_on_the_handle_pass_and_fingers_on_the_body_fail():
    points, mask = _mug()
    ok, a, b = grasp_on_region(_pose([0.06, 0, 0], [0, 1, 0]), 0.01, points, mask)
    assert ok and a == b == 1.0
    # Wrapped around the body: both contacts on the body ring, none on the handle.
    ok, a, b = grasp_on_region(_pose([0, 0, 0], [0, 1, 0]), 0.08, points, mask)
    assert not ok and a == b == 0.0
    # One finger on the handle, one on the body: not a handle grasp.
    ok, a, b = grasp_on_region(_pose([0.05, 0, 0], [1, 0, 0]), 0.02, points, mask)
    assert not ok and min(a, b) < 0.5 <= max(a, b)


def test_far_contacts_use_their_nearest_points_and_bad_input_raises():
    points, mask = _mug()
    ok, a, b = grasp_on_region(_pose([0.06, 0, 0.05], [0, 1, 0]), 0.01, points, mask)
    assert ok and a == b == 1.0  # 5 cm above the handle: its nearest points are the handle's
    with pytest.raises(ValueError, match="points"):
        grasp_on_region(np.eye(4), 0.01, points, mask[:-1])
    with pytest.raises(ValueError, match="pose"):
        grasp_on_region(np.eye(3), 0.01, points, mask)
