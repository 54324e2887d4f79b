"""An :class:`~voxafford_core.grasping.arm.ArmInterface` over ROS topics.

Motion goes out as ``trajectory_msgs/JointTrajectory`` on the arm controller's topic (what
ros2_control's joint_trajectory_controller accepts) and gripper widths as ``std_msgs/Float64``;
the state comes back on ``/joint_states``. ``execute`` validates every trajectory against
Franka's limits before anything is published (the interface's contract), then waits until the
joints settle at the final point. Works with sim_node and with a real controller alike; when the
controller reports results (sim_node's ``~/trajectory_result``) a rejection ends the wait at once.

:meth:`RosArm.interrupt` (a canceled pick) ends any wait at once: the arm is sent a hold at its
measured position, which a trajectory controller takes in place of the running trajectory, and
nothing more is sent until :meth:`RosArm.resume`. Malformed joint states and results are dropped
with a warning; they never reach the motion code.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass

import numpy as np
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory

from msg_adapters.joints import arrays_to_joint_trajectory, joint_state_to_arrays
from voxafford_core.config import check_positive, param
from voxafford_core.grasping.arm import ArmInterface, ExecutionResult
from voxafford_core.grasping.trajectory import JointTrajectoryData, TrajectoryConfig
from voxafford_core.robot import PANDA_FINGER_JOINT_NAMES, PANDA_JOINT_NAMES


@dataclass
class RosArmConfig:
    trajectory_topic: str = param(
        "/joint_trajectory_controller/joint_trajectory",
        description="JointTrajectory topic of the arm controller",
    )
    gripper_topic: str = param("/gripper/command", description="Gripper width command topic (m)")
    joint_states_topic: str = param("/joint_states", description="Joint state topic")
    result_topic: str = param(
        "",
        description="Controller's JSON result topic, if it has one (sim_node: "
        "/sim_node/trajectory_result; empty: none, wait until the joints settle)",
    )
    gripper_result_topic: str = param(
        "",
        description="Gripper's JSON result topic, if it has one (sim_node: "
        "/sim_node/gripper_result; empty: wait until it stalls)",
    )
    settle_tolerance_rad: float = param(
        0.01, description="A trajectory is done when every joint is this close to its end"
    )
    timeout_scale: float = param(
        20.0, description="Wait at most timeout_scale x duration + timeout_margin_s for a motion"
    )
    timeout_margin_s: float = param(15.0, description="See timeout_scale (s)")
    gripper_timeout_s: float = param(20.0, description="Longest wait for the gripper (s)")

    def __post_init__(self) -> None:
        for name in (
            "settle_tolerance_rad",
            "timeout_scale",
            "timeout_margin_s",
            "gripper_timeout_s",
        ):
            check_positive("RosArmConfig", name, getattr(self, name))


class RosArm(ArmInterface):
    """The arm behind ``node``'s topics. Waiting methods must run outside the callback group
    that receives ``/joint_states`` (use a multi-threaded executor)."""

    def __init__(
        self,
        node: Node,
        config: RosArmConfig,
        callback_group: CallbackGroup | None = None,
        trajectory_config: TrajectoryConfig | None = None,
    ) -> None:
        super().__init__(trajectory_config)
        self.node = node
        self.config = config
        self._state: JointState | None = None
        self._changed = threading.Condition()
        self._results: list[dict] = []
        self._gripper_results: list[dict] = []
        self._interrupted = False
        self._traj_pub = node.create_publisher(JointTrajectory, config.trajectory_topic, 10)
        self._gripper_pub = node.create_publisher(Float64, config.gripper_topic, 10)
        node.create_subscription(
            JointState, config.joint_states_topic, self._on_state, 10, callback_group=callback_group
        )
        for topic, sink in (
            (config.result_topic, self._results),
            (config.gripper_result_topic, self._gripper_results),
        ):
            if topic:
                node.create_subscription(
                    String,
                    topic,
                    lambda msg, sink=sink: self._on_result(sink, msg),
                    10,
                    callback_group=callback_group,
                )

    # --- state ---------------------------------------------------------------------------------

    def _warn(self, text: str) -> None:
        self.node.get_logger().warning(text, throttle_duration_sec=5.0)

    def _on_state(self, msg: JointState) -> None:
        # A state without the seven arm joints (another publisher on the topic, a hand-only
        # driver) or with non-finite angles must not replace the last good one.
        try:
            arrays = joint_state_to_arrays(msg, PANDA_JOINT_NAMES)
        except ValueError as exc:
            self._warn(f"ignoring a joint state on {self.config.joint_states_topic}: {exc}")
            return
        if arrays.positions.shape != (7,) or not np.isfinite(arrays.positions).all():
            self._warn(
                f"ignoring a joint state on {self.config.joint_states_topic} without 7 finite "
                f"arm positions: {arrays.positions.tolist()}"
            )
            return
        with self._changed:
            self._state = msg
            self._changed.notify_all()

    def _on_result(self, sink: list[dict], msg: String) -> None:
        try:
            report = json.loads(msg.data)
        except ValueError as exc:
            self._warn(f"ignoring a controller result that is not JSON: {exc}")
            return
        if not isinstance(report, dict):
            self._warn(f"ignoring a controller result that is not a JSON object: {msg.data[:80]!r}")
            return
        with self._changed:
            sink.append(report)
            self._changed.notify_all()

    # --- interruption --------------------------------------------------------------------------

    def interrupt(self) -> None:
        """End the wait for the motion in progress (it holds the arm where it is) and send no
        motion or gripper command until :meth:`resume`."""
        with self._changed:
            self._interrupted = True
            self._changed.notify_all()

    def resume(self) -> None:
        """Accept motions again after :meth:`interrupt`."""
        with self._changed:
            self._interrupted = False

    @property
    def interrupted(self) -> bool:
        return self._interrupted

    def wait_for_state(self, timeout_s: float = 10.0) -> bool:
        with self._changed:
            return self._changed.wait_for(lambda: self._state is not None, timeout_s)

    def _arrays(self, names: tuple[str, ...]):
        if self._state is None:
            raise RuntimeError(f"no message on {self.config.joint_states_topic} yet")
        return joint_state_to_arrays(self._state, names)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return PANDA_JOINT_NAMES

    def joint_positions(self) -> np.ndarray:
        return self._arrays(PANDA_JOINT_NAMES).positions

    def joint_velocities(self) -> np.ndarray:
        v = self._arrays(PANDA_JOINT_NAMES).velocities
        return v if v.size else np.zeros(7)

    def gripper_width(self) -> float:
        return float(self._arrays(PANDA_FINGER_JOINT_NAMES).positions.sum())

    # --- motion --------------------------------------------------------------------------------

    def _execute_checked(self, trajectory: JointTrajectoryData) -> ExecutionResult:
        cfg = self.config
        goal = trajectory.positions[-1]
        if self._interrupted:
            return ExecutionResult(False, "interrupted: nothing was sent")
        with self._changed:
            seen = len(self._results)
        msg = arrays_to_joint_trajectory(
            trajectory.joint_names,
            trajectory.times - trajectory.times[0],
            trajectory.positions,
            trajectory.velocities,
            trajectory.accelerations,
        )
        start = time.monotonic()
        self._traj_pub.publish(msg)
        timeout = cfg.timeout_scale * trajectory.duration + cfg.timeout_margin_s

        def settled() -> bool:
            if self._interrupted or len(self._results) > seen:
                return True
            state = self._arrays(PANDA_JOINT_NAMES)
            return bool(np.abs(state.positions - goal).max() < cfg.settle_tolerance_rad)

        # Give the controller time to start before "already at the goal" can count as done.
        time.sleep(min(0.2, trajectory.duration))
        with self._changed:
            done = self._changed.wait_for(settled, timeout)
            report = self._results[seen] if len(self._results) > seen else None
        elapsed = time.monotonic() - start
        if self._interrupted:
            self.stop()
            return ExecutionResult(
                False, f"interrupted after {elapsed:.1f} s: the arm holds its position", elapsed
            )
        if report is not None and not report.get("success", False):
            return ExecutionResult(
                False, f"the controller refused it: {report.get('message')}", elapsed
            )
        if report is not None:  # the controller finished; check where the arm ended up
            with self._changed:
                self._changed.wait_for(
                    lambda: (
                        np.abs(self._arrays(PANDA_JOINT_NAMES).positions - goal).max()
                        < cfg.settle_tolerance_rad
                    ),
                    2.0,
                )
        err = float(np.abs(self.joint_positions() - goal).max())
        if report is not None and err > cfg.settle_tolerance_rad:
            return ExecutionResult(
                False,
                f"the controller finished the trajectory but the arm stopped {err:.3f} rad from "
                "its end (blocked by a contact?)",
                elapsed,
                err,
            )
        if not done or err > cfg.settle_tolerance_rad:
            return ExecutionResult(
                False,
                f"the arm did not reach the trajectory's end within {timeout:.0f} s "
                f"(error {err:.3f} rad)",
                elapsed,
                err,
            )
        return ExecutionResult(True, "trajectory executed", elapsed, err)

    def stop(self) -> None:
        """Hold the current position: a one-point trajectory at the measured joint angles."""
        if self._state is None:
            return
        q = self.joint_positions()
        self._traj_pub.publish(
            arrays_to_joint_trajectory(
                PANDA_JOINT_NAMES, np.array([0.1]), q[None, :], np.zeros((1, 7))
            )
        )

    def _move_gripper(self, width: float) -> float:
        cfg = self.config
        if self._interrupted:
            return self.gripper_width()  # left as it is
        with self._changed:
            seen = len(self._gripper_results)
        self._gripper_pub.publish(Float64(data=float(width)))
        if cfg.gripper_result_topic:
            with self._changed:
                self._changed.wait_for(
                    lambda: self._interrupted or len(self._gripper_results) > seen,
                    cfg.gripper_timeout_s,
                )
            if not self._interrupted:
                time.sleep(0.1)  # the joint state after the motion
            return self.gripper_width()
        # No result topic: done when the width is reached or stops changing (on the object).
        deadline = time.monotonic() + cfg.gripper_timeout_s
        last, still_since = self.gripper_width(), time.monotonic()
        time.sleep(0.2)
        while time.monotonic() < deadline and not self._interrupted:
            now = self.gripper_width()
            if abs(now - width) < 5e-4:
                return now
            if abs(now - last) > 2e-4:
                last, still_since = now, time.monotonic()
            elif time.monotonic() - still_since > 1.0:
                return now
            time.sleep(0.05)
        return self.gripper_width()

    def open_gripper(self, width: float = 0.08) -> float:
        return self._move_gripper(width)

    def close_gripper(self, width: float = 0.0, force: float = 40.0) -> float:
        del force  # the gripper driver applies its configured force
        return self._move_gripper(width)
