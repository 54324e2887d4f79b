"""affordance_node in process: a private context, a real multi-threaded executor, the tiny model.

Three synthetic depth cameras (ray-cast tabletop with a mug and clutter) publish over DDS; a
client calls ~/detect_affordance. Bad input of every kind gets success=false and a reason.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import String

from msg_adapters.point_cloud2 import create_cloud, field_names, read_field
from voxafford_core.perception.synthetic import render_scene
from voxafford_core.predictor import AffordancePredictor
from voxafford_interfaces.srv import DetectAffordance
from voxafford_ros.affordance_node import AffordanceNode

TOPICS = ["/camera_0/points", "/camera_1/points", "/camera_2/points"]
MUG_XY = np.array([0.55, 0.04])


@pytest.fixture(scope="module")
def scene():
    return render_scene(width=240, height=216, seed=1)


@pytest.fixture(scope="module")
def predictor():
    return AffordancePredictor.from_preset("tiny", seed=0)


class Rig:
    """The node, three camera publishers and a client, spun by one executor thread."""

    def __init__(self, context, scene, predictor, overrides=()):
        import rclpy

        self.node = AffordanceNode(
            context=context,
            predictor=predictor,
            calibration=scene.calibration,
            parameter_overrides=[
                Parameter("cloud_topics", value=TOPICS),
                Parameter("perception.max_cloud_age_s", value=1.0),
                *overrides,
            ],
        )
        self.cameras = rclpy.create_node("cameras", context=context)
        self.pubs = [
            self.cameras.create_publisher(PointCloud2, t, qos_profile_sensor_data) for t in TOPICS
        ]
        self.client = self.cameras.create_client(
            DetectAffordance, "/affordance_node/detect_affordance"
        )
        self.affordance: list[PointCloud2] = []
        self.cameras.create_subscription(
            PointCloud2, "/affordance_node/affordance_cloud", self.affordance.append, 1
        )
        self.query_pub = self.cameras.create_publisher(String, "/affordance_node/query", 10)
        self.msgs = {
            i: create_cloud(
                scene.clouds[f"camera_{i}_depth_optical_frame"],
                frame_id=f"camera_{i}_depth_optical_frame",
            )
            for i in range(3)
        }
        self.live = {0, 1, 2}
        self.executor = MultiThreadedExecutor(num_threads=4, context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.cameras)
        self._stop = threading.Event()
        self._spin = threading.Thread(target=self.executor.spin, daemon=True)
        self._spin.start()
        self._camera_thread = threading.Thread(target=self._publish_loop, daemon=True)
        self._camera_thread.start()

    def _publish_loop(self):
        while not self._stop.is_set():
            stamp = self.cameras.get_clock().now().to_msg()
            for i in sorted(self.live):
                self.msgs[i].header.stamp = stamp
                self.pubs[i].publish(self.msgs[i])
            time.sleep(0.1)

    def call(self, query, object_name="", threshold=0.0, timeout=60.0):
        assert self.client.wait_for_service(timeout_sec=20.0)
        future = self.client.call_async(
            DetectAffordance.Request(query=query, object_name=object_name, threshold=threshold)
        )
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert future.done(), "no reply from detect_affordance"
        return future.result()

    def wait_for_clouds(self, timeout=20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.node.sync.stale_inputs(self.node.get_clock().now().nanoseconds):
                return
            time.sleep(0.05)
        raise AssertionError("the node never received all three cameras")

    def close(self):
        self._stop.set()
        self._camera_thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=5)
        self.node.destroy_node()
        self.cameras.destroy_node()


@pytest.fixture
def rig(ros_context, scene, predictor):
    r = Rig(ros_context, scene, predictor)
    yield r
    r.close()


def test_detects_on_the_mug(rig) -> None:
    rig.wait_for_clouds()
    # No object word: the target is the cluster nearest the workspace centre (the mug). With
    # an object word the (here untrained) model would choose among the clusters.
    reply = rig.call("grasp it by the handle", threshold=0.5)
    assert reply.success, reply.message
    cloud = reply.cloud
    assert field_names(cloud) == ["x", "y", "z", "affordance", "mask"]
    assert cloud.header.frame_id == "panda_link0"
    n = cloud.width
    assert n > 100
    from msg_adapters.point_cloud2 import cloud_to_xyz

    xyz = cloud_to_xyz(cloud)
    # The target is the mug: its points lie around the mug's axis, up to 10 cm high.
    assert np.linalg.norm(xyz[:, :2] - MUG_XY, axis=1).max() < 0.09
    assert np.linalg.norm(xyz[:, :2].mean(axis=0) - MUG_XY) < 0.03
    assert xyz[:, 2].max() < 0.11 and xyz[:, 2].min() > -0.005
    scores = read_field(cloud, "affordance")
    mask = read_field(cloud, "mask")
    assert np.all((scores >= 0) & (scores <= 1))
    np.testing.assert_array_equal(mask, (scores >= 0.5).astype(np.uint8))
    assert reply.num_masked == int(mask.sum())
    stages = {t.stage for t in reply.timings}
    assert {"clouds", "perception_cluster", "set_scene", "query", "publish", "total"} <= stages
    ms = {t.stage: t.ms for t in reply.timings}
    assert abs(sum(v for k, v in ms.items() if k != "total") - ms["total"]) < 1e-3 * ms["total"]
    assert abs(reply.threshold - 0.5) < 1e-6


@pytest.mark.parametrize(
    ("query", "threshold", "expected"),
    [
        ("", 0.0, "query is empty"),
        ("   ", 0.0, "query is empty"),
        ("grasp " * 100, 0.0, "limit is 300"),
        ("grasp the mug", 1.5, "threshold must be in"),
        ("grasp the mug", float("nan"), "threshold must be in"),
    ],
)
def test_bad_requests_get_reasons(rig, query, threshold, expected) -> None:
    rig.wait_for_clouds()
    reply = rig.call(query, threshold=threshold)
    assert not reply.success
    assert expected in reply.message
    assert rig.call("grasp the mug").success  # still serving


def test_camera_that_stops_is_named_and_others_are_used(rig) -> None:
    rig.wait_for_clouds()
    rig.live.discard(2)
    time.sleep(1.5)
    reply = rig.call("grasp the mug by its handle")
    assert reply.success, reply.message
    assert "/camera_2/points" in reply.message and "stale" in reply.message


@pytest.mark.parametrize(("wait_s", "fused"), [(3.0, 3), (0.0, 2)])
def test_a_request_waits_for_a_camera_that_comes_back(ros_context, scene, predictor, wait_s, fused):
    """A camera that publishes again while a request waits (``camera_wait_s``) is fused; with
    no wait the request works on the other two and names it."""
    r = Rig(ros_context, scene, predictor, [Parameter("perception.camera_wait_s", value=wait_s)])
    try:
        r.wait_for_clouds()
        r.live.discard(2)
        time.sleep(1.5)  # camera 2 is stale (max_cloud_age_s 1.0)
        threading.Timer(0.5, lambda: r.live.add(2)).start()
        reply = r.call("grasp the mug by its handle")
        assert reply.success, reply.message
        assert f"{fused} cameras fused" in reply.message, reply.message
        assert ("stale" in reply.message) == (fused < 3), reply.message
    finally:
        r.close()


def test_no_cameras_at_all(rig) -> None:
    rig.live.clear()
    time.sleep(1.5)
    reply = rig.call("grasp the mug")
    assert not reply.success
    assert "no fresh cloud" in reply.message


def test_nan_and_unknown_frames_and_malformed_clouds(rig, scene) -> None:
    rig.wait_for_clouds()
    nan = np.full((1000, 3), np.nan, dtype=np.float32)
    for i in range(3):
        rig.msgs[i] = create_cloud(nan, frame_id=f"camera_{i}_depth_optical_frame")
    time.sleep(0.5)
    reply = rig.call("grasp the mug")
    assert not reply.success and reply.message

    for i in range(3):
        rig.msgs[i] = create_cloud(
            scene.clouds[f"camera_{i}_depth_optical_frame"], frame_id="nowhere"
        )
    time.sleep(0.5)
    reply = rig.call("grasp the mug")
    assert not reply.success and "nowhere" in reply.message

    bad = PointCloud2(height=1, width=10, point_step=12, row_step=120)
    bad.fields = [PointField(name="x", offset=0, datatype=7, count=1)]
    bad.data = bytes(120)
    for i in range(3):
        rig.msgs[i] = bad
    time.sleep(0.5)
    reply = rig.call("grasp the mug")
    assert not reply.success  # the malformed clouds were dropped, the old ones went stale


def test_query_topic_publishes_affordance_cloud(rig) -> None:
    rig.wait_for_clouds()
    rig.query_pub.publish(String(data="grasp the mug by its handle"))
    deadline = time.monotonic() + 60
    while not rig.affordance and time.monotonic() < deadline:
        time.sleep(0.05)
    assert rig.affordance, "nothing on ~/affordance_cloud after a ~/query"
    assert "affordance" in field_names(rig.affordance[-1])


def test_invalid_parameter_change_is_rejected(rig) -> None:
    result = rig.node.set_parameters([Parameter("perception.voxel_size", value=-0.1)])[0]
    assert not result.successful and "voxel_size" in result.reason
    assert rig.node.detector_config.perception.voxel_size == 0.005
    ok = rig.node.set_parameters([Parameter("perception.voxel_size", value=0.006)])[0]
    assert ok.successful
    assert rig.node.detector.pipeline.config.voxel_size == 0.006


def test_samplings_change_keeps_the_loaded_model(rig) -> None:
    model = rig.node.detector.predictor.model
    bad = rig.node.set_parameters([Parameter("samplings", value=0)])[0]
    assert not bad.successful and "samplings" in bad.reason
    try:
        assert rig.node.set_parameters([Parameter("samplings", value=2)])[0].successful
        assert rig.node.detector.predictor.samplings == 2
        assert rig.node.detector.predictor.model is model
        rig.wait_for_clouds()
        reply = rig.call("grasp the mug by its handle")
        assert reply.success, reply.message
    finally:
        rig.node.set_parameters([Parameter("samplings", value=1)])


@pytest.fixture(scope="module")
def fuzz_node(scene, predictor):
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    node = AffordanceNode(
        context=context,
        predictor=predictor,
        calibration=scene.calibration,
        parameter_overrides=[Parameter("cloud_topics", value=["/fuzz/points"])],
    )
    yield node
    node.destroy_node()
    context.try_shutdown()


@settings(max_examples=25, deadline=None)
@given(
    width=st.integers(0, 50),
    point_step=st.integers(0, 20),
    nbytes=st.integers(0, 600),
    names=st.lists(st.sampled_from(["x", "y", "z", "w"]), max_size=4),
    query=st.text(max_size=400),
    threshold=st.floats(allow_nan=True, allow_infinity=True),
)
def test_random_malformed_input_never_crashes(
    fuzz_node, width, point_step, nbytes, names, query, threshold
) -> None:
    msg = PointCloud2(height=1, width=width, point_step=point_step, row_step=width * point_step)
    msg.fields = [
        PointField(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate(names)
    ]
    msg.data = bytes(nbytes)
    msg.header.frame_id = "camera_0_depth_optical_frame"
    msg.header.stamp = fuzz_node.get_clock().now().to_msg()
    fuzz_node._on_cloud(0, msg)
    detection = fuzz_node.detect(query, threshold=threshold)
    assert isinstance(detection.message, str) and detection.message
    assert not detection.success or detection.points.shape[1] == 3


def test_a_clock_jump_back_resets_the_synchroniser(ros_context, scene, predictor, wait_until):
    """use_sim_time with a /clock that goes back (a bag that loops): the clouds held are of the
    old timeline and are dropped; a jump forward keeps them."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    from msg_adapters.time import ns_to_stamp

    topics = ["/jump/camera_0/points", "/jump/camera_1/points", "/jump/camera_2/points"]
    node = AffordanceNode(
        context=ros_context,
        predictor=predictor,
        calibration=scene.calibration,
        parameter_overrides=[
            Parameter("cloud_topics", value=topics),
            Parameter("use_sim_time", value=True),
        ],
    )
    source = rclpy.create_node("clock_source", context=ros_context)
    clock = source.create_publisher(Clock, "/clock", 10)
    executor = MultiThreadedExecutor(num_threads=2, context=ros_context)
    executor.add_node(node)
    executor.add_node(source)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()

    def set_clock(seconds: float) -> None:
        ns = int(seconds * 1e9)

        def there() -> bool:
            clock.publish(Clock(clock=ns_to_stamp(ns)))
            return node.get_clock().now().nanoseconds == ns

        assert wait_until(there, 20.0), f"the node's clock never reached {seconds} s"

    try:
        set_clock(100.0)
        for i in range(3):
            msg = create_cloud(scene.clouds[f"camera_{i}_depth_optical_frame"], frame_id="f")
            msg.header.stamp = ns_to_stamp(100 * 10**9 - 10**7)
            node._on_cloud(i, msg)
        received = [s.received for s in node.sync.input_stats(100 * 10**9)]
        assert received == [1, 1, 1]
        set_clock(100.5)  # forward: nothing changes
        assert [s.received for s in node.sync.input_stats(100 * 10**9)] == [1, 1, 1]
        set_clock(97.0)  # back by 3.5 s
        stats = node.sync.input_stats(97 * 10**9)
        assert [(s.received, s.age_s) for s in stats] == [(0, None)] * 3
        assert node.sync.latest(97 * 10**9).items == {}
    finally:
        executor.shutdown(timeout_sec=5)
        source.destroy_node()
        node.destroy_node()
