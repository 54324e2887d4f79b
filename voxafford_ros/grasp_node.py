"""grasp_node: from an affordance mask to an executed, verified Franka grasp, or ranked grasps.

The pick is a ROS 2 action, as long-running robot tasks are::

    ros2 action send_goal --feedback /grasp_node/pick voxafford_interfaces/action/Pick \\
        "{query: 'grasp the mug by its handle'}"

It asks affordance_node for the mask (stage ``detecting``), plans a grasp on the masked region
(``planning``: :class:`voxafford_core.grasping.planner.GraspPlanner`, antipodal candidates,
Pinocchio IK, Ruckig trajectories within Franka's limits), executes it through :class:`RosArm`
(``executing``: every trajectory checked before it is published) and verifies the lift
(``verifying``: the gripper width, and the simulator's ground truth when
``ground_truth_topic`` is set). Feedback gives the stage and the timings so far. A cancel holds
the arm where it is and leaves the gripper as it is (open before the grasp, closed on a held
object); the result says where it stopped. ``~/pick`` (voxafford_interfaces/srv/Pick) is the
same pick as a service call, without feedback or cancel. The pick itself is
:class:`voxafford_core.grasping.task.PickTask`; this node gives it the detection service, the
arm's topics and the ground truth.

``~/plan_grasps`` (voxafford_interfaces/srv/PlanGrasps) returns the N best grasps on a query's
mask or on a given affordance cloud, each checked with IK and the joint limits, and executes
nothing: for a stack that moves the arm itself. ``~/affordance_cloud`` messages are planned (not
executed) and the grasp is drawn on ``~/markers``.

Malformed input (clouds, ground truth, joint states) is refused with a reason and never stops
the node. Parameters are validated on change: a bad value is refused with the reason and the
old state kept; topic and service names are read-only (restart the node to change them).
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.geometry import matrix_to_pose
from msg_adapters.point_cloud2 import cloud_to_xyz, field_names, read_field
from voxafford_core.config import check_positive, check_range, param
from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.grasping.pick import PickConfig
from voxafford_core.grasping.planner import (
    GraspPlan,
    GraspPlanner,
    GraspPlannerConfig,
    GraspRanking,
)
from voxafford_core.grasping.task import DetectedMask, PickReport, PickTask
from voxafford_interfaces.action import Pick as PickAction
from voxafford_interfaces.msg import RankedGrasp, StageTiming
from voxafford_interfaces.srv import DetectAffordance, Pick, PlanGrasps
from voxafford_ros.parameters import declare_config
from voxafford_ros.ros_arm import RosArm, RosArmConfig
from voxafford_ros.runner import run_node

# Names connected once at start-up: changing them needs a restart, so ROS refuses a change.
READ_ONLY_PARAMETERS: tuple[str, ...] = (
    "detect_service",
    "ground_truth_topic",
    "arm.trajectory_topic",
    "arm.gripper_topic",
    "arm.joint_states_topic",
    "arm.result_topic",
    "arm.gripper_result_topic",
)
MAX_PLAN_GRASPS = 100
BUSY = "a pick is already running; cancel it or wait for its result"


@dataclass
class GraspNodeConfig:
    detect_service: str = param(
        "/affordance_node/detect_affordance", description="affordance_node's detection service"
    )
    detect_timeout_s: float = param(120.0, description="Longest wait for a detection (s)")
    base_frame: str = param("panda_link0", description="Frame of the planned grasp poses")
    ground_truth_topic: str = param(
        "",
        description="Simulator ground truth (JSON) to verify the lift (sim_node: "
        "/sim_node/ground_truth); empty on a real robot",
    )
    plan_grasps_count: int = param(
        5,
        description=f"Grasps ~/plan_grasps returns for a count of 0 (1..{MAX_PLAN_GRASPS})",
    )
    max_cloud_points: int = param(
        1_000_000, description="Largest affordance cloud accepted (points)"
    )
    max_point_distance: float = param(
        3.0,
        description="Largest distance of an affordance cloud's point from the base (m); a cloud "
        "with a point beyond it is refused (is it in the base frame?)",
    )
    arm: RosArmConfig = param(factory=RosArmConfig, description="Arm and gripper topics")
    planner: GraspPlannerConfig = param(factory=GraspPlannerConfig, description="Grasp planning")
    pick: PickConfig = param(factory=PickConfig, description="Grasp execution and slip checks")

    def __post_init__(self) -> None:
        check_positive("GraspNodeConfig", "detect_timeout_s", self.detect_timeout_s)
        if not self.base_frame.strip():
            raise ValueError("GraspNodeConfig.base_frame must name a frame, e.g. 'panda_link0'")
        check_range(
            "GraspNodeConfig", "plan_grasps_count", self.plan_grasps_count, 1, MAX_PLAN_GRASPS
        )
        check_range("GraspNodeConfig", "max_cloud_points", self.max_cloud_points, 1, 50_000_000)
        check_positive("GraspNodeConfig", "max_point_distance", self.max_point_distance)


class _GroundTruthCheck:
    """The lift checked against the simulator's ground truth (JSON with ``held`` and
    ``lifted``): a :class:`~voxafford_core.grasping.task.LiftVerifier` fed by the topic."""

    def __init__(self, wait_s: float = 1.0) -> None:
        self.wait_s = wait_s
        self._truth: dict | None = None
        self._count = 0
        self._new = threading.Condition()

    def update(self, truth: dict) -> None:
        with self._new:
            self._truth, self._count = truth, self._count + 1
            self._new.notify_all()

    @property
    def latest(self) -> dict | None:
        """The newest ground truth received, or None."""
        return self._truth

    def before(self) -> bool | None:
        return None if self._truth is None else bool(self._truth.get("lifted"))

    def after(self, lifted_before: bool | None) -> str | None:
        # The newest ground truth: one published after the lift ended (or the last one).
        with self._new:
            seen = self._count
            self._new.wait_for(lambda: self._count > seen, timeout=self.wait_s)
            truth = self._truth or {}
        if not (truth.get("held") and truth.get("lifted")) or lifted_before:
            return (
                f"the gripper holds something but the simulator says held={truth.get('held')}, "
                f"lifted={truth.get('lifted')}"
            )
        return None


def _check_finite(config: Any, prefix: str = "") -> None:
    """Raise ``ValueError`` naming the first float (or float in a tuple) of the nested
    dataclass ``config`` that is NaN or infinite: no check of a dataclass lets one through."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            _check_finite(value, f"{name}.")
            continue
        values = value if isinstance(value, (list, tuple)) else [value]
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            raise ValueError(f"{name} must be finite, got {value!r}")


