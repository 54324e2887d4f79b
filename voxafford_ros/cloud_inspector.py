"""cloud_inspector: check that a camera's PointCloud2 topic is usable before running the pipeline.

Subscribes to ``topic`` with sensor-data QoS and publishes, once per ``report_period_s``, a JSON
summary on ``~/summary`` (std_msgs/String): frame, size, organized or not, fields, finite
fraction, bounding box and receive rate. A malformed cloud is reported (``"error"``) and logged,
never fatal. ``ros2 run voxafford_ros cloud_inspector --ros-args -p topic:=/camera_1/points``
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from msg_adapters.point_cloud2 import cloud_to_xyz, field_names
from voxafford_core.config import check_positive, param
from voxafford_ros.parameters import declare_config
from voxafford_ros.runner import run_node


@dataclass
class CloudInspectorConfig:
    topic: str = param("/camera_0/points", description="PointCloud2 topic to inspect")
    report_period_s: float = param(1.0, description="Seconds between published summaries")

    def __post_init__(self) -> None:
        if not self.topic:
            raise ValueError("CloudInspectorConfig.topic must not be empty")
        check_positive("CloudInspectorConfig", "report_period_s", self.report_period_s)


def summarize(msg: PointCloud2) -> dict:
    """A JSON-ready summary of one cloud; ``{"error": ...}`` when it is malformed."""
    summary: dict = {
        "frame_id": msg.header.frame_id,
        "width": int(msg.width),
        "height": int(msg.height),
        "organized": msg.height > 1,
        "fields": field_names(msg),
    }
    try:
        xyz = cloud_to_xyz(msg)
    except ValueError as exc:
        summary["error"] = str(exc)
        return summary
    finite = np.isfinite(xyz).all(axis=1)
    summary["points"] = int(xyz.shape[0])
    summary["finite_fraction"] = float(finite.mean()) if xyz.shape[0] else 0.0
    if finite.any():
        good = xyz[finite]
        summary["min"] = good.min(axis=0).astype(np.float64).round(4).tolist()
        summary["max"] = good.max(axis=0).astype(np.float64).round(4).tolist()
    return summary


class CloudInspector(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("cloud_inspector", **kwargs)
        self.config = declare_config(self, CloudInspectorConfig)
        self._last: dict | None = None
        self._stamps: list[float] = []
        self._summary_pub = self.create_publisher(String, "~/summary", 10)
        self.create_subscription(
            PointCloud2, self.config.topic, self._on_cloud, qos_profile_sensor_data
        )
        self.create_timer(self.config.report_period_s, self._report)
        self.get_logger().info(f"inspecting {self.config.topic}")

    def _on_cloud(self, msg: PointCloud2) -> None:
        self._last = summarize(msg)
        if "error" in self._last:
            self.get_logger().warning(f"{self.config.topic}: {self._last['error']}")
        now = time.monotonic()
        self._stamps = [t for t in self._stamps if now - t < 5.0] + [now]

    def _report(self) -> None:
        if self._last is None:
            self.get_logger().warning(f"no cloud received on {self.config.topic} yet")
            return
        report = dict(self._last, topic=self.config.topic)
        if len(self._stamps) > 1:
            report["rate_hz"] = round(
                (len(self._stamps) - 1) / (self._stamps[-1] - self._stamps[0]), 2
            )
        self._summary_pub.publish(String(data=json.dumps(report)))


def main(args: list[str] | None = None) -> None:
    run_node(CloudInspector, "cloud_inspector", args=args)


if __name__ == "__main__":
    main()
