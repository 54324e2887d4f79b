"""bag_record / bag_play: real rosbag2 files (mcap and sqlite3) through real nodes over DDS."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState, PointCloud2

from msg_adapters.point_cloud2 import cloud_to_xyz, create_cloud
from voxafford_ros.bag_io import BagPlayConfig, BagReader, BagWriter, replay_delay_s
from voxafford_ros.bag_play import BagPlayer
from voxafford_ros.bag_record import BagRecorder


def _cloud(i: int) -> PointCloud2:
    pts = np.full((1000, 3), float(i), dtype=np.float32)
    return create_cloud(pts, frame_id=f"camera_{i % 3}_optical_frame")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_record_then_play(ros_context, spin_until, tmp_path, storage: str) -> None:
    import rclpy

    bag = tmp_path / f"bag_{storage}"
    source = rclpy.create_node("camera_stub", context=ros_context)
    cloud_pub = source.create_publisher(PointCloud2, "/camera_0/points", qos_profile_sensor_data)
    joint_pub = source.create_publisher(JointState, "/joint_states", 10)
    recorder = BagRecorder(
        context=ros_context,
        parameter_overrides=[
            Parameter("output", value=str(bag)),
            Parameter("storage", value=storage),
            Parameter("topics", value=["/camera_0/points", "/joint_states"]),
        ],
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(source)
    executor.add_node(recorder)
    sent = {"i": 0}

    def publish_some() -> bool:
        cloud_pub.publish(_cloud(sent["i"]))
        joint_pub.publish(JointState(name=["j1"], position=[float(sent["i"])]))
        sent["i"] += 1
        counts = recorder.writer.counts
        return counts.get("/camera_0/points", 0) >= 5 and counts.get("/joint_states", 0) >= 5

    assert spin_until(executor, publish_some, timeout_s=20.0)
    recorder.close()
    executor.remove_node(recorder)
    recorder.destroy_node()

    reader = BagReader(bag)
    assert reader.topics == {
        "/camera_0/points": "sensor_msgs/msg/PointCloud2",
        "/joint_states": "sensor_msgs/msg/JointState",
    }
    recorded = list(reader.messages(["/camera_0/points"]))
    assert len(recorded) >= 5
    first = deserialize_message(recorded[0].data, PointCloud2)
    value = float(cloud_to_xyz(first)[0, 0])
    np.testing.assert_array_equal(cloud_to_xyz(first), cloud_to_xyz(_cloud(int(value))))
    total = reader.message_count
    reader.close()

    received: list[PointCloud2] = []
    joints: list[JointState] = []
    sink = rclpy.create_node("sink", context=ros_context)
    sink.create_subscription(
        PointCloud2, "/camera_0/points", received.append, qos_profile_sensor_data
    )
    sink.create_subscription(JointState, "/joint_states", joints.append, 10)
    executor.add_node(sink)
    executor.remove_node(source)
    player = BagPlayer(
        context=ros_context,
        parameter_overrides=[Parameter("bag", value=str(bag)), Parameter("rate", value=4.0)],
    )
    executor.add_node(player)
    assert spin_until(executor, player.finished.is_set, timeout_s=30.0)
    spin_until(executor, lambda: False, timeout_s=0.3)  # drain what is in flight
    player.close()
    assert player.published == total
    assert len(received) >= 0.8 * len(recorded) and len(joints) >= 4
    np.testing.assert_array_equal(cloud_to_xyz(received[0]), cloud_to_xyz(first))
    assert received[0].header.frame_id == first.header.frame_id
    for node in (player, sink, source):
        node.destroy_node()
    executor.shutdown()


def _write_bag(path, n: int, period_ns: int = 100_000_000) -> None:
    from rclpy.serialization import serialize_message

    writer = BagWriter(path, "mcap")
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i in range(n):
        msg = JointState(name=["j1"], position=[float(i)])
        writer.write("/joint_states", 1_000_000_000 + i * period_ns, serialize_message(msg))
    writer.close()


def test_loop_and_offset(ros_context, spin_until, tmp_path) -> None:
    import rclpy

    bag = tmp_path / "joints"
    _write_bag(bag, 10)
    got: list[float] = []
    sink = rclpy.create_node("sink2", context=ros_context)
    sink.create_subscription(JointState, "/joint_states", lambda m: got.append(m.position[0]), 50)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sink)
    player = BagPlayer(
        context=ros_context,
        parameter_overrides=[
            Parameter("bag", value=str(bag)),
            Parameter("rate", value=10.0),
            Parameter("loop", value=True),
            Parameter("start_offset_s", value=0.45),
            Parameter("publish_clock", value=False),
        ],
    )
    executor.add_node(player)
    assert spin_until(executor, lambda: len(got) >= 12, timeout_s=20.0)
    player.close()
    # The offset skips messages 0-4; the loop starts again at message 5.
    assert min(got) == 5.0
    assert got[:5] == [5.0, 6.0, 7.0, 8.0, 9.0] and got[5:10] == [5.0, 6.0, 7.0, 8.0, 9.0]
    for node in (player, sink):
        node.destroy_node()
    executor.shutdown()


def test_replay_delay_scales_with_rate() -> None:
    assert replay_delay_s(0, 2_000_000_000, 10.0, 10.0, 1.0) == pytest.approx(2.0)
    assert replay_delay_s(0, 2_000_000_000, 10.0, 10.0, 2.0) == pytest.approx(1.0)
    assert replay_delay_s(0, 2_000_000_000, 10.0, 13.0, 1.0) == 0.0  # late: publish now


def test_bad_bag_inputs(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="not a rosbag2 bag"):
        BagReader(tmp_path)
    with pytest.raises(ValueError, match="bag is required"):
        BagPlayConfig()
    with pytest.raises(ValueError, match="rate must be > 0"):
        BagPlayConfig(bag="x", rate=0.0)
    _write_bag(tmp_path / "b", 2)
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "b")
    reader = BagReader(tmp_path / "b")
    with pytest.raises(ValueError, match="has no topics"):
        list(reader.messages(["/nope"]))
