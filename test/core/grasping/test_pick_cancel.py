"""execute_pick's cancel: where it stops, what the arm and the gripper are told, and what not.

A recording arm isolates the sequence (the simulated and ROS arms are tested elsewhere)."""

import numpy as np
import pytest

from voxafford_core.grasping.arm import ArmInterface, ExecutionResult
from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.grasping.pick import execute_pick
from voxafford_core.grasping.planner import GraspPlan
from voxafford_core.grasping.trajectory import TrajectoryConfig, plan_segment
from voxafford_core.robot import PANDA_JOINT_NAMES

Q0 = np.asarray(PANDA_READY_Q)
Q_GRASP = Q0 + np.array([0.2, 0.1, 0.0, 0.1, 0.0, -0.1, 0.0])
Q_LIFT = Q_GRASP + np.array([0.0, -0.1, 0.0, 0.1, 0.0, 0.0, 0.0])


class RecordingArm(ArmInterface):
    """Moves instantly to each trajectory's end and closes on a 2 cm object."""

    def __init__(self) -> None:
        super().__init__()
        self.q = Q0.copy()
        self.width = 0.08
        self.calls: list[str] = []

    @property
    def joint_names(self):
        return PANDA_JOINT_NAMES

    def joint_positions(self):
        return self.q.copy()

    def joint_velocities(self):
        return np.zeros(7)

    def _execute_checked(self, trajectory):
        self.calls.append("execute")
        self.q = trajectory.positions[-1].copy()
        return ExecutionResult(True, "done", trajectory.duration)

    def stop(self):
        self.calls.append("stop")

    def open_gripper(self, width=0.08):
        self.calls.append("open")
        self.width = width
        return width

    def close_gripper(self, width=0.0, force=40.0):
        self.calls.append("close")
        self.width = 0.02
        return self.width

    def gripper_width(self):
        return self.width


@pytest.fixture
def plan():
    cfg = TrajectoryConfig()
    return GraspPlan(
        True,
        "planned",
        stage="done",
        approach=plan_segment(Q0, Q_GRASP, cfg),
        lift=plan_segment(Q_GRASP, Q_LIFT, cfg),
    )


def test_uncanceled_pick_runs_every_motion(plan) -> None:
    arm = RecordingArm()
    steps: list[str] = []
    outcome = execute_pick(arm, plan, cancelled=lambda: False, progress=steps.append)
    assert outcome.success and not outcome.canceled, outcome.message
    assert steps == ["open", "approach", "grasp", "lift"]
    assert arm.calls == ["open", "execute", "close", "execute"]


@pytest.mark.parametrize(
    ("cancel_in", "calls", "gripper"),
    [
        (None, ["stop"], "gripper stays open"),
        ("open", ["open", "stop"], "gripper stays open"),
        ("approach", ["open", "execute", "stop"], "gripper stays open"),
        ("grasp", ["open", "execute", "close", "stop"], "left closing on the object (20.0 mm)"),
        ("lift", ["open", "execute", "close", "execute", "stop"], "stays closed on the object"),
    ],
)
def test_cancel_stops_in_the_motion_it_came_in(plan, cancel_in, calls, gripper) -> None:
    arm = RecordingArm()
    flag = {"cancel": cancel_in is None}

    def progress(step: str) -> None:
        if step == cancel_in:
            flag["cancel"] = True  # the cancel arrives while this motion runs

    outcome = execute_pick(arm, plan, cancelled=lambda: flag["cancel"], progress=progress)
    assert outcome.canceled and not outcome.success
    assert outcome.stage == (cancel_in or "open")
    # The motion under way finishes (or is interrupted by the arm); nothing follows it but a
    # hold, and the gripper is never opened again once it has closed.
    assert arm.calls == calls
    assert "holds its position" in outcome.message and gripper in outcome.message
