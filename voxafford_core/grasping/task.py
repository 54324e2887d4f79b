"""One pick from a request to a verified lift, on any arm and any detector: :class:`PickTask`.

The stages, in order: ``detecting`` (ask for the query's affordance mask), ``planning`` (a
grasp on the masked region), ``executing`` (:func:`~voxafford_core.grasping.pick.execute_pick`)
and ``verifying`` (the gripper width, checked while executing, and a :class:`LiftVerifier`
when one is given, e.g. a simulator's ground truth). Each stage is timed; ``feedback`` hears
every stage and motion as it starts. ``cancelled()`` is polled between and during the stages:
before anything was sent to the arm, nothing is; after, the arm holds where it is.

The task never raises: a fault stops the arm and is reported with the stage it happened in.
``grasp_node`` is its ROS adapter (detection over a service, the arm over topics).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from voxafford_core.grasping.arm import ArmInterface
from voxafford_core.grasping.pick import PickConfig, execute_pick
from voxafford_core.grasping.planner import GraspPlan

#: The stages of a pick, in order, and the name of each one's timing.
STAGES: dict[str, str] = {
    "detecting": "detect",
    "planning": "plan",
    "executing": "execute",
    "verifying": "verify",
}
NOTHING_SENT = "nothing was sent to the arm"

#: ``feedback(stage, message, timings_ms)``.
Feedback = Callable[[str, str, dict[str, float]], None]


@dataclass
class PickReport:
    """One pick's outcome.

    ``stage`` is the stage it ended in (``done`` on success), ``step`` the motion within
    ``executing``; ``grasp_pose (4, 4)`` the planned TCP pose in the base frame or None;
    ``timings`` in ms per stage (``detect``, ``plan``, ``execute``, ``verify``, ``total``).
    """

    success: bool = False
    message: str = ""
    canceled: bool = False
    stage: str = ""
    step: str = ""
    grasp_pose: np.ndarray | None = None
    width: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class DetectedMask:
    """A detector's answer: ``num_masked`` points afford the query; ``cloud`` is what the
    task's ``plan`` function plans on (for ``grasp_node``, the reply's PointCloud2).

    ``fallback_points``: how many points reach the lowest of the planner's fallback thresholds
    (``threshold``): when the mask is empty but some do, the task still plans, and the planner
    falls back to them, as it does for a mask that admits no grasp."""

    success: bool
    message: str
    num_masked: int = 0
    cloud: Any = None
    fallback_points: int = 0
    fallback_threshold: float = 0.0


class LiftVerifier(Protocol):
    """Checks a lift independently of the gripper: :meth:`before` is called before the arm
    moves, :meth:`after` with its value once the lift is done."""

    def before(self) -> Any:
        """What the check needs to know from before the pick (e.g. whether the object was
        already off the table)."""

    def after(self, before: Any) -> str | None:
        """``None`` when the lift is confirmed, else why it is not."""


class StageClock:
    """Times the stages of one pick into ``report.timings`` and reports each change through
    ``feedback``."""

    def __init__(self, report: PickReport, feedback: Feedback | None) -> None:
        self.report = report
        self.feedback = feedback
        self.current = ""  # the stage being timed (report.stage becomes "done" at the end)
        self.start = self._since = time.perf_counter()

    def enter(self, stage: str, message: str = "") -> None:
        self._close()
        self.report.stage = self.current = stage
        self._since = time.perf_counter()
        self.note(message)

    def note(self, message: str) -> None:
        if self.feedback is None or not self.current:
            return
        timings = dict(self.report.timings)
        timings[STAGES[self.current]] = (time.perf_counter() - self._since) * 1e3
        self.feedback(self.current, message, timings)

    def _close(self) -> None:
        if self.current:
            self.report.timings[STAGES[self.current]] = (time.perf_counter() - self._since) * 1e3

    def finish(self) -> None:
        self._close()
        self.current = ""
        self.report.timings["total"] = (time.perf_counter() - self.start) * 1e3


class PickTask:
    """Detect, plan, execute and verify one pick.

    Args:
        arm: the arm that executes (stopped on any fault, resumed before and after a pick).
        detect: ``detect(query, object_name, cancelled)`` -> :class:`DetectedMask`, or None
            when ``cancelled()`` became true while waiting; may raise on a detector fault.
        plan: ``plan(cloud)`` -> :class:`GraspPlan` on a detection's ``cloud``; raises
            ``ValueError`` for a cloud it cannot use.
        config: gripper force and slip thresholds.
        replan_lift: re-plans the lift from the arm's state after closing (see
            :func:`execute_pick`).
        verifier: an independent check of the lift; None: the gripper width only.
        detector_name: how messages name the detector.
    """

    def __init__(
        self,
        *,
        arm: ArmInterface,
        detect: Callable[[str, str, Callable[[], bool]], DetectedMask | None],
        plan: Callable[[Any], GraspPlan],
        config: PickConfig,
        replan_lift: Callable[[np.ndarray], Any] | None = None,
        verifier: LiftVerifier | None = None,
        detector_name: str = "the detector",
    ) -> None:
        self.arm = arm
        self.detect = detect
        self.plan = plan
        self.config = config
        self.replan_lift = replan_lift
        self.verifier = verifier
        self.detector_name = detector_name
        #: Called with each finished plan that has a pose (e.g. to draw it).
        self.on_plan: Callable[[GraspPlan], None] | None = None

    def run(
        self,
        query: str,
        object_name: str = "",
        *,
        cancelled: Callable[[], bool] = lambda: False,
        feedback: Feedback | None = None,
    ) -> PickReport:
        """One pick; never raises (a fault stops the arm and is reported with its stage)."""
        report = PickReport()
        clock = StageClock(report, feedback)
        self.arm.resume()
        try:
            self._pick(query, object_name, report, clock, cancelled)
        except Exception as exc:  # every request gets an answer; the arm is left holding
            self.arm.stop()
            report.success, report.message = False, f"pick failed while {report.stage}: {exc}"
        finally:
            clock.finish()
            self.arm.resume()
        return report

    @staticmethod
    def _canceled(report: PickReport, what: str) -> None:
        report.success, report.canceled = False, True
        report.message = f"canceled while {report.stage}: {what}"

    def _pick(
        self,
        query: str,
        object_name: str,
        report: PickReport,
        clock: StageClock,
        cancelled: Callable[[], bool],
    ) -> None:
        clock.enter("detecting", f"asking {self.detector_name}")
        if not query.strip():
            report.message = (
                "the query is empty; say what to grasp, e.g. 'grasp the mug by its handle'"
            )
            return
        if cancelled():
            self._canceled(report, NOTHING_SENT)
            return
        detection = self.detect(query, object_name, cancelled)
        if detection is None:
            self._canceled(report, NOTHING_SENT)
            return
        if not detection.success:
            report.message = f"detection failed: {detection.message}"
            return
        if detection.num_masked == 0 and detection.fallback_points == 0:
            report.message = f"nothing on the object affords '{query}' ({detection.message})"
            return
        if detection.num_masked == 0:
            clock.enter(
                "planning",
                f"an empty mask; {detection.fallback_points} points score at least "
                f"{detection.fallback_threshold:.2f}",
            )
        else:
            clock.enter("planning", f"{detection.num_masked} masked points")
        try:
            plan = self.plan(detection.cloud)
        except ValueError as exc:
            report.message = f"the detection's affordance cloud is unusable: {exc}"
            return
        if plan.grasp_pose is not None:
            report.grasp_pose, report.width = plan.grasp_pose, float(plan.width)
            if self.on_plan is not None:
                self.on_plan(plan)
        if cancelled():
            self._canceled(report, NOTHING_SENT)
            return
        if not plan.success:
            report.message = f"no grasp ({plan.stage}): {plan.message}"
            return
        before = self.verifier.before() if self.verifier is not None else None
        clock.enter("executing", "open")

        def step(name: str) -> None:
            report.step = name
            if name != "open":  # entering the stage said so
                clock.note(name)

        outcome = execute_pick(
            self.arm,
            plan,
            self.config,
            replan_lift=self.replan_lift,
            cancelled=cancelled,
            progress=step,
        )
        report.step = outcome.stage
        if outcome.canceled:
            report.success, report.canceled = False, True
            report.message = f"canceled while executing: {outcome.message}"
            return
        report.message = f"{outcome.stage}: {outcome.message}"
        if plan.region:
            report.message += f" (grasp {plan.region})"
        if not outcome.success:
            return
        clock.enter("verifying", "gripper width" + (" and lift check" if self.verifier else ""))
        if self.verifier is not None:
            problem = self.verifier.after(before)
            if problem is not None:
                report.message = problem
                return
        report.success, report.stage = True, "done"
