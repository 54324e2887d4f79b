"""PyBulletArm: tracks checked trajectories; refuses unchecked ones without moving."""

import numpy as np
import pytest

from sim.arm import PyBulletArm
from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.grasping.trajectory import (
    JointTrajectoryData,
    TrajectoryLimitError,
    plan_segment,
)

READY = np.asarray(PANDA_READY_Q)


@pytest.fixture
def arm(world):
    world.reset_robot()
    world.step(20)
    return PyBulletArm(world)


def test_executes_a_trajectory_and_tracks_it(arm):
    goal = READY + np.array([0.3, 0.2, -0.2, 0.3, 0.2, -0.2, 0.4])
    result = arm.execute(plan_segment(arm.joint_positions(), goal))
    assert result.success, result.message
    assert np.abs(arm.joint_positions() - goal).max() < 0.005
    assert result.max_tracking_error < 0.02
    assert np.abs(arm.joint_velocities()).max() < 0.05


def test_over_limit_trajectory_is_refused_before_any_motion(arm):
    start = arm.joint_positions()
    t = plan_segment(start, READY + 0.8)
    fast = JointTrajectoryData(t.times / 4, t.positions, t.velocities * 4, t.accelerations * 16)
    sim_time = arm.world.sim_time
    with pytest.raises(TrajectoryLimitError, match="nothing was sent"):
        arm.execute(fast)
    assert arm.world.sim_time == sim_time
    np.testing.assert_allclose(arm.joint_positions(), start, atol=1e-9)


def test_trajectory_not_starting_at_the_arm_is_refused(arm):
    with pytest.raises(TrajectoryLimitError, match=r"starts .* from the arm's current position"):
        arm.execute(plan_segment(READY + 0.2, READY + 0.4))


def test_wrong_joint_names_are_refused(arm):
    t = plan_segment(arm.joint_positions(), READY + 0.1)
    t.joint_names = tuple(f"j{i}" for i in range(7))
    with pytest.raises(TrajectoryLimitError, match="do not match"):
        arm.execute(t)


def test_gripper_opens_and_closes(arm):
    assert arm.close_gripper(0.02, 20.0) == pytest.approx(0.02, abs=1e-3)
    assert arm.open_gripper() == pytest.approx(0.08, abs=1e-3)
    assert arm.close_gripper(0.0, 40.0) < 1e-3
    arm.open_gripper()
