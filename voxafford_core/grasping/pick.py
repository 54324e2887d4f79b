"""Executing a planned grasp on any arm (:class:`~voxafford_core.grasping.arm.ArmInterface`).

The sequence is open → approach → close → lift → check. Every failure stops the arm where it
is (holding position) and says what went wrong; the gripper stays closed on a held object.
The slip check uses only the gripper width, so it works on a real arm as well.

Closing the fingers can push the hand (and the arm) away from the planned grasp configuration;
the planned lift then no longer starts where the arm is and the arm refuses it. With a
``replan_lift`` function (:meth:`GraspPlanner.plan_lift`) the lift is planned again from the
arm's state when it moved less than ``PickConfig.max_replan_gap_rad``; the new lift is checked
like any other trajectory.

A ``cancelled`` function stops a pick between its motions, and after a motion whose wait the
arm cut short when the caller cancelled (as ``RosArm.interrupt`` does): the arm holds where it
is and the gripper is left as it is, open before the grasp and closing or closed on the object
once it was told to close (it is never opened again: it may hold the object).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from voxafford_core.config import check_positive, check_range, param
from voxafford_core.grasping.arm import ArmInterface
from voxafford_core.grasping.planner import GraspPlan
from voxafford_core.grasping.trajectory import JointTrajectoryData, TrajectoryLimitError


@dataclass
class PickConfig:
    """Gripper force and the slip thresholds of a pick."""

    grasp_force: float = param(60.0, description="Gripper force while grasping (N)")
    min_grasp_width: float = param(
        0.002, description="A closed width below this means nothing is between the fingers (m)"
    )
    max_width_loss: float = param(
        0.006, description="Width lost during the lift beyond which the object slipped (m)"
    )
    max_replan_gap_rad: float = param(
        0.3,
        description="Largest joint displacement after closing for which the lift is re-planned "
        "from the arm's state (rad); beyond it the pick stops",
    )

    def __post_init__(self) -> None:
        check_range("PickConfig", "grasp_force", self.grasp_force, 1.0, 140.0)
        check_positive("PickConfig", "min_grasp_width", self.min_grasp_width)
        check_positive("PickConfig", "max_width_loss", self.max_width_loss)
        check_positive("PickConfig", "max_replan_gap_rad", self.max_replan_gap_rad)


@dataclass
class PickOutcome:
    """What happened: ``stage`` is where it stopped (``done`` on success)."""

    success: bool
    stage: str
    message: str
    grasp_width: float = 0.0
    final_width: float = 0.0
    canceled: bool = False


def execute_pick(
    arm: ArmInterface,
    plan: GraspPlan,
    config: PickConfig | None = None,
    *,
    replan_lift: Callable[[np.ndarray], JointTrajectoryData | str] | None = None,
    cancelled: Callable[[], bool] | None = None,
    progress: Callable[[str], None] | None = None,
) -> PickOutcome:
    """Run ``plan`` on ``arm``. Never raises for a fault; the arm is left holding still.

    ``replan_lift(q) -> trajectory or reason`` re-plans the lift when closing moved the arm
    (see the module docstring); without it such a lift is refused by the arm. ``cancelled()``
    is asked before each motion and after each one; when it says True the pick stops there
    (``canceled=True``, ``stage`` the motion it stopped in). ``progress(step)`` is called as
    each motion starts: open, approach, grasp, lift."""
    cfg = config or PickConfig()
    if not plan.success or plan.approach is None or plan.lift is None:
        arm.stop()
        return PickOutcome(False, plan.stage or "plan", f"nothing sent: {plan.message}")

    def stopped(step: str, width: float | None = None) -> PickOutcome | None:
        """The canceled outcome when ``cancelled()`` says so; ``width`` once the gripper was
        told to close."""
        if cancelled is None or not cancelled():
            return None
        arm.stop()
        if width is None:
            gripper = "the gripper stays open"
        elif step == "grasp":
            gripper = f"the gripper is left closing on the object ({width * 1000:.1f} mm)"
        else:
            gripper = f"the gripper stays closed on the object ({width * 1000:.1f} mm)"
        return PickOutcome(
            False,
            step,
            f"canceled during the {step}: the arm holds its position, {gripper}",
            width or 0.0,
            width or 0.0,
            canceled=True,
        )

    def starting(step: str) -> None:
        if progress is not None:
            progress(step)

    if (out := stopped("open")) is not None:
        return out
    starting("open")
    arm.open_gripper()
    if (out := stopped("open")) is not None:
        return out
    starting("approach")
    try:
        result = arm.execute(plan.approach)
    except TrajectoryLimitError as exc:
        arm.stop()
        return PickOutcome(False, "approach", str(exc))
    if (out := stopped("approach")) is not None:
        return out
    if not result.success:
        arm.stop()
        return PickOutcome(False, "approach", result.message)
    starting("grasp")
    width = arm.close_gripper(0.0, cfg.grasp_force)
    if (out := stopped("grasp", width)) is not None:
        return out
    if width < cfg.min_grasp_width:
        arm.stop()
        return PickOutcome(
            False,
            "grasp",
            f"grasp missed: the fingers closed to {width * 1000:.1f} mm",
            width,
            width,
        )
    lift = plan.lift
    gap = float(np.abs(arm.joint_positions() - lift.positions[0]).max())
    # Re-plan from half the arm's start tolerance: the hand still settles against the object
    # after closing, and the arm checks the start again when the lift is sent (a pick of the
    # benchmark measured 0.019 rad here and failed that second check at 0.020).
    if replan_lift is not None and gap > 0.5 * arm.trajectory_config.start_tolerance_rad:
        if gap > cfg.max_replan_gap_rad:
            arm.stop()
            return PickOutcome(
                False,
                "lift",
                f"closing moved the arm {gap:.3f} rad from the grasp configuration (more than "
                f"{cfg.max_replan_gap_rad:.2f}); no lift was sent",
                width,
                arm.gripper_width(),
            )
        replanned = replan_lift(arm.joint_positions())
        if isinstance(replanned, str):
            arm.stop()
            return PickOutcome(
                False,
                "lift",
                f"closing moved the arm {gap:.3f} rad and the lift could not be re-planned: "
                f"{replanned}",
                width,
                arm.gripper_width(),
            )
        lift = replanned
    if (out := stopped("lift", width)) is not None:
        return out
    starting("lift")
    try:
        result = arm.execute(lift)
        if not result.success and replan_lift is not None and not (cancelled and cancelled()):
            # Refused or stopped while the hand is still at the grasp (the controller checks
            # the start itself, and the hand may have settled further since the check here):
            # once more, re-planned from where the arm is now.
            now = arm.joint_positions()
            if float(np.abs(now - lift.positions[0]).max()) <= cfg.max_replan_gap_rad:
                replanned = replan_lift(now)
                if not isinstance(replanned, str):
                    first = result.message
                    result = arm.execute(replanned)
                    if not result.success:
                        result = dataclasses.replace(
                            result, message=f"{first}; re-planned once, then: {result.message}"
                        )
    except TrajectoryLimitError as exc:
        arm.stop()
        return PickOutcome(False, "lift", str(exc), width, arm.gripper_width())
    if (out := stopped("lift", width)) is not None:
        return out
    final = arm.gripper_width()
    if not result.success:
        arm.stop()
        return PickOutcome(False, "lift", result.message, width, final)
    if final < cfg.min_grasp_width or width - final > cfg.max_width_loss:
        arm.stop()
        return PickOutcome(
            False,
            "slip",
            f"object slipped: the gripper width fell from {width * 1000:.1f} to "
            f"{final * 1000:.1f} mm "
            "during the lift; the arm holds its position",
            width,
            final,
        )
    return PickOutcome(
        True, "done", f"picked and lifted; gripper width {final * 1000:.1f} mm", width, final
    )


def grasp_on_region(
    pose: np.ndarray,
    width: float,
    points: np.ndarray,
    mask: np.ndarray,
    *,
    radius: float = 0.01,
) -> tuple[bool, float, float]:
    """Whether a grasp took the object by the region ``mask (N,)`` of ``points (N, 3)``.

    ``pose (4, 4)`` is the TCP in the points' frame (y the closing axis) and ``width`` the
    distance between the contacts; the two contacts lie at ``±width/2`` along y. Each contact
    is judged by the object points within ``radius`` of it (its 5 nearest points when none is
    that close): the grasp is on the region when most of them are region points at both
    contacts. Returns that and the region fraction at each contact. A pick benchmark uses it to
    tell "grasped by its handle" from "grasped anywhere"."""
    pose = np.asarray(pose, dtype=float)
    points = np.asarray(points, dtype=float)
    mask = np.asarray(mask, dtype=bool).reshape(-1)
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be (4, 4), got {pose.shape}")
    if points.ndim != 2 or points.shape[1] != 3 or len(points) != len(mask) or not len(mask):
        raise ValueError(
            f"need points (N, 3) and mask (N,), N > 0; got {points.shape}, {mask.shape}"
        )
    fractions = []
    for side in (-0.5, 0.5):
        contact = pose[:3, 3] + side * float(width) * pose[:3, 1]
        dist = np.linalg.norm(points - contact, axis=1)
        near = dist <= radius
        if not near.any():
            near = np.zeros(len(dist), bool)
            near[np.argsort(dist)[:5]] = True
        fractions.append(float(mask[near].mean()))
    return bool(min(fractions) >= 0.5), fractions[0], fractions[1]
