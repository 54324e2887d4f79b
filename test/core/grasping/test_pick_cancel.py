"""execute_pick's cancel: where it stops, what the arm and the gripper are told, and what not.

A recording arm isolates the sequence (the simulated and ROS arms are tested elsewhere)."""

import pytest
from grasp_test_helpers import RecordingArm, simple_plan

from voxafford_core.grasping.pick import execute_pick


@pytest.fixture
def plan():
    return simple_plan()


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
