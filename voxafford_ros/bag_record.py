"""bag_record: record camera clouds, camera_info and joint_states into a rosbag2 bag.

``ros2 run voxafford_ros bag_record --ros-args -p output:=scene1 -p storage:=mcap``

Each topic is subscribed as soon as a publisher appears (its type is taken from the graph), with
the reliability and durability its publishers offer, and its raw CDR bytes are written as they
arrive, stamped with the receive time, as ``ros2 bag record`` does. Stop with Ctrl-C, or set
``max_duration_s``.
"""

from __future__ import annotations

import datetime
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from voxafford_ros.bag_io import BagRecordConfig, BagWriter, message_class
from voxafford_ros.parameters import declare_config
from voxafford_ros.runner import run_node


class BagRecorder(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("bag_record", **kwargs)
        self.config = declare_config(self, BagRecordConfig)
        output = self.config.output or datetime.datetime.now().strftime("voxafford_%Y%m%d_%H%M%S")
        self.writer = BagWriter(output, self.config.storage)
        self._pending = set(self.config.topics)
        self._started = time.monotonic()
        self.finished = False
        self.create_timer(0.2, self._discover)
        self.get_logger().info(
            f"recording {len(self._pending)} topics to {output} ({self.config.storage})"
        )

    def _qos_for(self, topic: str) -> QoSProfile:
        infos = self.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos
        )
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
        )
        return QoSProfile(
            depth=50,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )

    def _discover(self) -> None:
        if (
            self.config.max_duration_s
            and time.monotonic() - self._started > self.config.max_duration_s
        ):
            self.finished = True
            return
        if not self._pending:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in sorted(self._pending):
            if topic not in types or not self.get_publishers_info_by_topic(topic):
                continue
            type_name = types[topic][0]
            try:
                cls = message_class(type_name)
            except ValueError as exc:
                self.get_logger().error(f"cannot record {topic}: {exc}")
                self._pending.discard(topic)
                continue
            self.writer.add_topic(topic, type_name)
            self.create_subscription(
                cls,
                topic,
                lambda data, t=topic: self._write(t, data),
                self._qos_for(topic),
                raw=True,
            )
            self._pending.discard(topic)
            self.get_logger().info(f"recording {topic} [{type_name}]")

    def _write(self, topic: str, data: bytes) -> None:
        self.writer.write(topic, self.get_clock().now().nanoseconds, data)

    def done(self) -> bool:
        return self.finished

    def close(self) -> None:
        self.writer.close()
        counts = ", ".join(f"{t}: {n}" for t, n in sorted(self.writer.counts.items()))
        self.get_logger().info(f"wrote {self.writer.path} ({counts or 'no messages'})")


def main(args: list[str] | None = None) -> None:
    run_node(BagRecorder, "bag_record", args=args)


if __name__ == "__main__":
    main()
