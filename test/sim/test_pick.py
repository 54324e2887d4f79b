"""Full picks in simulation with ground-truth affordance masks, and the pick faults."""

import numpy as np
import pybullet as p
import pytest

from sim.arm import PyBulletArm
from voxafford_core.grasping.pick import PickConfig, execute_pick
from voxafford_core.grasping.planner import GraspPlan, GraspPlanner
from voxafford_core.grasping.trajectory import JointTrajectoryData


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
