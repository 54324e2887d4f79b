"""Publishes a deterministic large PointCloud2 from its own process (used by test_dds_transport).

Usage: cloud_publisher.py TOPIC N_POINTS SEED SECONDS
"""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from msg_adapters.point_cloud2 import create_cloud


def make_cloud(n: int, seed: int) -> PointCloud2:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)).astype(np.float32)
    score = rng.random(n).astype(np.float32)
    return create_cloud(pts, fields={"affordance": score, "mask": score > 0.5}, frame_id="cam")


def main() -> None:
    topic, n, seed, seconds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    rclpy.init()
    node = rclpy.create_node("cloud_publisher")
    pub = node.create_publisher(
        PointCloud2, topic, QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
    )
    msg = make_cloud(n, seed)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and rclpy.ok():
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        time.sleep(0.2)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
