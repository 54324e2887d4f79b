"""PickTask, the pick behind grasp_node: stages, messages, cancel, faults and the lift check.

A recording arm and plain functions stand in for the detector and the planner (grasp_node's
ROS adapter and the simulated pick are tested elsewhere)."""

from __future__ import annotations

import numpy as np
import pytest
from grasp_test_helpers import RecordingArm, simple_plan

from voxafford_core.grasping.pick import PickConfig
from voxafford_core.grasping.planner import GraspPlan
from voxafford_core.grasping.task import DetectedMask, PickTask


def _plan() -> GraspPlan:
    return simple_plan(grasp_pose=np.eye(4), width=0.02, region="on the handle")


class Verifier:
    def __init__(self, problem: str | None = None) -> None:
        self.problem = problem
        self.calls: list[object] = []

    def before(self) -> str:
        self.calls.append("before")
        return "state before"

    def after(self, before: object) -> str | None:
        self.calls.append(before)
        return self.problem


def _task(arm, *, detection=None, plan=None, verifier=None, **kw) -> PickTask:
    detection = detection or DetectedMask(True, "120 points", 120, cloud="cloud")

    def plan_on(cloud):
        assert cloud == "cloud"
        if isinstance(plan, Exception):
            raise plan
        return plan or _plan()

    return PickTask(
        arm=arm,
        detect=lambda query, name, cancelled: detection,
        plan=plan_on,
        config=PickConfig(),
        verifier=verifier,
        **kw,
    )


def test_a_pick_runs_every_stage_reports_each_and_times_it() -> None:
    arm, verifier = RecordingArm(), Verifier()
    heard: list[tuple[str, str]] = []
    task = _task(arm, verifier=verifier)
    drawn = []
    task.on_plan = drawn.append
    report = task.run("grasp the mug", feedback=lambda s, m, t: heard.append((s, m)))
    assert report.success and report.stage == "done", report.message
    assert report.message.endswith("(grasp on the handle)")
    assert report.width == pytest.approx(0.02) and len(drawn) == 1
    assert [s for s, _ in heard] == ["detecting", "planning", *["executing"] * 4, "verifying"]
    assert [m for s, m in heard if s == "executing"] == ["open", "approach", "grasp", "lift"]
    assert set(report.timings) == {"detect", "plan", "execute", "verify", "total"}
    stages = sum(v for k, v in report.timings.items() if k != "total")
    assert report.timings["total"] >= stages
    assert verifier.calls == ["before", "state before"]
    assert arm.calls == ["open", "execute", "close", "execute"]


@pytest.mark.parametrize(
    ("kw", "stage", "message"),
    [
        ({"detection": DetectedMask(False, "no mug on the table")}, "detecting",
         "detection failed: no mug on the table"),
        ({"detection": DetectedMask(True, "0 of 90 points", 0)}, "detecting",
         "nothing on the object affords 'grasp the mug' (0 of 90 points)"),
        ({"plan": ValueError("no x field")}, "planning",
         "the detection's affordance cloud is unusable: no x field"),
        ({"plan": GraspPlan(False, "unreachable", stage="ik")}, "planning",
         "no grasp (ik): unreachable"),
        ({"verifier": Verifier("the simulator says lifted=False")}, "verifying",
         "the simulator says lifted=False"),
    ],
)  # fmt: skip
def test_each_failure_says_where_and_why(kw, stage: str, message: str) -> None:
    arm = RecordingArm()
    report = _task(arm, **kw).run("grasp the mug")
    assert not report.success and not report.canceled
    assert report.stage == stage and report.message == message
    if stage in ("detecting", "planning"):
        assert arm.calls == []  # nothing was sent to the arm


def test_an_empty_mask_is_planned_when_points_reach_the_fallback_threshold() -> None:
    """An empty mask admits no grasp, like a mask without one: the planner's fallback
    thresholds still get their chance (and a mask with nothing near them still stops)."""
    arm = RecordingArm()
    heard: list[tuple[str, str]] = []
    empty = DetectedMask(
        True, "0 of 90 points", 0, "cloud", fallback_points=11, fallback_threshold=0.3
    )
    report = _task(arm, detection=empty).run(
        "grasp the cup", feedback=lambda s, m, t: heard.append((s, m))
    )
    assert report.success, report.message
    assert ("planning", "an empty mask; 11 points score at least 0.30") in heard
    none_near = DetectedMask(True, "0 of 90 points", 0, "cloud", fallback_threshold=0.3)
    report = _task(RecordingArm(), detection=none_near).run("grasp the cup")
    assert not report.success and report.stage == "detecting"
    assert "nothing on the object affords 'grasp the cup'" in report.message


def test_an_empty_query_and_a_cancel_before_the_arm_moves_send_nothing() -> None:
    arm = RecordingArm()
    report = _task(arm).run("  ")
    assert not report.success and "the query is empty" in report.message
    report = _task(arm).run("grasp the mug", cancelled=lambda: True)
    assert report.canceled and report.stage == "detecting"
    assert report.message == "canceled while detecting: nothing was sent to the arm"
    waited = PickTask(
        arm=arm, detect=lambda *a: None, plan=lambda c: _plan(), config=PickConfig()
    ).run("grasp the mug")
    assert waited.canceled and "nothing was sent to the arm" in waited.message
    assert arm.calls == []


def test_a_fault_stops_the_arm_and_is_reported_with_its_stage() -> None:
    arm = RecordingArm()

    def broken(query, name, cancelled):
        raise RuntimeError("detector unreachable")

    report = PickTask(arm=arm, detect=broken, plan=lambda c: _plan(), config=PickConfig()).run(
        "grasp the mug"
    )
    assert not report.success
    assert report.message == "pick failed while detecting: detector unreachable"
    assert arm.calls == ["stop"] and "total" in report.timings
