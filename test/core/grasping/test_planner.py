"""GraspPlanner: checked trajectories on success, a clear stage and message on each failure."""

import numpy as np
import pytest
from grasp_test_helpers import box_cloud

import voxafford_core.grasping.planner as planner_module
from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.grasping.planner import GraspPlanner, GraspPlannerConfig
from voxafford_core.grasping.trajectory import JointTrajectoryData, check_limits

READY = np.asarray(PANDA_READY_Q)


@pytest.fixture(scope="module")
def planner() -> GraspPlanner:
    return GraspPlanner(GraspPlannerConfig())


def _bar(x0=0.45, x1=0.60):
    return box_cloud([x0, -0.0075, 0.04], [x1, 0.0075, 0.05])


def test_plan_succeeds_with_checked_trajectories(planner):
    pts = _bar()
    plan = planner.plan(pts, np.ones(len(pts), bool), READY)
    assert plan.success, plan.message
    assert plan.stage == "done"
    for traj in (plan.approach, plan.lift):
        assert check_limits(traj).ok
    np.testing.assert_allclose(plan.approach.positions[0], READY)
    np.testing.assert_allclose(plan.approach.positions[-1], plan.q_grasp)
    np.testing.assert_allclose(plan.lift.positions[0], plan.q_grasp)
    kin = planner.kinematics
    np.testing.assert_allclose(kin.fk(plan.q_grasp), plan.grasp_pose, atol=1e-3)
    lifted = kin.fk(plan.q_lift)[:3, 3] - plan.grasp_pose[:3, 3]
    np.testing.assert_allclose(lifted, [0, 0, planner.config.lift_height], atol=1e-3)
    # The approach ends with a straight move along the TCP z axis.
    pre = kin.fk(plan.q_pregrasp)[:3, 3]
    direction = (plan.grasp_pose[:3, 3] - pre) / np.linalg.norm(plan.grasp_pose[:3, 3] - pre)
    assert direction @ plan.grasp_pose[:3, 2] > 0.999
    assert set(plan.timings) == {"candidates", "ik_and_trajectory"}


def test_empty_mask_is_no_grasp(planner):
    pts = _bar()
    plan = planner.plan(pts, np.zeros(len(pts), bool), READY)
    assert not plan.success and plan.stage == "candidates"
    assert "mask is empty" in plan.message and plan.approach is None


def test_ungraspable_region_is_no_grasp(planner):
    pts = box_cloud([0.45, -0.05, 0.0], [0.55, 0.05, 0.10], spacing=0.005)
    plan = planner.plan(pts, np.ones(len(pts), bool), READY)
    assert not plan.success and plan.stage == "candidates"
    assert "no grasp found" in plan.message and "wider than the stroke" in plan.message


def test_out_of_reach_object_is_ik_unreachable():
    planner = GraspPlanner(GraspPlannerConfig(max_ik_candidates=2))
    pts = _bar(1.30, 1.45)
    plan = planner.plan(pts, np.ones(len(pts), bool), READY)
    assert not plan.success and plan.stage == "ik"
    assert "IK unreachable" in plan.message and plan.approach is None


def test_over_limit_trajectory_is_rejected(monkeypatch, planner):
    real = planner_module.plan_segment

    def too_fast(start, goal, config=None):
        t = real(start, goal, config)
        acc = None if t.accelerations is None else t.accelerations * 25.0
        return JointTrajectoryData(t.times / 5.0, t.positions, t.velocities * 5.0, acc)

    monkeypatch.setattr(planner_module, "plan_segment", too_fast)
    pts = _bar()
    plan = planner.plan(pts, np.ones(len(pts), bool), READY)
    assert not plan.success and plan.stage == "trajectory"
    assert "over the joint limits" in plan.message and plan.approach is None


def test_bad_inputs_raise_clear_errors(planner):
    with pytest.raises(ValueError, match="7 joint positions"):
        planner.plan(np.zeros((5, 3)), np.ones(5, bool), np.zeros(6))
    with pytest.raises(ValueError, match="pregrasp_distance"):
        GraspPlannerConfig(pregrasp_distance=0.5)


def test_no_grasp_on_the_mask_falls_back_to_less_confident_points(planner):
    pts = _bar()
    mask = np.zeros(len(pts), bool)
    mask[:3] = True  # too few points for the fingers: no candidate on the mask alone
    assert planner.plan(pts, mask, READY).stage == "candidates"
    scores = np.where(mask, 0.9, 0.35)
    plan = planner.plan_scored(pts, mask, scores, READY)
    assert plan.success, plan.message
    assert f"on the {len(pts)} points scoring >= 0.3" in plan.message
    assert "3 masked points had no grasp" in plan.message and plan.region in plan.message
    assert planner.plan(pts, np.ones(len(pts), bool), READY).region == ""
    # Nothing reaches the fallback threshold: the mask's own failure, unchanged.
    low = planner.plan_scored(pts, mask, np.where(mask, 0.9, 0.1), READY)
    assert not low.success and low.stage == "candidates" and "wider region" not in low.message
    # Switched off: no second try.
    strict = GraspPlanner(GraspPlannerConfig(fallback_thresholds=()))
    assert not strict.plan_scored(pts, mask, scores, READY).success
    with pytest.raises(ValueError, match="fallback_thresholds"):
        GraspPlannerConfig(fallback_thresholds=(0.0,))
    with pytest.raises(ValueError, match="scores"):
        planner.plan_scored(pts, mask, scores[:5], READY)
