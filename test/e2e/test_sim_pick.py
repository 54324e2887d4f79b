"""The pick loop in simulation: sim_node -> grasp_node -> sim_node, with the simulator's
ground-truth mask (sim_node's ~/ground_truth_affordance answers like detect_affordance).

This isolates grasp_node, RosArm and sim_node from the model: it proves the robot side picks
when the mask is right. The full pipeline with the shipped model is the demo test's.
"""

from __future__ import annotations

import json
import threading

import pytest
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String

from voxafford_interfaces.srv import Pick
from voxafford_ros.grasp_node import GraspNode
from voxafford_ros.sim_node import SimNode


@pytest.fixture
def loop(ros_context, tmp_path):
    import rclpy

    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("camera_scale", value=0.5),
            Parameter("real_time_factor", value=0.0),
            Parameter("calibration_file", value=str(tmp_path / "cameras.yaml")),
            Parameter("world.renderer", value="tiny"),
            Parameter("seed", value=3),
        ],
    )
    grasp = GraspNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("detect_service", value="/sim_node/ground_truth_affordance")
        ],
    )
    client_node = rclpy.create_node("pick_client", context=ros_context)
    truth: list[dict] = []
    client_node.create_subscription(
        String, "/sim_node/ground_truth", lambda m: truth.append(json.loads(m.data)), 10
    )
    executor = MultiThreadedExecutor(num_threads=6, context=ros_context)
    for node in (sim, grasp, client_node):
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield client_node, truth
    executor.shutdown(timeout_sec=5)
    sim.close()
    for node in (sim, grasp, client_node):
        node.destroy_node()


@pytest.mark.slow
def test_pick_the_mug_by_its_handle(loop, wait_until) -> None:
    client_node, truth = loop
    client = client_node.create_client(Pick, "/grasp_node/pick")
    assert client.wait_for_service(timeout_sec=20)
    future = client.call_async(Pick.Request(query="grasp the mug by its handle"))
    assert wait_until(future.done, timeout_s=400), "no answer from /grasp_node/pick"
    reply = future.result()
    assert reply.success, reply.message
    assert truth[-1]["held"] and truth[-1]["lifted"]
    assert 0.0 < reply.grasp_width <= 0.08
    assert reply.grasp_pose.header.frame_id == "panda_link0"
    stages = {t.stage for t in reply.timings}
    assert {"detect", "plan", "execute", "total"} <= stages
