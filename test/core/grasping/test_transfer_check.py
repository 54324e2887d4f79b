"""The transfer to the pre-grasp keeps the open hand clear of the cloud: a grasp whose
joint-space transfer sweeps a finger through observed points is passed over for the next."""

import numpy as np
import pytest
from grasp_test_helpers import box_cloud

from voxafford_core.grasping.candidates import GripperGeometryConfig, open_hand_hits
from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.grasping.planner import GraspPlanner, GraspPlannerConfig

READY = np.asarray(PANDA_READY_Q)
G = GripperGeometryConfig()


def _at(pose: np.ndarray, local: np.ndarray) -> np.ndarray:
    """TCP-frame points ``local (N, 3)`` in the pose's frame."""
    return np.atleast_2d(local) @ pose[:3, :3].T + pose[:3, 3]


def test_open_hand_hits_counts_the_fingers_and_the_palm_not_the_gap():
    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0.1, 0.3]
    half_open = G.max_width / 2
    finger = [0.0, half_open + G.finger_thickness / 2, 0.0]
    inside = _at(pose, np.array([finger, [0.0, -finger[1], 0.0], [0.0, 0.0, G.palm_z - 0.02]]))
    outside = _at(
        pose,
        np.array(
            [
                [0.0, 0.0, 0.0],  # between the open fingers: what a grasp closes on
                [0.0, half_open + G.finger_thickness + 0.01, 0.0],  # beside a finger
                [0.0, 0.0, G.finger_tip_z + 0.01],  # ahead of the tips
            ]
        ),
    )
    far = np.eye(4)
    far[:3, 3] = [0.0, 0.6, 0.8]
    hits = open_hand_hits(np.stack([pose, far]), np.vstack([inside, outside]), G, 0.003)
    assert hits.tolist() == [3, 0]
    assert open_hand_hits(pose[None], np.zeros((0, 3)), G, 0.003).tolist() == [0]


def _transfer(plan) -> np.ndarray:
    """The approach's samples up to the pre-grasp."""
    positions = plan.approach.positions
    end = int(np.flatnonzero(np.abs(positions - plan.q_pregrasp).max(axis=1) < 1e-9)[0])
    return positions[: end + 1]


@pytest.fixture(scope="module")
def blocked():
    """A bar, the plan made without the check, and two clusters of points where that plan's
    transfer moves a finger, 60 % of the way to the pre-grasp (above the approach the
    candidates sweep): one where only grasps of the same kind pass, one in every grasp's way."""
    bar = box_cloud([0.45, -0.0075, 0.04], [0.60, 0.0075, 0.05])
    mask = np.ones(len(bar), bool)
    unchecked = GraspPlanner(GraspPlannerConfig(check_transfer=False))
    plan = unchecked.plan(bar, mask, READY)
    assert plan.success, plan.message
    transfer = _transfer(plan)
    there = unchecked.kinematics.fk(transfer[int(0.6 * (len(transfer) - 1))])
    rng = np.random.default_rng(0)
    walls = []
    for side in (-1.0, 1.0):
        finger = [0.0, side * (G.max_width / 2 + G.finger_thickness / 2), G.finger_tip_z - 0.01]
        walls.append(_at(there, finger + rng.uniform(-0.003, 0.003, size=(12, 3))))
    return bar, mask, plan, walls


def test_a_transfer_through_observed_points_is_passed_over(blocked):
    bar, mask, unchecked_plan, (wall, _) = blocked
    checked = GraspPlanner(GraspPlannerConfig())
    kin = checked.kinematics
    # Without the check the points change nothing: no grasp's swept approach reaches them.
    again = GraspPlanner(GraspPlannerConfig(check_transfer=False)).plan(bar, mask, READY, wall)
    assert again.success
    np.testing.assert_allclose(again.grasp_pose, unchecked_plan.grasp_pose, atol=1e-9)
    swept = np.stack([kin.fk(q) for q in _transfer(again)])
    assert open_hand_hits(swept, wall, G, 0.003).max() >= 10
    plan = checked.plan(bar, mask, READY, wall)
    assert plan.success, plan.message
    assert not np.allclose(plan.grasp_pose, unchecked_plan.grasp_pose, atol=1e-3)
    swept = np.stack([kin.fk(q) for q in _transfer(plan)])
    assert open_hand_hits(swept, np.vstack([wall, bar]), G, 0.003).max() <= 1


def test_every_transfer_blocked_is_a_clear_transfer_failure(blocked):
    bar, mask, unchecked_plan, (_, wall) = blocked
    planner = GraspPlanner(GraspPlannerConfig())
    plan = planner.plan(bar, mask, READY, wall)
    assert not plan.success and plan.stage == "transfer"
    assert "swept the hand through the cloud" in plan.message and plan.approach is None
    attempt = planner._plan_candidate(unchecked_plan.candidate, READY, np.vstack([bar, wall]))
    assert isinstance(attempt, tuple) and attempt[0] == "transfer"
    assert "sweep through" in attempt[1] and "pre-grasp" in attempt[1]
    ranking = planner.rank(bar, mask, READY, 5, obstacles=wall)
    assert ranking.grasps
    assert all("transfer" in g.message and g.ik_ok and not g.limits_ok for g in ranking.grasps)
