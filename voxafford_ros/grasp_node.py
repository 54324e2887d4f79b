"""grasp_node: from an affordance mask to an executed, verified Franka grasp.

``ros2 service call /grasp_node/pick voxafford_interfaces/srv/Pick "{query: 'grasp the mug by
its handle'}"`` asks affordance_node for the mask, plans a grasp on the masked region
(:class:`voxafford_core.grasping.planner.GraspPlanner`: antipodal candidates, Pinocchio IK,
Ruckig trajectories within Franka's limits), executes it through :class:`RosArm` (every
trajectory checked before it is published) and verifies the lift by the gripper width, and by
the simulator's ground truth when ``ground_truth_topic`` is set. ``~/affordance_cloud`` messages
are planned (not executed) and the grasp is drawn on ``~/markers``.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass

from geometry_msgs.msg import Point, PoseStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.geometry import matrix_to_pose
from msg_adapters.point_cloud2 import cloud_to_xyz, read_field
from voxafford_core.config import check_positive, param
from voxafford_core.grasping.pick import PickConfig, execute_pick
from voxafford_core.grasping.planner import GraspPlan, GraspPlanner, GraspPlannerConfig
from voxafford_interfaces.msg import StageTiming
from voxafford_interfaces.srv import DetectAffordance, Pick
from voxafford_ros.parameters import declare_config
from voxafford_ros.ros_arm import RosArm, RosArmConfig
from voxafford_ros.runner import run_node


@dataclass
class GraspNodeConfig:
    detect_service: str = param(
        "/affordance_node/detect_affordance", description="affordance_node's detection service"
    )
    detect_timeout_s: float = param(120.0, description="Longest wait for a detection (s)")
    base_frame: str = param("panda_link0", description="Frame of the planned grasp poses")
    ground_truth_topic: str = param(
        "/sim_node/ground_truth",
        description="Simulator ground truth (JSON) to verify the lift; empty on a real robot",
    )
    arm: RosArmConfig = param(factory=RosArmConfig, description="Arm and gripper topics")
    planner: GraspPlannerConfig = param(factory=GraspPlannerConfig, description="Grasp planning")
    pick: PickConfig = param(factory=PickConfig, description="Grasp execution and slip checks")

    def __post_init__(self) -> None:
        check_positive("GraspNodeConfig", "detect_timeout_s", self.detect_timeout_s)


class GraspNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("grasp_node", **kwargs)
        self.config = cfg = declare_config(self, GraspNodeConfig)
        self.planner = GraspPlanner(cfg.planner)
        state = MutuallyExclusiveCallbackGroup()
        requests = MutuallyExclusiveCallbackGroup()
        self.arm = RosArm(self, cfg.arm, callback_group=state)
        self._detect = self.create_client(
            DetectAffordance, cfg.detect_service, callback_group=state
        )
        self._truth: dict | None = None
        if cfg.ground_truth_topic:
            self.create_subscription(
                String, cfg.ground_truth_topic, self._on_truth, 10, callback_group=state
            )
        self.create_service(Pick, "~/pick", self._on_pick, callback_group=requests)
        self.create_subscription(
            PointCloud2, "~/affordance_cloud", self._on_cloud, 1, callback_group=requests
        )
        self._marker_pub = self.create_publisher(MarkerArray, "~/markers", 1)
        self._busy = threading.Lock()
        self.get_logger().info(f"ready: detection from {cfg.detect_service}")

    def _on_truth(self, msg: String) -> None:
        self._truth = json.loads(msg.data)

    # --- the pick ------------------------------------------------------------------------------

    def _detect_mask(self, query: str, object_name: str):
        if not self._detect.wait_for_service(timeout_sec=5.0):
            raise RuntimeError(
                f"{self.config.detect_service} is not available; is affordance_node running?"
            )
        future = self._detect.call_async(
            DetectAffordance.Request(query=query, object_name=object_name)
        )
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(self.config.detect_timeout_s):
            raise RuntimeError(
                f"no answer from {self.config.detect_service} in "
                f"{self.config.detect_timeout_s:.0f} s"
            )
        return future.result()

    def plan_from_cloud(self, cloud: PointCloud2) -> GraspPlan:
        """Plan a grasp on an affordance cloud (fields x, y, z, mask) from the current state."""
        points = cloud_to_xyz(cloud, copy=True)
        mask = read_field(cloud, "mask").astype(bool)
        if not self.arm.wait_for_state(5.0):
            return GraspPlan(
                False, f"no joint states on {self.config.arm.joint_states_topic}", "state"
            )
        if any(f.name == "affordance" for f in cloud.fields):
            scores = read_field(cloud, "affordance").astype(float)
            return self.planner.plan_scored(points, mask, scores, self.arm.joint_positions())
        return self.planner.plan(points, mask, self.arm.joint_positions())

    def _on_pick(self, request, response):
        timings: dict[str, float] = {}
        response.grasp_pose = PoseStamped(header=Header(frame_id=self.config.base_frame))
        if not self._busy.acquire(blocking=False):
            response.success, response.message = False, "a pick is already running"
            return response
        try:
            self._pick(request, response, timings)
        except Exception as exc:  # every request gets an answer; the arm is left holding
            self.get_logger().error(f"pick failed: {exc!r}")
            self.arm.stop()
            response.success, response.message = False, f"pick failed: {exc}"
        finally:
            self._busy.release()
        response.timings = [StageTiming(stage=k, ms=float(v)) for k, v in timings.items()]
        if response.success:
            self.get_logger().info(f"pick '{request.query}': {response.message}")
        else:
            self.get_logger().warning(f"pick '{request.query}': {response.message}")
        return response

    def _pick(self, request, response, timings: dict[str, float]) -> None:
        t0 = time.perf_counter()
        detection = self._detect_mask(request.query, request.object_name)
        timings["detect"] = (time.perf_counter() - t0) * 1e3
        if not detection.success:
            response.success, response.message = False, f"detection failed: {detection.message}"
            return
        if detection.num_masked == 0:
            response.success = False
            response.message = (
                f"nothing on the object affords '{request.query}' ({detection.message})"
            )
            return
        t1 = time.perf_counter()
        plan = self.plan_from_cloud(detection.cloud)
        timings["plan"] = (time.perf_counter() - t1) * 1e3
        if plan.grasp_pose is not None:
            response.grasp_pose.pose = matrix_to_pose(plan.grasp_pose)
            response.grasp_width = float(plan.width)
            self._marker_pub.publish(self._markers(plan))
        if not plan.success:
            response.success, response.message = False, f"no grasp ({plan.stage}): {plan.message}"
            return
        lifted_before = None if self._truth is None else bool(self._truth.get("lifted"))
        t2 = time.perf_counter()
        outcome = execute_pick(self.arm, plan, self.config.pick, replan_lift=self.planner.plan_lift)
        timings["execute"] = (time.perf_counter() - t2) * 1e3
        response.success, response.message = outcome.success, f"{outcome.stage}: {outcome.message}"
        if plan.region:
            response.message += f" (grasp {plan.region})"
        if outcome.success and self.config.ground_truth_topic:
            time.sleep(0.3)  # the newest ground truth
            truth = self._truth or {}
            if not (truth.get("held") and truth.get("lifted")) or lifted_before:
                response.success = False
                response.message = (
                    f"the gripper holds something but the simulator says held={truth.get('held')}, "
                    f"lifted={truth.get('lifted')}"
                )
        timings["total"] = (time.perf_counter() - t0) * 1e3

    def _on_cloud(self, cloud: PointCloud2) -> None:
        if self._busy.locked():
            return
        try:
            plan = self.plan_from_cloud(cloud)
        except ValueError as exc:
            self.get_logger().warning(f"cannot plan on that affordance cloud: {exc}")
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
    run_node(GraspNode, "grasp_node", threads=3, args=args)


if __name__ == "__main__":
    main()
