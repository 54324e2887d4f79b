"""The pick loop in simulation: sim_node -> grasp_node -> sim_node, with the simulator's
ground-truth mask (sim_node's ~/ground_truth_affordance answers like detect_affordance).

This isolates grasp_node, RosArm and sim_node from the model: it proves the robot side picks
when the mask is right, through the ~/pick action: feedback per stage, and a cancel that holds
the arm. The ~/pick service wraps the same code; the demo test drives it with the shipped model
through the full pipeline.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from msg_adapters.joints import joint_state_to_arrays
from voxafford_core.robot import PANDA_JOINT_NAMES
from voxafford_interfaces.action import Pick as PickAction
from voxafford_ros.grasp_node import GraspNode
from voxafford_ros.sim_node import GRASP_NODE_PARAMETERS, SimNode

SIM_GRASP_PARAMETERS = [Parameter(k, value=v) for k, v in GRASP_NODE_PARAMETERS.items()]

QUERY = "grasp the mug by its handle"


class Loop:
    """sim_node, grasp_node and a client node on one multi-threaded executor."""

    def __init__(self, context, tmp_path, real_time_factor: float) -> None:
        import rclpy

        self.sim = SimNode(
            context=context,
            parameter_overrides=[
                Parameter("camera_scale", value=0.5),
                Parameter("real_time_factor", value=real_time_factor),
                Parameter("calibration_file", value=str(tmp_path / "cameras.yaml")),
                Parameter("world.renderer", value="tiny"),
                Parameter("seed", value=3),
            ],
        )
        self.grasp = GraspNode(
            context=context,
            parameter_overrides=[
                Parameter("detect_service", value="/sim_node/ground_truth_affordance"),
                *SIM_GRASP_PARAMETERS,
            ],
        )
        self.client = rclpy.create_node("pick_client", context=context)
        self.truth: list[dict] = []
        self.states: list[JointState] = []
        self.results: list[dict] = []
        self.client.create_subscription(
            String, "/sim_node/ground_truth", lambda m: self.truth.append(json.loads(m.data)), 10
        )
        self.client.create_subscription(JointState, "/joint_states", self.states.append, 10)
        self.client.create_subscription(
            String,
            "/sim_node/trajectory_result",
            lambda m: self.results.append(json.loads(m.data)),
            10,
        )
        self.action = ActionClient(self.client, PickAction, "/grasp_node/pick")
        self.executor = MultiThreadedExecutor(num_threads=8, context=context)
        for node in (self.sim, self.grasp, self.client):
            self.executor.add_node(node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def arm_q(self) -> np.ndarray:
        return joint_state_to_arrays(self.states[-1], PANDA_JOINT_NAMES).positions

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5)
        self.action.destroy()
        self.sim.close()
        for node in (self.sim, self.grasp, self.client):
            node.destroy_node()


@pytest.fixture
def loop(ros_context, tmp_path):
    loop = Loop(ros_context, tmp_path, real_time_factor=0.0)
    yield loop
    loop.close()


@pytest.fixture
def real_time_loop(ros_context, tmp_path):
    """The simulation paced at wall-clock speed, so that a motion lasts long enough to cancel."""
    loop = Loop(ros_context, tmp_path, real_time_factor=1.0)
    yield loop
    loop.close()


def send_pick(loop, wait_until) -> tuple[ClientGoalHandle, list[PickAction.Feedback]]:
    """Send the ~/pick goal for ``QUERY`` and assert that it is accepted. Returns the goal's
    handle and the list that its feedback messages are appended to as they arrive."""
    assert loop.action.wait_for_server(timeout_sec=20)
    feedback: list[PickAction.Feedback] = []
    sent = loop.action.send_goal_async(
        PickAction.Goal(query=QUERY), feedback_callback=lambda m: feedback.append(m.feedback)
    )
    assert wait_until(sent.done, timeout_s=30)
    handle = sent.result()
    assert handle.accepted
    return handle, feedback


@pytest.mark.slow
def test_pick_the_mug_by_its_handle(loop, wait_until) -> None:
    """The ~/pick action: feedback per stage, then a lift the simulator confirms."""
    handle, feedback = send_pick(loop, wait_until)
    done = handle.get_result_async()
    assert wait_until(done.done, timeout_s=400), "no result from the ~/pick action"
    status, result = done.result().status, done.result().result
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.success and not result.canceled
    assert result.stage == "done" and result.step == "done"
    assert loop.truth[-1]["held"] and loop.truth[-1]["lifted"]
    assert result.grasp_pose.header.frame_id == "panda_link0" and 0 < result.grasp_width <= 0.08
    # Stages in order, each once; the motions inside executing reported as they start.
    stages = [f.stage for f in feedback]
    assert list(dict.fromkeys(stages)) == ["detecting", "planning", "executing", "verifying"]
    motions = [f.message for f in feedback if f.stage == "executing"]
    assert [m for m in ("open", "approach", "grasp", "lift") if m in motions] == [
        "open",
        "approach",
        "grasp",
        "lift",
    ]
    # Feedback carries the finished stages' timings, which the result repeats.
    last = {t.stage: t.ms for t in feedback[-1].timings}
    ms = {t.stage: t.ms for t in result.timings}
    assert {"detect", "plan", "execute", "verify", "total"} == set(ms)
    for stage in ("detect", "plan", "execute"):
        assert last[stage] == pytest.approx(ms[stage])
    assert ms["total"] >= ms["detect"] + ms["plan"] + ms["execute"] + ms["verify"] - 1.0


@pytest.mark.slow
def test_cancel_holds_the_arm_and_says_where_it_stopped(real_time_loop, wait_until) -> None:
    loop = real_time_loop
    handle, feedback = send_pick(loop, wait_until)
    assert wait_until(lambda: any(f.message == "approach" for f in feedback), timeout_s=120)
    time.sleep(1.0)  # well into the approach: the arm is moving
    moving = np.abs(joint_state_to_arrays(loop.states[-1], PANDA_JOINT_NAMES).velocities).max()
    assert moving > 0.02, "the arm was not moving when the cancel was sent"
    # A second goal meanwhile is refused with the reason.
    other = loop.action.send_goal_async(PickAction.Goal(query=QUERY))
    assert wait_until(other.done, timeout_s=30)
    other_result = other.result().get_result_async()
    assert wait_until(other_result.done, timeout_s=30)
    assert other_result.result().status == GoalStatus.STATUS_ABORTED
    assert "already running" in other_result.result().result.message

    canceling = handle.cancel_goal_async()
    assert wait_until(canceling.done, timeout_s=30)
    assert len(canceling.result().goals_canceling) == 1
    done = handle.get_result_async()
    assert wait_until(done.done, timeout_s=60), "no result after the cancel"
    status, result = done.result().status, done.result().result
    assert status == GoalStatus.STATUS_CANCELED, result.message
    assert result.canceled and not result.success
    assert result.stage == "executing" and result.step == "approach", result.message
    assert "holds its position" in result.message and "gripper stays open" in result.message
    assert {"detect", "plan", "execute", "total"} <= {t.stage for t in result.timings}
    # The simulated controller replaced the approach by the hold: the arm stands still, away
    # from the grasp, with the gripper open and the mug on the table.
    assert wait_until(
        lambda: any("replaced by a newer trajectory" in r["message"] for r in loop.results),
        timeout_s=10,
    ), loop.results
    time.sleep(1.0)
    q_then = loop.arm_q()
    time.sleep(1.0)
    assert np.abs(loop.arm_q() - q_then).max() < 2e-3
    assert np.abs(joint_state_to_arrays(loop.states[-1], PANDA_JOINT_NAMES).velocities).max() < 0.01
    truth = loop.truth[-1]
    assert truth["gripper_width"] > 0.07 and not truth["held"] and not truth["lifted"]
