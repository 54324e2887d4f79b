"""The PyBullet implementation of :class:`voxafford_core.grasping.arm.ArmInterface`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from voxafford_core.config import check_positive, check_range, param
from voxafford_core.grasping.arm import ArmInterface, ExecutionResult
from voxafford_core.grasping.trajectory import (
    JointTrajectoryData,
    TrajectoryConfig,
)
from voxafford_core.robot import PANDA_JOINT_NAMES

# Franka's joint torque limits (Nm), used as the motors' force caps.
FRANKA_TAU_MAX: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


@dataclass
class PyBulletArmConfig:
    """Joint servo and gripper behaviour of the simulated Panda."""

    position_gain: float = param(
        0.3, description="PyBullet position-control gain of the arm joints"
    )
    velocity_gain: float = param(
        1.0, description="PyBullet velocity-control gain of the arm joints"
    )
    settle_time: float = param(
        0.3, description="Time the final point is held after a trajectory (s)"
    )
    abort_tracking_error: float = param(
        0.15, description="Tracking error that aborts a trajectory and holds the arm (rad)"
    )
    gripper_speed: float = param(
        0.1, description="Finger closing speed (m/s, both fingers together)"
    )
    gripper_timeout: float = param(1.5, description="Longest time a gripper command may take (s)")
    gripper_max_force: float = param(70.0, description="Franka hand's continuous force limit (N)")

    def __post_init__(self) -> None:
        check_range("PyBulletArmConfig", "position_gain", self.position_gain, 1e-3, 1.0)
        check_range("PyBulletArmConfig", "velocity_gain", self.velocity_gain, 0.0, 2.0)
        for name in (
            "settle_time",
            "abort_tracking_error",
            "gripper_speed",
            "gripper_timeout",
            "gripper_max_force",
        ):
            check_positive("PyBulletArmConfig", name, getattr(self, name))


class PyBulletArm(ArmInterface):
    """The Panda of a :class:`sim.world.SimWorld`, stepping the world while it moves."""

    def __init__(
        self,
        world,
        config: PyBulletArmConfig | None = None,
        trajectory_config: TrajectoryConfig | None = None,
    ) -> None:
        super().__init__(trajectory_config)
        from sim.world import ARM_JOINTS, FINGER_JOINTS

        self.world = world
        self.config = config or PyBulletArmConfig()
        self._arm = list(ARM_JOINTS)
        self._fingers = list(FINGER_JOINTS)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return PANDA_JOINT_NAMES

    def _states(self, joints: list[int]) -> list[tuple]:
        return p.getJointStates(self.world.robot, joints, physicsClientId=self.world.client)

    def joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self._states(self._arm)])

    def joint_velocities(self) -> np.ndarray:
        return np.array([s[1] for s in self._states(self._arm)])

    def _command(self, q: np.ndarray, v: np.ndarray) -> None:
        cfg = self.config
        p.setJointMotorControlArray(
            self.world.robot,
            self._arm,
            p.POSITION_CONTROL,
            targetPositions=q.tolist(),
            targetVelocities=v.tolist(),
            forces=list(FRANKA_TAU_MAX),
            positionGains=[cfg.position_gain] * 7,
            velocityGains=[cfg.velocity_gain] * 7,
            physicsClientId=self.world.client,
        )

    def _execute_checked(self, trajectory: JointTrajectoryData) -> ExecutionResult:
        dt = self.world.config.time_step
        steps = int(np.ceil(trajectory.duration / dt))
        worst = 0.0
        t0 = trajectory.times[0]
        for k in range(1, steps + 1):
            q, v = trajectory.sample(t0 + k * dt)
            self._command(q, v)
            self.world.step()
            err = float(np.abs(self.joint_positions() - q).max())
            worst = max(worst, err)
            if err > self.config.abort_tracking_error:
                self.stop()
                return ExecutionResult(
                    False,
                    f"aborted at t = {k * dt:.2f} s: tracking error {err:.3f} rad (a collision?); "
                    "the arm holds its position",
                    k * dt,
                    worst,
                )
        final = trajectory.positions[-1]
        self._command(final, np.zeros(7))
        self.world.step(int(np.ceil(self.config.settle_time / dt)))
        err = float(np.abs(self.joint_positions() - final).max())
        return ExecutionResult(True, "trajectory executed", trajectory.duration, max(worst, err))

    def stop(self) -> None:
        self._command(self.joint_positions(), np.zeros(7))

    def gripper_width(self) -> float:
        return float(sum(s[0] for s in self._states(self._fingers)))

    def _move_fingers(self, width: float, force: float) -> float:
        width = float(np.clip(width, 0.0, 0.08))
        force = float(min(force, self.config.gripper_max_force))
        dt = self.world.config.time_step
        p.setJointMotorControlArray(
            self.world.robot,
            self._fingers,
            p.POSITION_CONTROL,
            targetPositions=[width / 2, width / 2],
            forces=[force, force],
            physicsClientId=self.world.client,
        )
        for j in self._fingers:
            # Each finger moves at half the gripper's closing speed.
            p.setJointMotorControl2(
                self.world.robot,
                j,
                p.POSITION_CONTROL,
                targetPosition=width / 2,
                force=force,
                maxVelocity=self.config.gripper_speed / 2,
                positionGain=1.0,
                physicsClientId=self.world.client,
            )
        still = 0
        steps = int(self.config.gripper_timeout / dt)
        for k in range(steps):
            self.world.step()
            if abs(self.gripper_width() - width) < 2e-4:
                break
            speed = abs(sum(s[1] for s in self._states(self._fingers)))
            still = still + 1 if speed < 5e-4 else 0
            if k > 20 and still > 20:  # stalled on an object
                break
        self.world.step(10)
        return self.gripper_width()

    def open_gripper(self, width: float = 0.08) -> float:
        return self._move_fingers(width, self.config.gripper_max_force)

    def close_gripper(self, width: float = 0.0, force: float = 40.0) -> float:
        return self._move_fingers(width, force)
