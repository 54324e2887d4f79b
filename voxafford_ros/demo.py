"""`make demo`: the main job of the README, running the best of what exists so far.

The closed-loop pick in simulation (sim_node -> affordance_node -> grasp_node) is built in
issues 5 and 6. Until they land, the demo starts the `cloud_inspector` executable the way
`ros2 run` would, streams a synthetic three-camera tabletop cloud to it over DDS on loopback,
and prints what the node reports, so a new user sees the ROS 2 install work end to end.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from msg_adapters.point_cloud2 import create_cloud


def synthetic_camera_cloud(
    rng: np.random.Generator, height: int = 576, width: int = 640
) -> np.ndarray:
    """An organized (H, W, 3) cloud of a flat surface 0.8 m ahead, 2 mm noise, 5 % dropouts."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    fx = fy = 504.0
    z = np.full((height, width), 0.8, dtype=np.float32) + rng.normal(0, 0.002, (height, width))
    hole = rng.random((height, width)) < 0.05
    z[hole] = np.nan
    return np.stack([(u - width / 2) / fx * z, (v - height / 2) / fy * z, z], axis=-1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="how long to stream")
    args = parser.parse_args(argv)

    print("VoxAfford-ROS demo")
    print(
        "  The closed-loop simulated pick is not built yet (issues 5 and 6); running what exists:"
    )
    print("  cloud_inspector started as `ros2 run voxafford_ros cloud_inspector` would start it,")
    print("  fed a synthetic 640x576 depth-camera cloud over DDS (loopback only).\n")
    exe = Path(get_package_prefix("voxafford_ros")) / "lib" / "voxafford_ros" / "cloud_inspector"
    proc = subprocess.Popen(
        [str(exe), "--ros-args", "-p", "topic:=/camera_0/points", "-p", "report_period_s:=0.5"],
        start_new_session=True,
    )
    rclpy.init()
    node = rclpy.create_node("voxafford_demo")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    summaries: list[dict] = []
    node.create_subscription(
        String, "/cloud_inspector/summary", lambda m: summaries.append(json.loads(m.data)), 10
    )
    pub = node.create_publisher(PointCloud2, "/camera_0/points", qos_profile_sensor_data)
    rng = np.random.default_rng(0)
    cloud = create_cloud(synthetic_camera_cloud(rng), frame_id="camera_0_optical_frame")
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < args.seconds or not summaries:
            if time.monotonic() - t0 > args.seconds + 20:
                print("error: cloud_inspector never reported; is DDS working on loopback?")
                return 1
            cloud.header.stamp = node.get_clock().now().to_msg()
            pub.publish(cloud)
            executor.spin_once(timeout_sec=0.1)
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=20)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    last = summaries[-1]
    print(
        f"  cloud_inspector saw {last['points']} points on {last['topic']} "
        f"({last['width']}x{last['height']}, organized={last['organized']}), "
        f"{100 * last['finite_fraction']:.1f}% finite, at {last.get('rate_hz', '?')} Hz"
    )
    print(f"  bounding box min {last['min']} max {last['max']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