def _reference_box(table_z: float) -> tuple[np.ndarray, np.ndarray]:
    """A 4 x 4 x 8 cm box standing on the table in front of the arm: ``points (N, 3)`` on its
    sides and top (4 mm apart), ``mask (N,)`` all True. Trial planning for a new config."""
    step = 0.004
    a = np.arange(-0.02, 0.02 + 1e-9, step)
    h = np.arange(0.0, 0.08 + 1e-9, step)
    u, z = np.meshgrid(a, h)
    u, z = u.ravel(), z.ravel()
    sides = [np.stack([np.full_like(u, s * 0.02), u, z], 1) for s in (-1, 1)]
    sides += [np.stack([u, np.full_like(u, s * 0.02), z], 1) for s in (-1, 1)]
    x, y = (g.ravel() for g in np.meshgrid(a, a))
    top = np.stack([x, y, np.full_like(x, 0.08)], 1)
    points = np.concatenate([*sides, top]) + np.array([0.5, 0.0, table_z])
    return points, np.ones(len(points), dtype=bool)


class GraspNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("grasp_node", **kwargs)
        self.config = cfg = declare_config(
            self, GraspNodeConfig, on_change=self._reconfigure, read_only=READ_ONLY_PARAMETERS
        )
        _check_finite(cfg)
        self.planner = GraspPlanner(cfg.planner)
        self._plan_lock = threading.Lock()  # the planner's kinematics is not thread-safe
        state = MutuallyExclusiveCallbackGroup()
        self.arm = RosArm(self, cfg.arm, callback_group=state)
        self._detect = self.create_client(
            DetectAffordance, cfg.detect_service, callback_group=state
        )
        self._truth = _GroundTruthCheck()
        if cfg.ground_truth_topic:
            # Its own group: the lift check waits for a message while a pick holds the state's.
            self.create_subscription(
                String,
                cfg.ground_truth_topic,
                self._on_truth,
                10,
                callback_group=MutuallyExclusiveCallbackGroup(),
            )
        self.task = PickTask(
            arm=self.arm,
            detect=self._detect_mask,
            plan=self.plan_from_cloud,
            config=cfg.pick,
            replan_lift=self._plan_lift,
            verifier=self._truth if cfg.ground_truth_topic else None,
            detector_name=cfg.detect_service,
        )
        self.task.on_plan = lambda plan: self._marker_pub.publish(self._markers(plan))
        self._busy = threading.Lock()  # one pick at a time
        self._active_goal: bytes | None = None
        self._cancel = threading.Event()
        self._action = ActionServer(
            self,
            PickAction,
            "~/pick",
            execute_callback=self._execute_goal,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=self._on_cancel,
            callback_group=ReentrantCallbackGroup(),
        )
        self.create_service(
            Pick, "~/pick", self._on_pick, callback_group=MutuallyExclusiveCallbackGroup()
        )
        self.create_service(
            PlanGrasps,
            "~/plan_grasps",
            self._on_plan_grasps,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self.create_subscription(
            PointCloud2,
            "~/affordance_cloud",
            self._on_cloud,
            1,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self._marker_pub = self.create_publisher(MarkerArray, "~/markers", 1)
        self.get_logger().info(f"ready: detection from {cfg.detect_service}")

    def destroy_node(self) -> None:
        self._action.destroy()
        super().destroy_node()

    # --- inputs and parameters ---------------------------------------------------------------

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=5.0)

    def _on_truth(self, msg: String) -> None:
        try:
            truth = json.loads(msg.data)
        except ValueError as exc:
            self._warn(f"ignoring ground truth that is not JSON ({exc}): {msg.data[:80]!r}")
            return
        if not isinstance(truth, dict):
            self._warn(f"ignoring ground truth that is not a JSON object: {msg.data[:80]!r}")
            return
        self._truth.update(truth)

    def _reconfigure(self, config: GraspNodeConfig) -> None:
        """Apply a validated parameter change fully, or raise to refuse it (the old state stays):
        a new planner is built first (its IK model may not load), then everything is swapped."""
        _check_finite(config)
        planner = self.planner
        if config.planner != self.config.planner:
            planner = GraspPlanner(config.planner)  # the IK model may not load
            # Some values fail only when used (a negative seed, a neighbour count): plan once.
            points, mask = _reference_box(config.planner.candidates.table_z)
            planner.rank(points, mask, np.asarray(PANDA_READY_Q), 1)
        self.config = config
        self.planner = planner
        self.arm.config = config.arm
        self.task.config = config.pick

    def affordance_arrays(
        self, cloud: PointCloud2
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """An affordance cloud as ``points (N, 3)`` float64 in the base frame, ``mask (N,)``
        bool and ``scores (N,)`` (None without an ``affordance`` field).

        Points with a non-finite coordinate are dropped, non-finite scores count as 0. Raises
        ``ValueError`` saying what is wrong: missing fields, a layout that does not hold the
        points, another frame, no finite points, too many points or points out of reach."""
        cfg = self.config
        frame = cloud.header.frame_id
        if frame and frame.lstrip("/") != cfg.base_frame:
            raise ValueError(
                f"the cloud is in frame {frame!r}; grasp_node plans in {cfg.base_frame!r}: "
                "transform it first"
            )
        n = int(cloud.width) * int(cloud.height)
        if n > cfg.max_cloud_points:
            raise ValueError(
                f"the cloud has {n} points, more than max_cloud_points = {cfg.max_cloud_points}"
            )
        points = cloud_to_xyz(cloud, copy=True).astype(np.float64)
        if "mask" not in field_names(cloud):
            raise ValueError(
                f"the cloud has no 'mask' field (fields are {field_names(cloud)}); an "
                "affordance cloud needs x, y, z and mask, as affordance_node's ~/affordance_cloud"
            )
        mask = np.asarray(read_field(cloud, "mask"), dtype=np.float64)
        if mask.shape != (len(points),):
            raise ValueError(f"field 'mask' must be one value per point, got shape {mask.shape}")
        scores = None
        if "affordance" in field_names(cloud):
            scores = np.asarray(read_field(cloud, "affordance"), dtype=np.float64)
            if scores.shape != (len(points),):
                raise ValueError(
                    f"field 'affordance' must be one value per point, got shape {scores.shape}"
                )
        finite = np.isfinite(points).all(axis=1)
        points = points[finite]
        mask = np.nan_to_num(mask[finite], nan=0.0) != 0
        if scores is not None:
            scores = np.nan_to_num(scores[finite], nan=0.0, posinf=0.0, neginf=0.0)
        if not len(points):
            raise ValueError(f"the cloud has no finite points (of {n})")
        reach = float(np.linalg.norm(points, axis=1).max())
        if reach > cfg.max_point_distance:
            raise ValueError(
                f"a point lies {reach:.3g} m from the base, beyond max_point_distance = "
                f"{cfg.max_point_distance} m; is the cloud in the base frame {cfg.base_frame!r}?"
            )
        return points, mask, scores

    # --- detection and planning ----------------------------------------------------------------

    def _detect_mask(
        self, query: str, object_name: str, cancelled: Callable[[], bool] = lambda: False
    ) -> DetectedMask | None:
        """affordance_node's answer (its affordance cloud as ``cloud``), or None when canceled
        while waiting for it."""
        cfg = self.config
        if not self._detect.wait_for_service(timeout_sec=5.0):
            raise RuntimeError(
                f"{cfg.detect_service} is not available; is affordance_node running?"
            )
        future = self._detect.call_async(
            DetectAffordance.Request(query=query, object_name=object_name)
        )
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        deadline = time.monotonic() + cfg.detect_timeout_s
        while not done.wait(0.05):
            if cancelled():
                future.cancel()
                return None
            if time.monotonic() > deadline:
                future.cancel()
                raise RuntimeError(
                    f"no answer from {cfg.detect_service} in {cfg.detect_timeout_s:.0f} s"
                )
        reply = future.result()
        fallback_points, threshold = 0, 0.0
        thresholds = self.planner.config.fallback_thresholds
        if reply.success and int(reply.num_masked) == 0 and thresholds:
            threshold = min(thresholds)
            try:
                scores = self.affordance_arrays(reply.cloud)[2]
            except ValueError:
                scores = None  # planning says what is wrong with the cloud
            fallback_points = 0 if scores is None else int((scores >= threshold).sum())
        return DetectedMask(
            reply.success,
            reply.message,
            int(reply.num_masked),
            (reply.cloud, reply.obstacles),
            fallback_points,
            threshold,
        )

    def _current_q(self, timeout_s: float = 5.0) -> np.ndarray | None:
        if not self.arm.wait_for_state(timeout_s):
            return None
        return self.arm.joint_positions()

    def plan_from_cloud(
        self, cloud: PointCloud2 | tuple[PointCloud2, PointCloud2 | None]
    ) -> GraspPlan:
        """Plan a grasp on an affordance cloud (fields x, y, z, mask) from the current state,
        clear of the obstacles when ``cloud`` is ``(affordance cloud, obstacle cloud)``.
        Raises ``ValueError`` for a malformed cloud (see :meth:`affordance_arrays`)."""
        cloud, obstacle_cloud = cloud if isinstance(cloud, tuple) else (cloud, None)
        points, mask, scores = self.affordance_arrays(cloud)
        obstacles = self.obstacle_points(obstacle_cloud)
        q = self._current_q()
        if q is None:
            return GraspPlan(
                False, f"no joint states on {self.config.arm.joint_states_topic}", "state"
            )
        with self._plan_lock:
            if scores is not None:
                return self.planner.plan_scored(points, mask, scores, q, obstacles)
            return self.planner.plan(points, mask, q, obstacles)

    def obstacle_points(self, cloud: PointCloud2 | None) -> np.ndarray | None:
        """An obstacle cloud's finite points ``(M, 3)``, None when it has none. Raises
        ``ValueError`` for one in another frame or with too many points."""
        if cloud is None or int(cloud.width) * int(cloud.height) == 0:
            return None
        frame = cloud.header.frame_id
        if frame and frame.lstrip("/") != self.config.base_frame:
            raise ValueError(
                f"the obstacle cloud is in frame {frame!r}; grasp_node plans in "
                f"{self.config.base_frame!r}"
            )
        n = int(cloud.width) * int(cloud.height)
        if n > self.config.max_cloud_points:
            raise ValueError(f"the obstacle cloud has {n} points, more than max_cloud_points")
        points = cloud_to_xyz(cloud, copy=True).astype(np.float64)
        points = points[np.isfinite(points).all(axis=1)]
        return points if len(points) else None

    def _plan_lift(self, q: np.ndarray):
        with self._plan_lock:
            return self.planner.plan_lift(q)

    # --- the pick ------------------------------------------------------------------------------

    def run_pick(
        self,
        query: str,
        object_name: str = "",
        *,
        cancelled: Callable[[], bool] = lambda: False,
        feedback: Callable[[str, str, dict[str, float]], None] | None = None,
    ) -> PickReport:
        """Detect, plan, execute and verify one pick; the action and the service both call this.

        ``cancelled()`` is polled between and during stages; ``feedback(stage, message,
        timings_ms)`` is called at each stage and motion. Never raises: a fault stops the arm
        and is reported with the stage it happened in."""
        if not self._busy.acquire(blocking=False):
            return PickReport(message=BUSY)
        try:
            return self._run_locked(query, object_name, cancelled, feedback)
        finally:
            self._busy.release()

    def _run_locked(
        self,
        query: str,
        object_name: str,
        cancelled: Callable[[], bool],
        feedback: Callable[[str, str, dict[str, float]], None] | None,
    ) -> PickReport:
        report = self.task.run(query, object_name, cancelled=cancelled, feedback=feedback)
        # rclpy binds a logging call site to one severity: one call per severity.
        if report.success:
            self.get_logger().info(f"pick '{query}': {report.message}")
        else:
            self.get_logger().warning(f"pick '{query}': {report.message}")
        return report

    def _fill(self, report: PickReport, out: Any) -> Any:
        """Copy ``report`` into a Pick action result or Pick service response."""
        out.success, out.message, out.stage, out.step = (
            report.success,
            report.message,
            report.stage,
            report.step,
        )
        out.grasp_pose = PoseStamped(header=Header(frame_id=self.config.base_frame))
        if report.grasp_pose is not None:
            out.grasp_pose.pose = matrix_to_pose(report.grasp_pose)
        out.grasp_width = float(report.width)
        out.timings = [StageTiming(stage=k, ms=float(v)) for k, v in report.timings.items()]
        return out

    def _on_pick(self, request: Pick.Request, response: Pick.Response) -> Pick.Response:
        return self._fill(self.run_pick(request.query, request.object_name), response)

    def _on_cancel(self, goal_handle) -> CancelResponse:
        if bytes(goal_handle.goal_id.uuid) == self._active_goal:
            self._cancel.set()
            self.arm.interrupt()  # ends the motion's wait at once; the arm holds
        return CancelResponse.ACCEPT

    def _execute_goal(self, goal_handle) -> PickAction.Result:
        goal = goal_handle.request
        result = PickAction.Result()
        if not self._busy.acquire(blocking=False):
            goal_handle.abort()
            return self._fill(PickReport(message=BUSY), result)
        self._cancel.clear()
        self._active_goal = bytes(goal_handle.goal_id.uuid)

        def feedback(stage: str, message: str, timings: dict[str, float]) -> None:
            goal_handle.publish_feedback(
                PickAction.Feedback(
                    stage=stage,
                    message=message,
                    timings=[StageTiming(stage=k, ms=float(v)) for k, v in timings.items()],
                )
            )

        try:
            report = self._run_locked(
                goal.query,
                goal.object_name,
                lambda: self._cancel.is_set() or goal_handle.is_cancel_requested,
                feedback,
            )
        finally:
            self._active_goal = None
            self._busy.release()
        self._fill(report, result)
        result.canceled = report.canceled
        if report.canceled and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif report.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result

    # --- ranked grasps -------------------------------------------------------------------------

    def _on_plan_grasps(
        self, request: PlanGrasps.Request, response: PlanGrasps.Response
    ) -> PlanGrasps.Response:
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        try:
            self._plan_grasps(request, response, timings)
        except Exception as exc:  # every request gets an answer
            self.get_logger().error(f"plan_grasps failed: {exc!r}")
            response.success, response.message = False, f"plan_grasps failed: {exc}"
        timings["total"] = (time.perf_counter() - t0) * 1e3
        response.timings = [StageTiming(stage=k, ms=float(v)) for k, v in timings.items()]
        return response

    def _plan_grasps(
        self,
        request: PlanGrasps.Request,
        response: PlanGrasps.Response,
        timings: dict[str, float],
    ) -> None:
        cfg = self.config
        count = int(request.count) or cfg.plan_grasps_count
        if count > MAX_PLAN_GRASPS:
            response.message = f"count must be at most {MAX_PLAN_GRASPS}, got {request.count}"
            return
        cloud = request.cloud
        has_cloud = bool(cloud.width * cloud.height or cloud.fields or len(cloud.data))
        if request.query.strip() and has_cloud:
            response.message = "give a query or an affordance cloud, not both"
            return
        if not request.query.strip() and not has_cloud:
            response.message = (
                "give a query (e.g. 'grasp the mug by its handle') or an affordance cloud"
            )
            return
        if request.query.strip():
            t0 = time.perf_counter()
            detection = self._detect_mask(request.query, request.object_name)
            timings["detect"] = (time.perf_counter() - t0) * 1e3
            if not detection.success:
                response.message = f"detection failed: {detection.message}"
                return
            cloud, obstacle_cloud = detection.cloud
        else:
            obstacle_cloud = None
        t0 = time.perf_counter()
        try:
            points, mask, scores = self.affordance_arrays(cloud)
            obstacles = self.obstacle_points(obstacle_cloud)
        except ValueError as exc:
            response.message = f"cannot plan on that affordance cloud: {exc}"
            return
        q = self._current_q(1.0)
        note = ""
        if q is None:
            q = np.asarray(PANDA_READY_Q)
            note = (
                f"; no joint states on {cfg.arm.joint_states_topic}: IK seeded and trajectories "
                "checked from the ready pose"
            )
        with self._plan_lock:
            ranking = self.planner.rank(points, mask, q, count, scores, obstacles)
        timings["plan"] = (time.perf_counter() - t0) * 1e3
        self._fill_ranking(ranking, response)
        response.message += note

    def _fill_ranking(self, ranking: GraspRanking, response: PlanGrasps.Response) -> None:
        header = Header(frame_id=self.config.base_frame, stamp=self.get_clock().now().to_msg())
        response.success = bool(ranking.grasps)
        response.message = ranking.message
        response.num_candidates = int(ranking.num_candidates)
        response.grasps = [
            RankedGrasp(
                pose=PoseStamped(header=header, pose=matrix_to_pose(g.pose)),
                width=float(g.width),
                score=float(g.score),
                quality=float(g.quality),
                ik_ok=bool(g.ik_ok),
                limits_ok=bool(g.limits_ok),
                joint_positions=[] if g.q_grasp is None else [float(v) for v in g.q_grasp],
                message=g.message,
            )
            for g in ranking.grasps
        ]

    # --- planning on the topic -----------------------------------------------------------------

    def _on_cloud(self, cloud: PointCloud2) -> None:
        if self._busy.locked():
            return
        try:
            plan = self.plan_from_cloud(cloud)
        except ValueError as exc:
            self._warn(f"cannot plan on that affordance cloud: {exc}")
            return
        except Exception as exc:  # a cloud must never end the node
            self.get_logger().error(f"planning on ~/affordance_cloud failed: {exc!r}")
            return
        if plan.grasp_pose is not None:
            self._marker_pub.publish(self._markers(plan))
        self.get_logger().info(f"planned on ~/affordance_cloud: {plan.message}")

    def _markers(self, plan: GraspPlan) -> MarkerArray:
        header = Header(frame_id=self.config.base_frame, stamp=self.get_clock().now().to_msg())
        pose = matrix_to_pose(plan.grasp_pose)
        approach = Marker(header=header, ns="grasp", id=0, type=Marker.ARROW, action=Marker.ADD)
        # The arrow points along the approach (the TCP's z axis), ending at the grasp point.
        z = plan.grasp_pose[:3, 2]
        tip = plan.grasp_pose[:3, 3]
        approach.points = [
            Point(**dict(zip("xyz", (tip - 0.1 * z).astype(float)))),
            Point(**dict(zip("xyz", tip.astype(float)))),
        ]
        approach.scale.x, approach.scale.y, approach.scale.z = 0.008, 0.016, 0.02
        # Green for a plan that will be executed, red for the best failed candidate.
        approach.color.r, approach.color.g = (0.0, 1.0) if plan.success else (1.0, 0.0)
        approach.color.a = 1.0
        jaws = Marker(header=header, ns="grasp", id=1, type=Marker.CUBE, action=Marker.ADD)
        jaws.pose = pose
        jaws.scale.x, jaws.scale.y, jaws.scale.z = 0.02, max(plan.width, 0.005), 0.02
        jaws.color.r, jaws.color.g, jaws.color.b, jaws.color.a = 1.0, 0.8, 0.0, 0.6
        return MarkerArray(markers=[approach, jaws])


def main(args: list[str] | None = None) -> None:
    run_node(GraspNode, "grasp_node", threads=6, args=args)


if __name__ == "__main__":
    main()
