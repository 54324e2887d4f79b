"""The arm interface the grasp pipeline drives: what the simulator and a real driver implement.

:meth:`ArmInterface.execute` is the single entry for motion: it validates the trajectory
(joint names, hard limits via :func:`check_limits`, start at the current state) and only then
hands it to the implementation's ``_execute_checked``; nothing unchecked ever moves.
``sim.arm.PyBulletArm`` implements it in simulation, ``voxafford_ros.ros_arm.RosArm`` over ROS
topics (a joint trajectory controller and a gripper command).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from voxafford_core.grasping.trajectory import (
    JointTrajectoryData,
    TrajectoryConfig,
    TrajectoryLimitError,
    check_limits,
)


@dataclass
class ExecutionResult:
    """Outcome of a trajectory execution."""

    success: bool
    message: str
    duration: float = 0.0
    max_tracking_error: float = 0.0


class ArmInterface(ABC):
    """A 7-DoF arm with a parallel gripper: joint state, checked trajectories, gripper."""

    def __init__(self, trajectory_config: TrajectoryConfig | None = None) -> None:
        self.trajectory_config = trajectory_config or TrajectoryConfig()

    @property
    @abstractmethod
    def joint_names(self) -> tuple[str, ...]: ...

    @abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Current joint positions ``(7,)`` (rad)."""

    @abstractmethod
    def joint_velocities(self) -> np.ndarray:
        """Current joint velocities ``(7,)`` (rad/s)."""

    def validate(self, trajectory: JointTrajectoryData) -> None:
        """Raise :class:`TrajectoryLimitError` unless ``trajectory`` may be sent as it is."""
        if tuple(trajectory.joint_names) != tuple(self.joint_names):
            raise TrajectoryLimitError(
                f"trajectory joints {list(trajectory.joint_names)} do not match the arm's "
                f"{list(self.joint_names)}; nothing was sent"
            )
        cfg = self.trajectory_config
        check = check_limits(trajectory, cfg.limits, cfg.max_sample_gap_s)
        if not check.ok:
            raise TrajectoryLimitError(
                f"trajectory rejected, nothing was sent: {check.message}. "
                "Re-plan within the limits."
            )
        gap = np.abs(trajectory.positions[0] - self.joint_positions()).max()
        if gap > cfg.start_tolerance_rad:
            raise TrajectoryLimitError(
                f"trajectory starts {gap:.3f} rad from the arm's current position (allowed "
                f"{cfg.start_tolerance_rad:.3f}); nothing was sent. Re-plan from the current state."
            )

    def execute(self, trajectory: JointTrajectoryData) -> ExecutionResult:
        """Validate, then execute ``trajectory``; raises before any motion when invalid."""
        self.validate(trajectory)
        return self._execute_checked(trajectory)

    @abstractmethod
    def _execute_checked(self, trajectory: JointTrajectoryData) -> ExecutionResult:
        """Execute a validated trajectory (implementations only)."""

    @abstractmethod
    def stop(self) -> None:
        """Hold the current position (the safe state after a fault)."""

    def interrupt(self) -> None:
        """End the wait for the motion in progress, holding the arm, and refuse motions until
        :meth:`resume` (a cancel from another thread). Arms whose motions cannot be cut short
        keep this default, which does nothing."""
        return None

    def resume(self) -> None:
        """Accept motions again after :meth:`interrupt`."""
        return None

    @abstractmethod
    def open_gripper(self, width: float = 0.08) -> float:
        """Open to ``width`` (m); returns the reached width."""

    @abstractmethod
    def close_gripper(self, width: float = 0.0, force: float = 40.0) -> float:
        """Close towards ``width`` (m) with at most ``force`` (N); returns the reached width."""

    @abstractmethod
    def gripper_width(self) -> float:
        """Current distance between the fingers (m)."""
