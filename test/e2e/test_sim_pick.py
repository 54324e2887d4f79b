"""The pick loop in simulation: sim_node -> (a detection service) -> grasp_node -> sim_node.

The affordance mask comes from the simulator's ground truth through a DetectAffordance server
in the test, which isolates grasp_node, RosArm and sim_node from the model: this test proves
the robot side picks reliably when the mask is right. The full pipeline with the shipped
model is covered by the demo test.
"""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String

from msg_adapters.point_cloud2 import create_cloud
from voxafford_interfaces.srv import DetectAffordance, Pick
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
        parameter_overrides=[Parameter("detect_service", value="/truth/detect_affordance")],
    )
    oracle = rclpy.create_node("truth", context=ros_context)
    requests: list[str] = []

    def detect(request, response):
        requests.append(request.query)
        # On the simulation thread: the object's rendered points and the ground-truth mask.
        points, mask = sim._call(
            lambda: (lambda pts: (pts, sim.world.affordance_mask(pts)))(sim.world.object_cloud())
        )
        points = points[::3].astype(np.float32)
        mask = mask[::3]
        response.success = True
        response.message = "ground truth"
        response.num_masked = int(mask.sum())
        response.cloud = create_cloud(
            points,
            fields={"affordance": mask.astype(np.float32), "mask": mask.astype(np.uint8)},
            frame_id="panda_link0",
        )
        return response

    oracle.create_service(DetectAffordance, "/truth/detect_affordance", detect)
    truth: list[dict] = []
    oracle.create_subscription(
        String, "/sim_node/ground_truth", lambda m: truth.append(json.loads(m.data)), 10
    )
    executor = MultiThreadedExecutor(num_threads=6, context=ros_context)
    for node in (sim, grasp, oracle):
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield oracle, requests, truth
    executor.shutdown(timeout_sec=5)
    sim.close()
    for node in (sim, grasp, oracle):
        node.destroy_node()


@pytest.mark.slow
def test_pick_the_mug_by_its_handle(loop, wait_until) -> None:
    oracle, requests, truth = loop
    client = oracle.create_client(Pick, "/grasp_node/pick")
    assert client.wait_for_service(timeout_sec=20)
    future = client.call_async(Pick.Request(query="grasp the mug by its handle"))
    assert wait_until(future.done, timeout_s=400), "no answer from /grasp_node/pick"
    reply = future.result()
    assert reply.success, reply.message
    assert requests == ["grasp the mug by its handle"]
    assert truth[-1]["held"] and truth[-1]["lifted"]
    assert 0.0 < reply.grasp_width <= 0.08
    assert reply.grasp_pose.header.frame_id == "panda_link0"
    stages = {t.stage for t in reply.timings}
    assert {"detect", "plan", "execute", "total"} <= stages
