"""affordance_node: fuse the camera clouds, find the target object, answer affordance queries.

``ros2 run voxafford_ros affordance_node --ros-args -p perception.calibration_file:=cameras.yaml``,
then ``ros2 service call /affordance_node/detect_affordance
voxafford_interfaces/srv/DetectAffordance "{query: 'grasp the mug by its handle'}"``.

A thin adapter: messages -> :class:`voxafford_core.detector.AffordanceDetector` -> messages.
Clouds arrive in their own callback group and keep flowing while a query is answered in another
(multi-threaded executor). Every request gets an answer: bad input gives ``success=false`` with
the reason, and the node keeps running.

Parameters: ``cloud_topics`` and ``use_tf`` are read-only (they shape the subscriptions); every
other one takes effect live. A change that cannot be applied (a checkpoint that does not load, a
device this torch lacks, a calibration file that does not load or is in another base frame) is
refused with the reason, and the node keeps its old model, calibration and settings. When the
clock jumps back (a looped bag with ``use_sim_time``), the camera synchroniser starts afresh.
``/diagnostics`` (diagnostic_msgs/DiagnosticArray, 1 Hz) reports each camera's rate and age, the
model, and the last request's stage timings.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import ClockChange, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.point_cloud2 import cloud_to_xyz, colour_field, create_cloud, read_packed_rgb
from msg_adapters.time import stamp_to_ns
from voxafford_core import DEFAULT_CHECKPOINT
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


#: Seconds between two /diagnostics messages.
DIAGNOSTICS_PERIOD_S = 1.0


class AffordanceNode(Node):
    def __init__(self, *, predictor=None, calibration=None, **kwargs) -> None:
        super().__init__("affordance_node", **kwargs)
        # The topics and TF shape the subscriptions made below: fixed while the node runs.
        self.node_config = declare_config(self, AffordanceNodeConfig, read_only=True)
        self.detector_config = declare_config(self, DetectorConfig, on_change=self._reconfigure)
        try:
            self.detector = AffordanceDetector(self.detector_config, predictor, calibration)
        except (ValueError, OSError, RuntimeError):
            raise
        except Exception as exc:  # e.g. torch's AssertionError for a device it was built without
            cfg = self.detector_config
            raise RuntimeError(
                f"cannot build the model (checkpoint={cfg.checkpoint!r}, preset={cfg.preset!r}, "
                f"device={cfg.device!r}, dtype={cfg.dtype!r}): {type(exc).__name__}: {exc}"
            ) from exc
        self._model_source = "given by the caller" if predictor is not None else None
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
        self._malformed = [0] * len(topics)
        self._last_request: tuple[str, Detection] | None = None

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
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(
            DIAGNOSTICS_PERIOD_S,
            self._publish_diagnostics,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        # Any jump back, and use_sim_time switching clocks: the stamps held are of another
        # timeline (a looped bag's first pass would otherwise stay "newest" forever).
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1)),
            post_callback=self._on_clock_jump,
        )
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
            self._malformed[i] += 1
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
        """Apply a validated change fully, or raise (the parameter is refused, nothing changes).

        Runs after the current request (the model lock): requests wait while a model loads.
        """
        p = config.perception
        with self._lock:
            detector = self.detector.reconfigured(config)  # raises: the old one stays
            model_changed = detector.predictor is not self.detector.predictor
            self.sync.configure(
                slop_s=p.sync_slop_s, queue_size=p.sync_queue_size, max_age_s=p.max_cloud_age_s
            )
            if self._synchronizer is not None:  # message_filters reads these on every message
                self._synchronizer.queue_size = p.sync_queue_size
                self._synchronizer.slop = Duration(seconds=p.sync_slop_s)
            self.detector, self.detector_config = detector, config
            if model_changed:
                self._model_source = None
        self.get_logger().info("parameters changed" + (": model reloaded" if model_changed else ""))

    def _on_clock_jump(self, jump: TimeJump) -> None:
        changed = jump.clock_change in (
            ClockChange.ROS_TIME_ACTIVATED,
            ClockChange.ROS_TIME_DEACTIVATED,
        )
        if not changed and jump.delta.nanoseconds >= 0:
            return
        try:
            self.sync.reset()
            if self._synchronizer is not None:
                with self._synchronizer.lock:
                    for queue in self._synchronizer.queues:
                        queue.clear()
        except Exception as exc:  # called from the clock's update: it must not raise
            self.get_logger().error(f"resetting the synchroniser failed: {exc!r}")
            return
        what = (
            "switched clocks" if changed else f"jumped back {-jump.delta.nanoseconds * 1e-9:.3f} s"
        )
        self.get_logger().info(f"the clock {what}: waiting for new clouds from every camera")

    # --- requests ------------------------------------------------------------------------------

    def detect(self, query: str, object_name: str = "", threshold: float = 0.0) -> Detection:
        """Answer one request on the newest clouds (also publishes the result topics).

        ``timings`` cover the whole request with no gap: ``clouds`` (choosing and decoding
        the cameras' clouds), the detector's stages, ``publish``, and ``total``, their sum.
        """
        start = time.perf_counter()
        detection = self._detect(query, object_name, threshold)
        tick = time.perf_counter()
        self._publish(detection)
        inner = {k: v for k, v in detection.timings.items() if k != "total"}
        timings = {"clouds": max((tick - start) * 1e3 - sum(inner.values()), 0.0), **inner}
        timings["publish"] = (time.perf_counter() - tick) * 1e3
        timings["total"] = sum(timings.values())
        detection.timings = timings
        return detection

    def _camera_set(self, now_ns: int) -> tuple[dict[int, PointCloud2], list[int]]:
        """The clouds to fuse at ``now_ns`` (camera index -> cloud) and the cameras left out.

        The last synchronised set when it is fresh; else every fresh camera's newest cloud,
        and with them every other camera whose newest cloud lies within ``sync_slop_s`` of one
        of those: a cloud of the same moment is fused even when it is a little older than
        ``max_cloud_age_s``, so a request never fuses fewer cameras than the slop allows.
        """
        latest = self.sync.latest(now_ns)
        items = dict(latest.items)
        if not items or not latest.stale:
            return items, list(latest.stale)
        used = list(latest.stamps_ns.values())
        # Each camera's newest cloud as of the newest cloud used (judged at that moment).
        near = self.sync.latest(max(used))
        left_out = []
        for i in latest.stale:
            stamp = near.stamps_ns.get(i)
            if stamp is not None and min(abs(stamp - s) for s in used) <= self.sync.slop_ns:
                items[i] = near.items[i]
            else:
                left_out.append(i)
        return dict(sorted(items.items())), left_out

    def _detect(self, query: str, object_name: str, threshold: float) -> Detection:
        # A malformed query is answered as such before any camera is waited for or blamed.
        problem = self.detector.check_query(query)
        if problem is not None:
            return Detection(False, problem, query=query if isinstance(query, str) else "")
        now_ns = self.get_clock().now().nanoseconds
        items, left_out = self._camera_set(now_ns)
        wait_s = self.detector_config.perception.camera_wait_s
        if left_out and wait_s > 0:
            # The sensors' callback group runs meanwhile: a camera whose cloud of this moment
            # is still on its way (or that publishes slowly) joins the set.
            deadline = time.monotonic() + wait_s
            while left_out and time.monotonic() < deadline and self.context.ok():
                time.sleep(0.01)
                now_ns = self.get_clock().now().nanoseconds
                items, left_out = self._camera_set(now_ns)
        topics = self.node_config.cloud_topics
        warnings = []
        if left_out:
            ages = {s.name: s.age_s for s in self.sync.input_stats(now_ns)}
            parts = []
            for i in left_out:
                age = ages.get(topics[i])
                if age is None:
                    parts.append(f"{topics[i]} (never received)")
                elif age >= 0:
                    parts.append(f"{topics[i]} ({age:.2f} s old)")
                else:
                    parts.append(f"{topics[i]} (stamped {-age:.2f} s ahead of the clock)")
            waited = f" after waiting {wait_s:.2f} s (camera_wait_s)" if wait_s > 0 else ""
            warnings.append(
                f"stale inputs{waited}, working on the others ({len(items)} of {len(topics)} "
                "cameras): " + ", ".join(parts)
            )
        if not items:
            waiting = ", ".join(topics)
            return Detection(
                False,
                f"no fresh cloud from any camera ({waiting}); are the cameras running?",
                query=query,
                warnings=warnings,
            )
        clouds, colours = {}, {}
        use_colour = self.detector_config.perception.colour_distance > 0
        for msg in items.values():
            clouds[msg.header.frame_id] = cloud_to_xyz(msg)
            name = colour_field(msg) if use_colour else None
            if name is not None:
                try:
                    colours[msg.header.frame_id] = read_packed_rgb(msg, name)
                except ValueError as exc:  # not a packed colour: the points alone
                    warnings.append(f"ignoring the {name!r} field of {msg.header.frame_id}: {exc}")
        with self._lock:
            # Freshness was judged above, per set: the detector does not judge it again.
            detection = self.detector.detect(
                clouds,
                query,
                object_name=object_name,
                threshold=threshold,
                transforms=self._transforms(list(clouds)),
                colours=colours or None,
            )
        detection.warnings = warnings + detection.warnings
        for warning in detection.warnings:
            self.get_logger().warning(warning, throttle_duration_sec=5.0)
        return detection

    def _on_detect(self, request, response):
        start = time.perf_counter()
        try:
            detection = self.detect(request.query, request.object_name, float(request.threshold))
        except Exception as exc:  # an answer, whatever happened: the node must not die
            self.get_logger().error(f"detect_affordance failed: {exc!r}")
            detection = Detection(False, f"internal error: {exc}", query=request.query)
        tick = time.perf_counter()
        if detection.success:
            response.cloud = self._affordance_cloud(detection)
            response.obstacles = create_cloud(detection.obstacles, **self._header_kwargs())
        response.success = detection.success
        response.message = detection.message
        if detection.warnings:
            response.message += " (warnings: " + "; ".join(detection.warnings) + ")"
        response.threshold = float(detection.threshold)
        response.num_masked = detection.num_masked
        c = detection.masked_centroid
        response.masked_centroid = Point(x=float(c[0]), y=float(c[1]), z=float(c[2]))
        # The stages cover the handler from its start: what detect() did not time (an internal
        # error) goes to "clouds", the reply's own encoding to "reply".
        timings = {k: v for k, v in detection.timings.items() if k != "total"}
        timings["clouds"] = timings.get("clouds", 0.0) + max(
            (tick - start) * 1e3 - detection.timings.get("total", 0.0), 0.0
        )
        timings["reply"] = (time.perf_counter() - tick) * 1e3
        timings["total"] = sum(timings.values())
        response.timings = [StageTiming(stage=k, ms=float(v)) for k, v in timings.items()]
        detection.timings = timings  # /diagnostics then shows the reply's own stages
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
        """Log the outcome of a request and keep it for /diagnostics."""
        self._last_request = (query, detection)
        # rclpy ties a severity to each call site, so success and failure log from two lines.
        if detection.success:
            self.get_logger().info(f"'{query}': {detection.message}")
        else:
            self.get_logger().warning(f"'{query}': {detection.message}")

    # --- outputs -------------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        try:
            self._diagnostics_pub.publish(self.diagnostics())
        except Exception as exc:  # diagnostics must not take the node down
            self.get_logger().error(f"diagnostics failed: {exc!r}", throttle_duration_sec=10.0)

    def diagnostics(self) -> DiagnosticArray:
        """One status per camera (rate, age), one for the model, one for the last request."""
        now = self.get_clock().now()
        name = self.get_fully_qualified_name().lstrip("/")
        statuses = []
        for i, stats in enumerate(self.sync.input_stats(now.nanoseconds)):
            if stats.age_s is None:
                level, message = DiagnosticStatus.WARN, "no cloud received"
            else:
                level = DiagnosticStatus.WARN if stats.stale else DiagnosticStatus.OK
                message = f"{stats.rate_hz:.1f} Hz, newest {stats.age_s:.2f} s old"
                message += " (stale)" if stats.stale else ""
            values = {
                "topic": stats.name,
                "rate_hz": f"{stats.rate_hz:.3f}",
                "age_s": "" if stats.age_s is None else f"{stats.age_s:.3f}",
                "stale": str(stats.stale).lower(),
                "received": str(stats.received),
                "malformed_dropped": str(self._malformed[i]),
            }
            statuses.append(_status(level, f"{name}: camera {stats.name}", message, values))
        predictor, cfg = self.detector.predictor, self.detector_config
        model = self._model_name()
        values = {
            "name": model,
            "device": str(predictor.device),
            "dtype": cfg.dtype,
            "samplings": str(predictor.samplings),
            "parameters": str(sum(t.numel() for t in predictor.model.parameters())),
        }
        if hasattr(predictor, "llm_precision"):
            values["llm_precision"] = str(predictor.llm_precision)
        values["llm_compile"] = str(bool(getattr(predictor, "llm_compile", False))).lower()
        message = f"{model} on {predictor.device} ({cfg.dtype})"
        statuses.append(_status(DiagnosticStatus.OK, f"{name}: model", message, values))
        if self._last_request is None:
            statuses.append(_status(DiagnosticStatus.OK, f"{name}: last request", "none yet", {}))
        else:
            query, detection = self._last_request
            level = DiagnosticStatus.OK if detection.success else DiagnosticStatus.WARN
            values = {"query": query, "success": str(detection.success).lower()}
            values.update({f"{stage}_ms": f"{ms:.2f}" for stage, ms in detection.timings.items()})
            perception = detection.perception
            if perception is not None and perception.table_colour is not None:
                values["table_colour_rgb"] = " ".join(f"{c:.0f}" for c in perception.table_colour)
                values["flat_voxels"] = str(perception.colour_voxels)
            statuses.append(_status(level, f"{name}: last request", detection.message, values))
        for status in statuses:
            status.hardware_id = name
        return DiagnosticArray(header=Header(stamp=now.to_msg()), status=statuses)

    def _model_name(self) -> str:
        if self._model_source is not None:
            return self._model_source
        cfg = self.detector_config
        if cfg.preset:
            return f"preset {cfg.preset} (random weights)"
        return cfg.checkpoint or f"{DEFAULT_CHECKPOINT.name} (shipped checkpoint)"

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


def _status(level: bytes, name: str, message: str, values: dict[str, str]) -> DiagnosticStatus:
    return DiagnosticStatus(
        level=level,
        name=name,
        message=message,
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )


def main(args: list[str] | None = None) -> None:
    # Clouds, requests, parameters and diagnostics each have a callback group.
    run_node(AffordanceNode, "affordance_node", threads=4, args=args)


if __name__ == "__main__":
    main()
