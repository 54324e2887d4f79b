"""sim_node: the PyBullet Franka stand-in, speaking the same topics as the real robot and cameras.

``ros2 run voxafford_ros sim_node --ros-args -p object:=mug -p real_time_factor:=0.0``

Publishes ``/camera_{i}/points`` (organized PointCloud2 in each camera's optical frame, sensor-data
QoS: x, y, z float32 and, with ``publish_colour``, the registered colour as PCL's packed float32
``rgb``) with ``/camera_{i}/camera_info``, ``/joint_states``, and ``~/ground_truth`` (JSON: object
pose, held, lifted) for tests; writes the cameras' calibration file for affordance_node;
executes ``trajectory_msgs/JointTrajectory`` from ``trajectory_topic`` (as ros2_control's
joint_trajectory_controller would: a new trajectory replaces the running one, which stops and
holds) after checking it against Franka's limits, reporting on ``~/trajectory_result``; takes
gripper widths (std_msgs/Float64, metres) on ``gripper_topic`` (reporting on
``~/gripper_result``);
``~/reset_scene`` (voxafford_interfaces/srv/ResetScene) places a new object (one of the five,
or a user's mesh with its labels) alone or among others (clutter);
``~/ground_truth_affordance`` answers like ``detect_affordance`` with the true region of the
object the request names (for testing and benchmarking the robot side without the model).

A user's object at start: ``-p object_mesh:=my_mug.obj -p object_labels:=my_mug.yaml
-p object_scale:=0.001`` (see :mod:`sim.mesh_objects` for the formats). ``~/ground_truth``
then judges every grasp strictly: ``strict`` is true when the target is held and lifted with
both fingers on the region its pick must take (``fingers_on_region``: each finger's share).

All PyBullet work happens on one simulation thread (:class:`sim.runner.SimulationThread`), paced
to the wall clock (:class:`sim.runner.RealTimePacer`); ROS callbacks hand it commands.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2
from std_msgs.msg import Float64, Header, String
from trajectory_msgs.msg import JointTrajectory

from msg_adapters.camera_info import CameraIntrinsics, intrinsics_to_camera_info
from msg_adapters.geometry import matrix_to_pose
from msg_adapters.joints import arrays_to_joint_state, joint_trajectory_to_arrays
from msg_adapters.point_cloud2 import create_cloud, pack_rgb
from sim.arm import PyBulletArm
from sim.cameras import intrinsics, optical_frame, write_calibration_yaml
from sim.mesh_objects import DECOMPOSITIONS, MeshObjectSpec
from sim.objects import CATEGORIES
from sim.runner import Every, RealTimePacer, SimulationThread
from sim.world import SimWorld, SimWorldConfig
from voxafford_core.config import check_choice, check_positive, check_range, param
from voxafford_core.grasping.trajectory import JointTrajectoryData, TrajectoryLimitError
from voxafford_core.robot import PANDA_FINGER_JOINT_NAMES
from voxafford_interfaces.srv import DetectAffordance, ResetScene
from voxafford_ros.parameters import declare_config
from voxafford_ros.runner import run_node

#: The grasp_node parameters that connect it to this node (config/demo.yaml sets the same):
#: the lift checked against the ground truth, and the controller's and gripper's verdicts.
GRASP_NODE_PARAMETERS: dict[str, str] = {
    "ground_truth_topic": "/sim_node/ground_truth",
    "arm.result_topic": "/sim_node/trajectory_result",
    "arm.gripper_result_topic": "/sim_node/gripper_result",
}


class _Preempted(Exception):
    """A newer trajectory arrived while one ran (raised on the simulation thread)."""


@dataclass
class SimNodeConfig:
    object: str = param("mug", description=f"Object placed at start: one of {list(CATEGORIES)}")
    seed: int = param(0, description="Seed of the first object's shape and pose")
    object_mesh: str = param(
        "",
        description="A user's object placed at start instead of 'object': an OBJ, STL, a URDF "
        "with one visual and one collision mesh, or a region-definition YAML; empty: 'object'",
    )
    object_labels: str = param(
        "",
        description="Affordance regions of object_mesh in its frame: a region-definition YAML "
        "or one value per vertex (.npy/.txt); empty: the whole surface",
    )
    object_scale: float = param(1.0, description="Metres per unit of object_mesh")
    object_mass: float = param(0.0, description="Mass of object_mesh (kg); 0: URDF's or 0.2")
    object_friction: float = param(
        0.0, description="Lateral friction of object_mesh; 0: the URDF's or world.object_*"
    )
    object_name: str = param(
        "", description="What queries call object_mesh; empty: its labels' category or file name"
    )
    object_decomposition: str = param(
        "vhacd", description=f"Convex decomposition of object_mesh: one of {list(DECOMPOSITIONS)}"
    )
    clutter: tuple[str, ...] = param(
        (),
        description="Other objects placed around the first one at start: categories or mesh "
        "files; empty: the object alone",
    )
    camera_rate_hz: float = param(2.0, description="Camera clouds per simulated second")
    camera_scale: float = param(
        1.0, description="Camera resolution relative to 640x576 (intrinsics scale with it)"
    )
    publish_colour: bool = param(
        True,
        description="Camera clouds carry each point's colour (packed float32 'rgb', 16 bytes "
        "a point); false: x, y, z only (12 bytes a point)",
    )
    joint_state_rate_hz: float = param(50.0, description="/joint_states per simulated second")
    real_time_factor: float = param(
        1.0, description="Simulated seconds per wall-clock second; 0 runs as fast as it can"
    )
    calibration_file: str = param(
        "",
        description="Where to write the cameras' calibration YAML; empty: "
        "$ROS_HOME/voxafford_sim/cameras.yaml",
    )
    trajectory_topic: str = param(
        "/joint_trajectory_controller/joint_trajectory",
        description="JointTrajectory topic of the arm controller",
    )
    gripper_topic: str = param("/gripper/command", description="Gripper width command (m)")
    gripper_force: float = param(60.0, description="Gripper force when closing (N)")
    world: SimWorldConfig = param(factory=SimWorldConfig, description="The simulated workcell")

    def __post_init__(self) -> None:
        check_choice("SimNodeConfig", "object", self.object, CATEGORIES)
        check_range("SimNodeConfig", "object_scale", self.object_scale, 1e-5, 1e3)
        check_range("SimNodeConfig", "object_mass", self.object_mass, 0.0, 20.0)
        check_range("SimNodeConfig", "object_friction", self.object_friction, 0.0, 10.0)
        check_choice(
            "SimNodeConfig", "object_decomposition", self.object_decomposition, DECOMPOSITIONS
        )
        if len(self.clutter) > 5:
            raise ValueError(f"SimNodeConfig.clutter: at most 5 objects, got {len(self.clutter)}")
        check_positive("SimNodeConfig", "camera_rate_hz", self.camera_rate_hz)
        check_range("SimNodeConfig", "camera_scale", self.camera_scale, 0.05, 2.0)
        check_positive("SimNodeConfig", "joint_state_rate_hz", self.joint_state_rate_hz)
        check_range("SimNodeConfig", "real_time_factor", self.real_time_factor, 0.0, 100.0)
        check_range("SimNodeConfig", "gripper_force", self.gripper_force, 1.0, 140.0)

    def calibration_path(self) -> Path:
        if self.calibration_file:
            return Path(self.calibration_file)
        home = Path(os.environ.get("ROS_HOME", Path.home() / ".ros"))
        return home / "voxafford_sim" / "cameras.yaml"


class SimNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("sim_node", **kwargs)
        self.config = cfg = declare_config(self, SimNodeConfig)
        world_cfg = cfg.world.with_camera_scale(cfg.camera_scale)
        self._world_cfg = world_cfg
        cam = world_cfg.cameras.camera
        names = world_cfg.cameras.names
        self._cloud_pubs = [
            self.create_publisher(PointCloud2, f"/{name}/points", qos_profile_sensor_data)
            for name in names
        ]
        self._info_pubs = [
            self.create_publisher(CameraInfo, f"/{name}/camera_info", qos_profile_sensor_data)
            for name in names
        ]
        self._intrinsics = CameraIntrinsics(width=cam.width, height=cam.height, K=intrinsics(cam))
        self._joint_pub = self.create_publisher(JointState, "/joint_states", 10)
        self._truth_pub = self.create_publisher(String, "~/ground_truth", 10)
        self._result_pub = self.create_publisher(String, "~/trajectory_result", 10)
        self._gripper_result_pub = self.create_publisher(String, "~/gripper_result", 10)

        self._joints_due = Every(1.0 / cfg.joint_state_rate_hz)
        self._cameras_due = Every(1.0 / cfg.camera_rate_hz)
        self._truth_due = Every(0.1)
        self._pacer = RealTimePacer(cfg.real_time_factor)
        # Trajectories are numbered as they arrive; the running one stops when a newer exists.
        self._trajectory_seq = 0
        self._running_seq: int | None = None
        self._seq_lock = threading.Lock()
        # The simulation thread builds the world and makes every PyBullet call.
        self.sim = SimulationThread(
            build=self._start_world,
            step=lambda: self.world.step(),
            close=lambda: self.world.close(),
            running=self.context.ok,
            on_error=lambda exc: self.get_logger().error(f"simulation command failed: {exc!r}"),
        )
        self.busy = self.sim.busy  # a trajectory or gripper motion is running
        self._call = self.sim.call
        self.sim.start()

        commands = MutuallyExclusiveCallbackGroup()
        # Reentrant: a new trajectory is received while the running one executes, and replaces it.
        self.create_subscription(
            JointTrajectory,
            cfg.trajectory_topic,
            self._on_trajectory,
            10,
            callback_group=ReentrantCallbackGroup(),
        )
        self.create_subscription(
            Float64, cfg.gripper_topic, self._on_gripper, 10, callback_group=commands
        )
        self.create_service(ResetScene, "~/reset_scene", self._on_reset, callback_group=commands)
        self.create_service(
            DetectAffordance,
            "~/ground_truth_affordance",
            self._on_ground_truth_affordance,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        if self._scene_error:
            self.get_logger().error(
                f"the start scene could not be placed, the table is empty ({self._scene_error}); "
                "place an object with ~/reset_scene"
            )
        scene = ", ".join(o.name for o in self.world.objects) or "nothing"
        self.get_logger().info(
            f"simulating {scene} ({self.world.renderer} renderer, {cam.width}x{cam.height} "
            f"cameras); calibration written to {self.calibration_path}"
        )

    # --- simulation thread ---------------------------------------------------------------------

    def _start_world(self) -> None:
        cfg = self.config
        self.world = SimWorld(self._world_cfg)
        self.arm = PyBulletArm(self.world)
        # A bad object parameter leaves the table empty (and says why); the node runs on.
        self._scene_error = ""
        try:
            target = (
                _mesh_spec(
                    cfg.object_mesh,
                    cfg.object_labels,
                    cfg.object_scale,
                    cfg.object_mass,
                    cfg.object_friction,
                    cfg.object_name,
                    cfg.object_decomposition,
                )
                if cfg.object_mesh
                else cfg.object
            )
            clutter = [_clutter_entry(c, cfg.object_decomposition) for c in cfg.clutter]
            self.world.reset_scene(target, seed=cfg.seed, clutter=clutter)
        except (ValueError, RuntimeError, OSError) as exc:
            self._scene_error = str(exc)
        self.calibration_path = cfg.calibration_path()
        self.calibration_path.parent.mkdir(parents=True, exist_ok=True)
        write_calibration_yaml(str(self.calibration_path), self.world.cameras)
        self.world.add_step_hook(self._after_step)

    def _after_step(self, sim_time: float) -> None:
        if self._running_seq is not None and self._trajectory_seq > self._running_seq:
            raise _Preempted()
        try:
            self._publish_due(sim_time)
        except Exception:
            if self.context.ok():
                raise
            self.sim.stop()  # Ctrl-C shut the context down under us: stop quietly

    def _publish_due(self, sim_time: float) -> None:
        if self._joints_due.due(sim_time):
            self._publish_joints()
            self._pacer.pace(sim_time)
        if self._truth_due.due(sim_time):
            self._publish_truth(sim_time)
        if self._cameras_due.due(sim_time):
            if any(p.get_subscription_count() > 0 for p in self._cloud_pubs):
                self._publish_clouds()

    def _publish_joints(self) -> None:
        half = self.arm.gripper_width() / 2
        names = (*self.arm.joint_names, *PANDA_FINGER_JOINT_NAMES)
        q = np.concatenate([self.arm.joint_positions(), [half, half]])
        v = np.concatenate([self.arm.joint_velocities(), [0.0, 0.0]])
        msg = arrays_to_joint_state(names, q, v)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._joint_pub.publish(msg)

    def _publish_clouds(self) -> None:
        # One camera at a time, each stamped when it was rendered and sent at once, as three
        # free-running cameras would: three back-to-back samples of several megabytes (5.9 MB
        # at 640x576 with colour). They overran Fast DDS's default 512 KiB shared-memory
        # segment and best-effort samples were dropped; the project's profile
        # (config/fastdds.xml) gives the segment room for all three.
        rig = self.world.cameras
        for i, name in enumerate(rig.names):
            frame = rig.render(i)
            stamp = self.get_clock().now().to_msg()
            frame_id = optical_frame(name)
            h, w = frame.depth.shape
            # NaN points keep their colour: the grid stays organised, as a driver's does.
            fields = {"rgb": pack_rgb(frame.colours)} if self.config.publish_colour else None
            cloud = create_cloud(
                frame.points_camera.reshape(h, w, 3), fields=fields, frame_id=frame_id, stamp=stamp
            )
            self._cloud_pubs[i].publish(cloud)
            info = intrinsics_to_camera_info(
                self._intrinsics, Header(frame_id=frame_id, stamp=stamp)
            )
            self._info_pubs[i].publish(info)

    def _publish_truth(self, sim_time: float) -> None:
        if self.world.object is None:
            return
        world = self.world
        pose = world.object_pose()
        judgement = world.judge()
        truth = {
            "object": world.object.name,
            "position": pose[:3, 3].round(5).tolist(),
            "rotation": pose[:3, :3].round(5).tolist(),
            **judgement.as_dict(),
            "gripper_width": round(self.arm.gripper_width(), 5),
            "sim_time": round(sim_time, 4),
        }
        if len(world.objects) > 1:
            truth["objects"] = [
                {
                    "name": o.name,
                    "position": world.object_pose(o)[:3, 3].round(5).tolist(),
                    "held": world.object_held(o),
                    "lifted": world.object_lifted(obj=o),
                }
                for o in world.objects
            ]
        self._truth_pub.publish(String(data=json.dumps(truth)))

    # --- commands ------------------------------------------------------------------------------

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        try:
            arrays = joint_trajectory_to_arrays(msg)
            trajectory = JointTrajectoryData(
                times=arrays.times - arrays.times[0],
                positions=arrays.positions,
                velocities=(
                    arrays.velocities
                    if arrays.velocities is not None
                    else np.zeros_like(arrays.positions)
                ),
                accelerations=arrays.accelerations,
                joint_names=arrays.joint_names,
            )
        except ValueError as exc:
            self._report(False, f"trajectory rejected, nothing was sent: {exc}")
            return

        with self._seq_lock:
            self._trajectory_seq += 1
            seq = self._trajectory_seq

        def run() -> tuple[bool, str]:
            if self._trajectory_seq > seq:
                return False, "replaced by a newer trajectory before it started"
            self._running_seq = seq
            try:
                result = self.arm.execute(trajectory)
            except TrajectoryLimitError as exc:
                return False, str(exc)
            except _Preempted:
                self.arm.stop()
                return False, "replaced by a newer trajectory: stopped, holding position"
            finally:
                self._running_seq = None
            return result.success, result.message

        try:
            self._report(*self._call(run))
        except Exception as exc:
            self._report(False, f"execution failed: {exc}")

    def _report(self, success: bool, message: str) -> None:
        if success:
            self.get_logger().info(f"trajectory: {message}")
        else:
            self.get_logger().error(f"trajectory: {message}")
        self._result_pub.publish(String(data=json.dumps({"success": success, "message": message})))

    def _on_gripper(self, msg: Float64) -> None:
        width = float(msg.data)
        if not np.isfinite(width) or not 0.0 <= width <= 0.08:
            self.get_logger().error(
                f"gripper width must be in [0, 0.08] m, got {msg.data}; ignored"
            )
            return

        def run() -> float:
            if width >= self.arm.gripper_width():
                return self.arm.open_gripper(width)
            return self.arm.close_gripper(width, self.config.gripper_force)

        try:
            reached = float(self._call(run))
        except Exception as exc:
            self.get_logger().error(f"gripper command failed: {exc}")
            return
        self.get_logger().info(f"gripper at {reached * 1000:.1f} mm (asked {width * 1000:.1f})")
        self._gripper_result_pub.publish(String(data=json.dumps({"width": reached})))

    def _on_reset(self, request, response):
        try:
            if request.mesh:
                target = _mesh_spec(
                    request.mesh,
                    request.labels,
                    request.scale or 1.0,
                    request.mass,
                    request.friction,
                    request.name,
                    self.config.object_decomposition,
                )
            elif request.object in CATEGORIES:
                target = request.object
            else:
                raise ValueError(
                    f"unknown object {request.object!r}; choose one of {list(CATEGORIES)} "
                    "or give a mesh file"
                )
            clutter = [_clutter_entry(c, self.config.object_decomposition) for c in request.clutter]
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            return response
        pose = (request.x, request.y, request.yaw) if request.use_pose else None

        def run():
            self.world.reset_scene(target, pose, seed=int(request.seed), clutter=clutter)
            return [(o.name, self.world.object_pose(o)) for o in self.world.objects]

        try:
            placed = self._call(run)
        except Exception as exc:
            response.success, response.message = False, f"reset failed: {exc}"
            return response
        response.success = True
        names = [name for name, _ in placed]
        response.message = f"placed {', '.join(names)} (seed {request.seed})"
        response.object_pose = matrix_to_pose(placed[0][1])
        response.object_names = names
        response.object_poses = [matrix_to_pose(t) for _, t in placed]
        self._next_camera = 0.0  # publish the new scene right away
        return response

    def _on_ground_truth_affordance(self, request, response):
        """The object's points as the cameras see them, with the true affordance region as the
        mask, and the other objects' as obstacles: a stand-in for affordance_node that isolates
        the robot side from the model."""

        def run():
            world = self.world
            obj = None
            if request.object_name:
                obj = world.find_object(request.object_name)
                if obj is None:
                    names = [o.name for o in world.objects]
                    raise ValueError(f"no object {request.object_name!r} in the scene {names}")
            obj = obj or world.find_object(request.query) or world.object
            others = [o for o in world.objects if o is not obj]
            points, *around = world.object_clouds([obj, *others])
            obstacles = np.concatenate(around) if around else np.zeros((0, 3), np.float32)
            return points, world.affordance_mask(points, obj=obj), obstacles

        try:
            points, mask, obstacles = self._call(run)
        except Exception as exc:
            response.success, response.message = False, f"ground truth failed: {exc}"
            return response
        step = max(1, len(points) // 3000)
        points, mask = points[::step].astype(np.float32), mask[::step]
        response.success = len(points) > 0
        response.message = f"ground truth: {int(mask.sum())} of {len(points)} points"
        response.threshold = 0.5
        response.num_masked = int(mask.sum())
        response.cloud = create_cloud(
            points,
            fields={"affordance": mask.astype(np.float32), "mask": mask.astype(np.uint8)},
            frame_id="panda_link0",
            stamp=self.get_clock().now().to_msg(),
        )
        response.obstacles = create_cloud(
            obstacles.astype(np.float32), frame_id="panda_link0", stamp=response.cloud.header.stamp
        )
        return response

    def close(self) -> None:
        self.sim.stop()


def _mesh_spec(
    mesh: str,
    labels: str,
    scale: float,
    mass: float,
    friction: float,
    name: str,
    decomposition: str,
) -> MeshObjectSpec:
    """A user's object from node parameters or a reset request (errors: ``ValueError``)."""
    return MeshObjectSpec(
        mesh=mesh,
        labels=labels,
        scale=float(scale),
        mass=float(mass),
        lateral_friction=float(friction),
        name=name,
        decomposition=decomposition,
    )


def _clutter_entry(entry: str, decomposition: str) -> str | MeshObjectSpec:
    """A clutter object: a category name, or a mesh / region-definition file."""
    if entry in CATEGORIES:
        return entry
    if "." in entry or "/" in entry:
        return MeshObjectSpec(entry, decomposition=decomposition)
    raise ValueError(
        f"unknown clutter object {entry!r}; give a category {list(CATEGORIES)} or a file"
    )


def main(args: list[str] | None = None) -> None:
    run_node(SimNode, "sim_node", threads=3, args=args)


if __name__ == "__main__":
    main()
