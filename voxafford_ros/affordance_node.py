"""affordance_node: fuse the camera clouds, find the target object, answer affordance queries.

``ros2 run voxafford_ros affordance_node --ros-args -p perception.calibration_file:=cameras.yaml``,
then ``ros2 service call /affordance_node/detect_affordance
voxafford_interfaces/srv/DetectAffordance "{query: 'grasp the mug by its handle'}"``.

A thin adapter: messages -> :class:`voxafford_core.detector.AffordanceDetector` -> messages.
Clouds arrive in their own callback group and keep flowing while a query is answered in another
(multi-threaded executor). Every request gets an answer: bad input gives ``success=false`` with
the reason, and the node keeps running.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import rclpy
from geometry_msgs.msg import Point
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.point_cloud2 import cloud_to_xyz, create_cloud
from msg_adapters.time import stamp_to_ns
from voxafford_core.config import param
from voxafford_core.detector import AffordanceDetector, Detection, DetectorConfig
from voxafford_core.perception.sync import ApproximateTimeSync
from voxafford_interfaces.msg import StageTiming
from voxafford_interfaces.srv import DetectAffordance
from voxafford_ros.parameters import declare_config
from voxafford_ros.runner import run_node


@dataclass
class AffordanceNodeConfig:
    cloud_topics: tuple[str, ...] = param(
        ("/camera_0/points", "/camera_1/points", "/camera_2/points"),
        description="PointCloud2 topics of the depth cameras (sensor-data QoS)",
    )
    use_tf: bool = param(
        True,
        description="Take camera extrinsics from TF when tf2_ros is installed (the calibration "
        "file is the fallback)",
    )

    def __post_init__(self) -> None:
        if not self.cloud_topics or any(not t for t in self.cloud_topics):
            raise ValueError("AffordanceNodeConfig.cloud_topics must list at least one topic")
        if len(set(self.cloud_topics)) != len(self.cloud_topics):
            raise ValueError(f"cloud_topics has duplicates: {list(self.cloud_topics)}")


class AffordanceNode(Node):
    def __init__(self, *, predictor=None, calibration=None, **kwargs) -> None:
        super().__init__("affordance_node", **kwargs)
        self.node_config = declare_config(self, AffordanceNodeConfig)
        self.detector_config = declare_config(self, DetectorConfig, on_change=self._reconfigure)
        self.detector = AffordanceDetector(self.detector_config, predictor, calibration)
        self._lock = threading.Lock()  # one request at a time on the model
        topics = self.node_config.cloud_topics
        perception = self.detector_config.perception
        self.sync = ApproximateTimeSync(
            len(topics),
            perception.sync_slop_s,
            perception.sync_queue_size,
            max_age_s=perception.max_cloud_age_s,
            names=list(topics),
        )
        self._tf = self._make_tf_buffer() if self.node_config.use_tf else None

        sensors = MutuallyExclusiveCallbackGroup()
        requests = MutuallyExclusiveCallbackGroup()
        self._synchronizer = self._make_message_filters(topics, sensors)
        if self._synchronizer is None:  # message_filters is not installed: the project's own
            for i, topic in enumerate(topics):
                self.create_subscription(
                    PointCloud2,
                    topic,
                    lambda msg, i=i: self._on_cloud(i, msg),
                    qos_profile_sensor_data,
                    callback_group=sensors,
                )
        self.create_service(
            DetectAffordance, "~/detect_affordance", self._on_detect, callback_group=requests
        )
        self.create_subscription(String, "~/query", self._on_query, 10, callback_group=requests)
        self._fused_pub = self.create_publisher(PointCloud2, "~/fused_cloud", 1)
        self._object_pub = self.create_publisher(PointCloud2, "~/object_cloud", 1)
        self._affordance_pub = self.create_publisher(PointCloud2, "~/affordance_cloud", 1)
        self._marker_pub = self.create_publisher(MarkerArray, "~/markers", 1)
        self.get_logger().info(
            f"ready: {len(topics)} cameras {list(topics)}, base frame {perception.base_frame}"
        )

    # --- inputs --------------------------------------------------------------------------------

    def _make_tf_buffer(self):
        try:
            from tf2_ros import Buffer, TransformListener
        except ImportError:
            return None
        buffer = Buffer()
        self._tf_listener = TransformListener(buffer, self)
        return buffer

    def _make_message_filters(self, topics, group):
        """message_filters' ApproximateTimeSynchronizer where it is installed (a ROS install),
        else None. Each camera's newest cloud still goes to ``self.sync`` for the stale checks."""
        try:
            import message_filters
        except ImportError:
            return None
        subscribers = []
        for i, topic in enumerate(topics):
            sub = message_filters.Subscriber(
                self, PointCloud2, topic, qos_profile=qos_profile_sensor_data, callback_group=group
            )
            sub.registerCallback(lambda msg, i=i: self._on_cloud(i, msg, match=False))
            subscribers.append(sub)
        perception = self.detector_config.perception
        synchronizer = message_filters.ApproximateTimeSynchronizer(
            subscribers, perception.sync_queue_size, perception.sync_slop_s
        )
        synchronizer.registerCallback(self._on_synchronised)
        return synchronizer

    def _on_synchronised(self, *msgs: PointCloud2) -> None:
        self.sync.record_set([stamp_to_ns(m.header.stamp) for m in msgs], msgs)

    def _on_cloud(self, i: int, msg: PointCloud2, match: bool = True) -> None:
        try:
            cloud_to_xyz(msg)  # validates the layout; the view is made again at request time
        except ValueError as exc:
            self.get_logger().warning(
                f"dropping a malformed cloud on {self.node_config.cloud_topics[i]}: {exc}",
                throttle_duration_sec=5.0,
            )
            return
        self.sync.add(i, stamp_to_ns(msg.header.stamp), msg, match=match)

    def _transforms(self, frames: list[str]) -> dict[str, np.ndarray] | None:
        if self._tf is None:
            return None
        from msg_adapters.geometry import transform_to_matrix

        base = self.detector_config.perception.base_frame
        out = {}
        for frame in frames:
            try:
                tf = self._tf.lookup_transform(base, frame, rclpy.time.Time())
            except Exception:  # not in TF: the calibration file decides
                continue
            out[frame] = transform_to_matrix(tf.transform)
        return out or None

    def _reconfigure(self, config: DetectorConfig) -> None:
        with self._lock:
            model_changed = (config.checkpoint, config.preset, config.device, config.dtype) != (
                self.detector_config.checkpoint,
                self.detector_config.preset,
                self.detector_config.device,
                self.detector_config.dtype,
            )
            predictor = None if model_changed else self.detector.predictor
            if predictor is not None:
                predictor.samplings = config.samplings  # read at the next set_scene
            self.detector = AffordanceDetector(
                config, predictor, self.detector.pipeline.calibration
            )
            self.detector_config = config
        self.get_logger().info("parameters changed" + (": model reloaded" if model_changed else ""))

    # --- requests ------------------------------------------------------------------------------

    def detect(self, query: str, object_name: str = "", threshold: float = 0.0) -> Detection:
        """Answer one request on the newest clouds (also publishes the result topics)."""
        now_ns = self.get_clock().now().nanoseconds
        latest = self.sync.latest(now_ns)
        topics = self.node_config.cloud_topics
        warnings = []
        if latest.stale:
            warnings.append(self.sync.stale_message(now_ns))
        if not latest.items:
            waiting = ", ".join(topics)
            return Detection(
                False,
                f"no fresh cloud from any camera ({waiting}); are the cameras running?",
                query=query,
                warnings=warnings,
            )
        clouds, stamps = {}, {}
        for i, msg in latest.items.items():
            frame = msg.header.frame_id
            clouds[frame] = cloud_to_xyz(msg)
            stamps[frame] = latest.stamps_ns[i]
        with self._lock:
            detection = self.detector.detect(
                clouds,
                query,
                object_name=object_name,
                threshold=threshold,
                stamps_ns=stamps,
                now_ns=now_ns,
                transforms=self._transforms(list(clouds)),
            )
        detection.warnings = warnings + detection.warnings
        for warning in detection.warnings:
            self.get_logger().warning(warning, throttle_duration_sec=5.0)
        self._publish(detection)
        return detection

    def _on_detect(self, request, response):
        try:
            detection = self.detect(request.query, request.object_name, float(request.threshold))
        except Exception as exc:  # an answer, whatever happened: the node must not die
            self.get_logger().error(f"detect_affordance failed: {exc!r}")
            detection = Detection(False, f"internal error: {exc}", query=request.query)
        response.success = detection.success
        response.message = detection.message
        if detection.warnings:
            response.message += " (warnings: " + "; ".join(detection.warnings) + ")"
        response.threshold = float(detection.threshold)
        response.num_masked = detection.num_masked
        c = detection.masked_centroid
        response.masked_centroid = Point(x=float(c[0]), y=float(c[1]), z=float(c[2]))
        response.timings = [StageTiming(stage=k, ms=float(v)) for k, v in detection.timings.items()]
        if detection.success:
            response.cloud = self._affordance_cloud(detection)
        self._log_outcome(request.query, detection)
        return response

    def _on_query(self, msg: String) -> None:
        try:
            detection = self.detect(msg.data)
        except Exception as exc:
            self.get_logger().error(f"query failed: {exc!r}")
            return
        self._log_outcome(msg.data, detection)

    def _log_outcome(self, query: str, detection: Detection) -> None:
        # rclpy ties a severity to each call site, so success and failure log from two lines.
        if detection.success:
            self.get_logger().info(f"'{query}': {detection.message}")
        else:
            self.get_logger().warning(f"'{query}': {detection.message}")

    # --- outputs -------------------------------------------------------------------------------

    def _header_kwargs(self) -> dict:
        return {
            "frame_id": self.detector_config.perception.base_frame,
            "stamp": self.get_clock().now().to_msg(),
        }

    def _affordance_cloud(self, detection: Detection) -> PointCloud2:
        return create_cloud(
            detection.points,
            fields={"affordance": detection.scores, "mask": detection.mask.astype(np.uint8)},
            **self._header_kwargs(),
        )

    def _publish(self, detection: Detection) -> None:
        result = detection.perception
        if result is not None and len(result.fused):
            self._fused_pub.publish(create_cloud(result.fused, **self._header_kwargs()))
        if not detection.success:
            return
        self._object_pub.publish(create_cloud(detection.points, **self._header_kwargs()))
        self._affordance_pub.publish(self._affordance_cloud(detection))
        self._marker_pub.publish(self._markers(detection))

    def _markers(self, detection: Detection) -> MarkerArray:
        header = Header(**self._header_kwargs())
        lo, hi = detection.points.min(axis=0), detection.points.max(axis=0)
        box = Marker(header=header, ns="object", id=0, type=Marker.CUBE, action=Marker.ADD)
        box.pose.position = Point(**dict(zip("xyz", ((lo + hi) / 2).astype(float))))
        box.pose.orientation.w = 1.0
        box.scale.x, box.scale.y, box.scale.z = (float(v) for v in np.maximum(hi - lo, 1e-3))
        box.color.r, box.color.g, box.color.b, box.color.a = 0.2, 0.6, 1.0, 0.25
        points = Marker(header=header, ns="affordance", id=1, type=Marker.POINTS, action=Marker.ADD)
        points.scale.x = points.scale.y = 0.004
        points.pose.orientation.w = 1.0
        masked = detection.points[detection.mask]
        points.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in masked]
        points.color.r, points.color.a = 1.0, 1.0
        label = Marker(header=header, ns="query", id=2, type=Marker.TEXT_VIEW_FACING)
        label.pose.position = Point(
            x=float(box.pose.position.x), y=float(box.pose.position.y), z=float(hi[2]) + 0.05
        )
        label.pose.orientation.w = 1.0
        label.scale.z = 0.03
        label.color.r = label.color.g = label.color.b = label.color.a = 1.0
        label.text = f"{detection.query} ({detection.num_masked} pts)"
        return MarkerArray(markers=[box, points, label])


def main(args: list[str] | None = None) -> None:
    run_node(AffordanceNode, "affordance_node", threads=3, args=args)


if __name__ == "__main__":
    main()
