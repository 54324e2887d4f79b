"""Full picks in simulation with ground-truth affordance masks, and the pick faults."""

import numpy as np
import pybullet as p
import pytest

from sim.arm import PyBulletArm
from voxafford_core.grasping.pick import PickConfig, execute_pick
from voxafford_core.grasping.planner import GraspPlan, GraspPlanner
from voxafford_core.grasping.trajectory import JointTrajectoryData, TrajectoryConfig, plan_segment


@pytest.fixture(scope="module")
def planner():
    return GraspPlanner()


@pytest.mark.slow
def test_mug_is_picked_by_its_handle(world, planner):
    world.reset_scene("mug", pose=(0.52, -0.05, 2.2), seed=5)
    arm = PyBulletArm(world)
    cloud = world.object_cloud()
    mask = world.affordance_mask(cloud)
    assert 0 < mask.sum() < 0.3 * len(mask)
    plan = planner.plan(cloud, mask, arm.joint_positions())
    assert plan.success, plan.message
    handle = world.affordance_points()
    assert np.linalg.norm(handle - plan.grasp_pose[:3, 3], axis=1).min() < 0.012
    outcome = execute_pick(arm, plan)
    assert outcome.success, outcome.message
    assert world.object_held() and world.object_lifted(0.08)
    assert 0.008 < outcome.final_width < 0.03  # fingers on the handle, not the body
    verdict = world.judge()
    assert verdict.strict and min(verdict.fractions) > 0.5, verdict


@pytest.mark.slow
@pytest.mark.parametrize("category", ["fruit", "pan"])
def test_other_objects_are_picked(world, planner, category):
    world.reset_scene(category, seed=7)
    arm = PyBulletArm(world)
    cloud = world.object_cloud()
    plan = planner.plan(cloud, world.affordance_mask(cloud), arm.joint_positions())
    assert plan.success, plan.message
    outcome = execute_pick(arm, plan)
    assert outcome.success, outcome.message
    assert world.object_held() and world.object_lifted(0.05)


def test_no_grasp_sends_nothing(world, planner):
    world.reset_scene("cup", seed=0)
    arm = PyBulletArm(world)
    q0, t0 = arm.joint_positions(), world.sim_time
    cloud = world.object_cloud()
    plan = planner.plan(cloud, np.zeros(len(cloud), bool), q0)
    outcome = execute_pick(arm, plan)
    assert not outcome.success and outcome.stage == "candidates"
    assert "nothing sent" in outcome.message
    assert world.sim_time == t0
    np.testing.assert_allclose(arm.joint_positions(), q0, atol=1e-9)


def test_over_limit_plan_is_refused_by_the_arm(world, planner):
    world.reset_scene("fruit", seed=1)
    arm = PyBulletArm(world)
    cloud = world.object_cloud()
    plan = planner.plan(cloud, world.affordance_mask(cloud), arm.joint_positions())
    assert plan.success, plan.message
    a = plan.approach
    plan.approach = JointTrajectoryData(
        a.times / 6, a.positions, a.velocities * 6, a.accelerations * 36
    )
    q0 = arm.joint_positions()
    outcome = execute_pick(arm, plan)
    assert not outcome.success and outcome.stage == "approach"
    assert "nothing was sent" in outcome.message
    np.testing.assert_allclose(arm.joint_positions(), q0, atol=2e-3)  # only the gripper moved
    assert not world.object_lifted(0.01)


@pytest.mark.slow
def test_slipping_object_is_reported_and_the_arm_holds(world, planner):
    world.reset_scene("fruit", seed=2)
    arm = PyBulletArm(world)
    cloud = world.object_cloud()
    plan = planner.plan(cloud, world.affordance_mask(cloud), arm.joint_positions())
    assert plan.success, plan.message
    # Too heavy for a weak grip: it slides out of the fingers during the lift.
    p.changeDynamics(world.object.body_id, -1, mass=3.0, physicsClientId=world.client)
    outcome = execute_pick(arm, plan, PickConfig(grasp_force=4.0))
    assert not outcome.success and outcome.stage == "slip", outcome.message
    assert "slipped" in outcome.message
    assert not world.object_lifted(0.05)
    q = arm.joint_positions()
    world.step(120)
    np.testing.assert_allclose(arm.joint_positions(), q, atol=2e-3)  # holds still


