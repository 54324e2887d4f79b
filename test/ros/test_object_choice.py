"""~/detect_affordance over DDS chooses the object a request names (object_name or the query),
says what it found when nothing matches, refuses unknown words, and its stage timings add up to
its total. In process: a private context, the tiny model, three synthetic cameras."""

from __future__ import annotations

import functools
import threading
import time

import numpy as np
import pytest
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from msg_adapters.point_cloud2 import cloud_to_xyz, create_cloud
from msg_adapters.time import ns_to_stamp
from voxafford_core.perception.synthetic import render_scene
from voxafford_core.predictor import AffordancePredictor
from voxafford_interfaces.srv import DetectAffordance
from voxafford_ros.affordance_node import AffordanceNode

TOPICS = ["/camera_0/points", "/camera_1/points", "/camera_2/points"]
MUG, CUP = (0.55, 0.04), (0.36, 0.25)


class Rig:
    """The node, three camera publishers (each ``offsets_s`` behind the clock) and a client."""

    def __init__(self, name: str, topics: list[str], offsets_s=(0.0, 0.0, 0.0), overrides=()):
        import rclpy

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        scene = render_scene(width=240, height=216, seed=1)
        self.node = AffordanceNode(
            context=self.context,
            predictor=_predictor(),
            calibration=scene.calibration,
            cli_args=["--ros-args", "-r", f"__node:={name}"],
            parameter_overrides=[
                Parameter("cloud_topics", value=topics),
                Parameter("perception.max_cloud_age_s", value=2.0),
                *overrides,
            ],
        )
        self.cameras = rclpy.create_node(f"{name}_cameras", context=self.context)
        pubs = [
            self.cameras.create_publisher(PointCloud2, t, qos_profile_sensor_data) for t in topics
        ]
        frames = [f"camera_{i}_depth_optical_frame" for i in range(3)]
        msgs = [create_cloud(scene.clouds[f], frame_id=f) for f in frames]
        self.client = self.cameras.create_client(DetectAffordance, f"/{name}/detect_affordance")
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.cameras)
        self.stop = threading.Event()

        def publish() -> None:
            while not self.stop.is_set():
                now = self.cameras.get_clock().now().nanoseconds
                for pub, msg, offset in zip(pubs, msgs, offsets_s):
                    msg.header.stamp = ns_to_stamp(now - round(offset * 1e9))
                    pub.publish(msg)
                time.sleep(0.2)

        self.threads = [
            threading.Thread(target=self.executor.spin, daemon=True),
            threading.Thread(target=publish, daemon=True),
        ]
        for t in self.threads:
            t.start()
        deadline = time.monotonic() + 60.0
        while any(s.received == 0 for s in self.node.sync.input_stats(0)):
            assert time.monotonic() < deadline, "the node never received all three cameras"
            time.sleep(0.05)

    def __call__(self, query: str, object_name: str = "") -> DetectAffordance.Response:
        assert self.client.wait_for_service(timeout_sec=30.0)
        request = DetectAffordance.Request(query=query, object_name=object_name)
        future = self.client.call_async(request)
        deadline = time.monotonic() + 120.0
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert future.done(), "no reply from detect_affordance"
        return future.result()

    def close(self) -> None:
        self.stop.set()
        self.threads[1].join(timeout=5)
        self.executor.shutdown(timeout_sec=5)
        self.node.destroy_node()
        self.cameras.destroy_node()
        self.context.try_shutdown()


@functools.cache
def _predictor() -> AffordancePredictor:
    return AffordancePredictor.from_preset("tiny", seed=0)


@pytest.fixture(scope="module")
def rig():
    r = Rig("affordance_node", TOPICS)  # one stamp for all three: a synchronised set
    try:
        yield r
    finally:
        r.close()


def _centre(reply) -> np.ndarray:
    return cloud_to_xyz(reply.cloud)[:, :2].mean(axis=0)


def _check_timings(reply) -> dict[str, float]:
    ms = {t.stage: t.ms for t in reply.timings}
    assert list(ms)[-1] == "total" and next(iter(ms)) == "clouds"
    stages = sum(v for k, v in ms.items() if k != "total")
    assert abs(stages - ms["total"]) <= 1e-4 * ms["total"] + 1e-3, ms
    return ms


@pytest.mark.parametrize(
    ("query", "object_name", "xy"),
    [
        ("grasp it", "cup", CUP),
        ("grasp the cup", "", CUP),
        ("grasp the mug by its handle", "", MUG),
        ("grasp it", "mug", MUG),
    ],
)
def test_the_named_object_is_the_target(rig, query: str, object_name: str, xy) -> None:
    reply = rig(query, object_name)
    assert reply.success, reply.message
    assert np.linalg.norm(_centre(reply) - xy) < 0.02, reply.message
    assert "3 cameras fused" in reply.message
    ms = _check_timings(reply)
    assert {"choose_object", "set_scene", "query", "publish", "reply"} <= set(ms)
    # The other three objects come back as obstacles, none of them near the target.
    obstacles = cloud_to_xyz(reply.obstacles)
    assert reply.obstacles.header.frame_id == reply.cloud.header.frame_id
    assert len(obstacles) > 100
    assert np.linalg.norm(obstacles[:, :2] - xy, axis=1).min() > 0.03


def test_a_name_no_cluster_matches(rig) -> None:
    reply = rig("grasp it", "bottle")
    assert not reply.success
    assert "no bottle on the table" in reply.message
    assert "mug" in reply.message and "cm footprint" in reply.message
    assert reply.cloud.width == 0
    ms = _check_timings(reply)
    assert "set_scene" not in ms  # nothing was encoded


def test_an_unknown_word(rig) -> None:
    reply = rig("grasp it", "teapot")
    assert not reply.success
    assert "'teapot' names no object category the model knows" in reply.message
    _check_timings(reply)
    assert rig("grasp it by the handle").success  # still serving


@pytest.mark.parametrize(("slop_s", "fused"), [(1.5, 3), (0.05, 2)])
def test_a_camera_within_the_slop_is_fused(slop_s: float, fused: int) -> None:
    # camera_0's clouds are older than max_cloud_age_s (2.0 s), 1 s before the others: of the
    # same moment within a slop of 1.5 s, not within 0.05 s.
    topics = [f"/offset/camera_{i}/points" for i in range(3)]
    overrides = [Parameter("perception.sync_slop_s", value=slop_s)]
    r = Rig("offset_affordance_node", topics, offsets_s=(2.2, 1.2, 1.2), overrides=overrides)
    try:
        reply = r("grasp the mug by its handle")
    finally:
        r.close()
    assert reply.success, reply.message
    assert f"{fused} cameras fused" in reply.message
    if fused < 3:
        assert "(2 of 3 cameras): /offset/camera_0/points (2." in reply.message
    else:
        assert "stale" not in reply.message
