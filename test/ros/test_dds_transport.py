"""A 300k-point cloud crosses DDS between two processes intact."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from msg_adapters.point_cloud2 import cloud_to_xyz, read_field

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from cloud_publisher import make_cloud  # noqa: E402


def test_300k_point_cloud_arrives_intact(ros_context, spin_until) -> None:
    import rclpy

    n, seed = 300_000, 7
    node = rclpy.create_node("cloud_receiver", context=ros_context)
    received: list[PointCloud2] = []
    node.create_subscription(
        PointCloud2,
        "/test/big_cloud",
        received.append,
        QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE),
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    proc = subprocess.Popen(
        [
            sys.executable,
            str(HERE / "cloud_publisher.py"),
            "/test/big_cloud",
            str(n),
            str(seed),
            "30",
        ]
    )
    try:
        assert spin_until(executor, lambda: len(received) >= 2, timeout_s=40.0), (
            "no cloud arrived from the publisher process"
        )
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        executor.shutdown()
        node.destroy_node()
    expected = make_cloud(n, seed)
    msg = received[-1]
    assert (msg.width, msg.height, msg.point_step) == (n, 1, 17)
    assert msg.header.frame_id == "cam"
    assert bytes(msg.data) == bytes(expected.data)
    np.testing.assert_array_equal(cloud_to_xyz(msg), cloud_to_xyz(expected))
    np.testing.assert_array_equal(read_field(msg, "mask"), read_field(expected, "mask"))