def test_failed_plan_is_never_executed(world):
    arm = PyBulletArm(world)
    q0 = arm.joint_positions()
    outcome = execute_pick(
        arm, GraspPlan(False, "IK unreachable for all 3 grasp candidates", stage="ik")
    )
    assert not outcome.success and outcome.stage == "ik"
    np.testing.assert_allclose(arm.joint_positions(), q0, atol=1e-9)


class _NudgedArm(PyBulletArm):
    """A PyBullet arm whose wrist is turned by ``nudge`` rad right after the fingers close, the
    way a grasp that pushes the hand aside leaves the arm off the planned configuration."""

    def __init__(self, world, nudge: float) -> None:
        super().__init__(world)
        self.nudge = nudge

    def close_gripper(self, width: float = 0.0, force: float = 40.0) -> float:
        reached = super().close_gripper(width, force)
        q = self.joint_positions()
        goal = q.copy()
        goal[6] += self.nudge
        self._execute_checked(plan_segment(q, goal, self.trajectory_config))
        return reached


def _nudged_fruit_pick(world, planner, nudge: float) -> tuple[_NudgedArm, GraspPlan]:
    world.reset_scene("fruit", seed=3)
    cloud = world.object_cloud()
    arm = _NudgedArm(world, nudge)
    plan = planner.plan(cloud, world.affordance_mask(cloud), arm.joint_positions())
    assert plan.success, plan.message
    return arm, plan


@pytest.mark.slow
def test_lift_is_replanned_when_closing_moved_the_arm(world, planner):
    arm, plan = _nudged_fruit_pick(world, planner, 0.1)
    outcome = execute_pick(arm, plan)  # the planned lift no longer starts at the arm
    assert not outcome.success and outcome.stage == "lift"
    assert "nothing was sent" in outcome.message and "Re-plan" in outcome.message
    assert not world.object_lifted(0.05)

    arm, plan = _nudged_fruit_pick(world, planner, 0.1)
    outcome = execute_pick(arm, plan, replan_lift=planner.plan_lift)
    assert outcome.success, outcome.message
    assert world.object_held() and world.object_lifted(0.08)
    # The re-planned lift went straight up from where closing left the hand.
    assert abs(arm.joint_positions()[6] - plan.q_lift[6]) > 0.05


def test_lift_is_replanned_before_the_gap_reaches_the_arms_tolerance(world, planner):
    # A gap within the arm's start tolerance may still grow past it as the hand settles.
    nudge = 0.6 * TrajectoryConfig().start_tolerance_rad
    arm, plan = _nudged_fruit_pick(world, planner, nudge)
    calls = []

    def replan(q):
        calls.append(q)
        return planner.plan_lift(q)

    outcome = execute_pick(arm, plan, replan_lift=replan)
    assert outcome.success, outcome.message
    assert len(calls) == 1
    assert abs(calls[0][6] - plan.lift.positions[0][6]) == pytest.approx(nudge, abs=0.004)


def test_lift_is_not_replanned_after_a_large_displacement(world, planner):
    arm, plan = _nudged_fruit_pick(world, planner, 0.5)
    calls = []
    outcome = execute_pick(arm, plan, replan_lift=lambda q: calls.append(q) or plan.lift)
    assert not outcome.success and outcome.stage == "lift"
    assert "no lift was sent" in outcome.message and not calls
    assert not world.object_lifted(0.02)


def test_plan_lift_goes_straight_up_within_the_limits(planner):
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
    lift = planner.plan_lift(q)
    assert isinstance(lift, JointTrajectoryData), lift
    np.testing.assert_allclose(lift.positions[0], q, atol=1e-9)
    start, end = planner.kinematics.fk(q), planner.kinematics.fk(lift.positions[-1])
    np.testing.assert_allclose(end[:3, 3] - start[:3, 3], [0, 0, planner.config.lift_height],
                               atol=2e-3)  # fmt: skip
    np.testing.assert_allclose(end[:3, :3], start[:3, :3], atol=1e-2)
    assert "7 finite" in planner.plan_lift(np.full(7, np.nan))
