"""bag_play: replay a rosbag2 bag into the nodes, at the recorded rate or scaled.

``ros2 run voxafford_ros bag_play --ros-args -p bag:=scene1 -p rate:=2.0 -p loop:=true``

Messages are republished as the raw CDR bytes that were recorded, so a replay drives
affordance_node exactly as live cameras do. PointCloud2 topics use sensor-data QoS like a camera
driver; other topics are reliable. ``/clock`` carries the bag's time for nodes started with
``use_sim_time:=true``; ``restamp:=true`` instead rewrites each header stamp to the current time.
"""

from __future__ import annotations

import threading
import time

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock

from msg_adapters.time import ns_to_stamp
from voxafford_ros.bag_io import BagPlayConfig, BagReader, message_class, replay_delay_s
from voxafford_ros.parameters import declare_config
from voxafford_ros.runner import run_node


class BagPlayer(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("bag_play", **kwargs)
        self.config = declare_config(self, BagPlayConfig)
        self.reader = BagReader(self.config.bag)
        topics = self.config.topics or tuple(sorted(self.reader.topics))
        missing = sorted(set(topics) - set(self.reader.topics))
        if missing:
            raise ValueError(f"bag has no topics {missing}; it has {sorted(self.reader.topics)}")
        self.play_topics = topics
        self._classes = {t: message_class(self.reader.topics[t]) for t in topics}
        self._topic_pubs = {
            t: self.create_publisher(cls, t, self._qos(self.reader.topics[t]))
            for t, cls in self._classes.items()
        }
        self._clock_pub = (
            self.create_publisher(Clock, "/clock", 10) if self.config.publish_clock else None
        )
        self.published = 0
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, daemon=True)
        self._thread.start()

    @staticmethod
    def _qos(type_name: str) -> QoSProfile:
        if type_name == "sensor_msgs/msg/PointCloud2":
            return qos_profile_sensor_data
        return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

    def _wait_for_subscribers(self) -> None:
        deadline = time.monotonic() + self.config.wait_for_subscribers_s
        while time.monotonic() < deadline and not self._stop.is_set():
            if all(p.get_subscription_count() > 0 for p in self._topic_pubs.values()):
                return
            time.sleep(0.05)
        lonely = [t for t, p in self._topic_pubs.items() if p.get_subscription_count() == 0]
        if lonely:
            self.get_logger().warning(f"starting without subscribers on {lonely}")

    def _play(self) -> None:
        try:
            self._wait_for_subscribers()
            self.get_logger().info(
                f"playing {self.reader.path} ({self.reader.message_count} messages, "
                f"rate {self.config.rate}, loop {self.config.loop})"
            )
            while not self._stop.is_set():
                self._play_once()
                if not self.config.loop:
                    break
        except Exception as exc:  # a corrupt bag ends the replay with a message, not a traceback
            self.get_logger().error(f"replay stopped: {exc}")
        finally:
            self.finished.set()

    def _play_once(self) -> None:
        first_ns: int | None = None
        started = time.monotonic()
        for message in self.reader.messages(self.play_topics, self.config.start_offset_s):
            if first_ns is None:
                first_ns, started = message.timestamp_ns, time.monotonic()
            delay = replay_delay_s(
                first_ns, message.timestamp_ns, started, time.monotonic(), self.config.rate
            )
            if self._stop.wait(delay):
                return
            if self._clock_pub is not None:
                self._clock_pub.publish(Clock(clock=ns_to_stamp(message.timestamp_ns)))
            publisher = self._topic_pubs[message.topic]
            if self.config.restamp:
                msg = deserialize_message(message.data, self._classes[message.topic])
                if hasattr(msg, "header"):
                    msg.header.stamp = self.get_clock().now().to_msg()
                publisher.publish(msg)
            else:
                publisher.publish(message.data)
            self.published += 1

    def done(self) -> bool:
        return self.finished.is_set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.reader.close()
        self.get_logger().info(f"done: {self.published} messages published")


def main(args: list[str] | None = None) -> None:
    run_node(BagPlayer, "bag_play", args=args)


if __name__ == "__main__":
    main()
