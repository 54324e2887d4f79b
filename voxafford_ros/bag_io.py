"""rosbag2 reading and writing with `rosbags`, and the timing of a replay. No rclpy here.

Bags hold raw CDR bytes exactly as they crossed DDS, so recording never deserializes and a
replay republishes the same bytes (the type hash matches the live topic's). Both storage
formats of rosbag2 are supported: ``mcap`` (the Jazzy default) and ``sqlite3``.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.writer import StoragePlugin
from rosbags.typesys import Stores, get_typestore

from voxafford_core.config import check_choice, check_positive, param

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
DEFAULT_TOPICS = (
    "/camera_0/points",
    "/camera_1/points",
    "/camera_2/points",
    "/camera_0/camera_info",
    "/camera_1/camera_info",
    "/camera_2/camera_info",
    "/joint_states",
)


@dataclass
class BagRecordConfig:
    output: str = param(
        "", description="Bag directory to create; empty: voxafford_<date>_<time> in the cwd"
    )
    storage: str = param("mcap", description="rosbag2 storage format: mcap or sqlite3")
    topics: tuple[str, ...] = param(DEFAULT_TOPICS, description="Topics to record")
    max_duration_s: float = param(
        0.0, description="Stop after this many seconds; 0: run until stopped"
    )

    def __post_init__(self) -> None:
        check_choice("BagRecordConfig", "storage", self.storage, STORAGES)
        if not self.topics:
            raise ValueError("BagRecordConfig.topics must name at least one topic")
        if self.max_duration_s < 0:
            raise ValueError(
                f"BagRecordConfig.max_duration_s must be >= 0, got {self.max_duration_s}"
            )


@dataclass
class BagPlayConfig:
    bag: str = param("", description="Bag directory to play (required)")
    rate: float = param(1.0, description="Playback speed factor: 2.0 plays twice as fast")
    loop: bool = param(False, description="Start again from the beginning at the end")
    start_offset_s: float = param(0.0, description="Skip this many seconds from the bag's start")
    topics: tuple[str, ...] = param((), description="Topics to play; empty: every topic in the bag")
    publish_clock: bool = param(
        True, description="Publish the bag's time on /clock (for use_sim_time)"
    )
    restamp: bool = param(
        False, description="Rewrite header.stamp to the current time (needs deserialization)"
    )
    wait_for_subscribers_s: float = param(
        5.0, description="Wait up to this long for a subscriber on every topic before starting"
    )

    def __post_init__(self) -> None:
        if not self.bag:
            raise ValueError("BagPlayConfig.bag is required: the bag directory to play")
        check_positive("BagPlayConfig", "rate", self.rate)
        if self.start_offset_s < 0:
            raise ValueError(
                f"BagPlayConfig.start_offset_s must be >= 0, got {self.start_offset_s}"
            )
        if self.wait_for_subscribers_s < 0:
            raise ValueError("BagPlayConfig.wait_for_subscribers_s must be >= 0")


def message_class(type_name: str) -> type:
    """``"sensor_msgs/msg/PointCloud2"`` -> the generated Python message class."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv", "action"):
        raise ValueError(f"{type_name!r} is not a ROS type name like 'sensor_msgs/msg/PointCloud2'")
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {type_name!r} is not installed: {exc}") from exc


class BagWriter:
    """Appends raw CDR messages to a new rosbag2 bag."""

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        check_choice("BagWriter", "storage", storage, STORAGES)
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(
                f"{self.path} exists; rosbag2 bags are written to a new directory"
            )
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, type_name: str) -> None:
        if topic in self._connections:
            return
        self._connections[topic] = self._writer.add_connection(
            topic, type_name, typestore=self._typestore
        )
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        self._writer.write(self._connections[topic], timestamp_ns, data)
        self.counts[topic] += 1

    def close(self) -> None:
        self._writer.close()


@dataclass(frozen=True)
class BagMessage:
    topic: str
    type_name: str
    timestamp_ns: int  # receive time when it was recorded
    data: bytes  # CDR


class BagReader:
    """Reads a rosbag2 bag (mcap or sqlite3) as raw CDR messages in time order."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not (self.path / "metadata.yaml").is_file():
            raise FileNotFoundError(f"{self.path} is not a rosbag2 bag (no metadata.yaml)")
        self._reader = Reader(self.path)
        self._reader.open()
        self.topics = {c.topic: c.msgtype for c in self._reader.connections}
        self.start_ns = self._reader.start_time
        self.end_ns = self._reader.end_time
        self.message_count = self._reader.message_count

    def messages(
        self, topics: Sequence[str] = (), start_offset_s: float = 0.0
    ) -> Iterator[BagMessage]:
        unknown = sorted(set(topics) - set(self.topics))
        if unknown:
            raise ValueError(f"bag has no topics {unknown}; it has {sorted(self.topics)}")
        connections = [c for c in self._reader.connections if not topics or c.topic in topics]
        start = self.start_ns + int(start_offset_s * 1e9)
        for connection, timestamp, raw in self._reader.messages(connections, start=start):
            yield BagMessage(connection.topic, connection.msgtype, timestamp, raw)

    def close(self) -> None:
        self._reader.close()


def replay_delay_s(
    first_bag_ns: int, bag_ns: int, started_wall_s: float, now_wall_s: float, rate: float
) -> float:
    """Seconds to wait before publishing a message stamped ``bag_ns``, for a replay at ``rate``
    that published the message stamped ``first_bag_ns`` at wall time ``started_wall_s``."""
    due = started_wall_s + (bag_ns - first_bag_ns) * 1e-9 / rate
    return max(0.0, due - now_wall_s)
