"""execute_pick re-plans a lift the controller refused while the hand was still at the grasp,
once; a refusal after the arm moved away, or a second one, ends the pick."""

import numpy as np
from grasp_test_helpers import Q_GRASP, Q_LIFT, RecordingArm, simple_plan

from voxafford_core.grasping.arm import ExecutionResult
from voxafford_core.grasping.pick import execute_pick
from voxafford_core.grasping.trajectory import TrajectoryConfig, plan_segment

REFUSED = "trajectory starts 0.021 rad from the arm's current position; nothing was sent"


class RefusingArm(RecordingArm):
    """Refuses its first ``refusals`` lifts (the trajectories after the approach) without
    moving; ``drift`` is added to the joints when the gripper closes (the hand settling)."""

    def __init__(self, refusals: int, drift: float = 0.0) -> None:
        super().__init__()
        self.refusals, self.drift = refusals, drift
        self.sent: list[np.ndarray] = []

    def close_gripper(self, width=0.0, force=40.0):
        self.q = self.q + self.drift
        return super().close_gripper(width, force)

    def _execute_checked(self, trajectory):
        self.sent.append(trajectory.positions[0].copy())
        if len(self.sent) > 1 and self.refusals > 0:
            self.refusals -= 1
            self.calls.append("refused")
            return ExecutionResult(False, f"the controller refused it: {REFUSED}")
        return super()._execute_checked(trajectory)


def _replanner(calls: list):
    def replan(q):
        calls.append(q.copy())
        return plan_segment(q, Q_LIFT, TrajectoryConfig())

    return replan


def test_a_refused_lift_is_replanned_from_the_arm_and_sent_again() -> None:
    arm, calls = RefusingArm(refusals=1, drift=0.004), []
    outcome = execute_pick(arm, simple_plan(), replan_lift=_replanner(calls))
    assert outcome.success, outcome.message
    assert arm.calls == ["open", "execute", "close", "refused", "execute"]
    # The second lift starts where the arm was after the refusal, not at the planned grasp.
    np.testing.assert_allclose(calls[0], Q_GRASP + 0.004)
    np.testing.assert_allclose(arm.sent[-1], Q_GRASP + 0.004)


def test_a_second_refusal_ends_the_pick_with_both_reasons() -> None:
    arm, calls = RefusingArm(refusals=2), []
    outcome = execute_pick(arm, simple_plan(), replan_lift=_replanner(calls))
    assert not outcome.success and outcome.stage == "lift" and len(calls) == 1
    assert outcome.message.count("the controller refused it") == 2
    assert "re-planned once, then" in outcome.message


def test_without_a_replanner_a_refused_lift_ends_the_pick() -> None:
    arm = RefusingArm(refusals=1)
    outcome = execute_pick(arm, simple_plan())
    assert not outcome.success and outcome.stage == "lift"
    assert arm.calls == ["open", "execute", "close", "refused", "stop"]
