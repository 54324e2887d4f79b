"""sim_node in process: real PyBullet behind real topics, services and a private context."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory

from msg_adapters.joints import arrays_to_joint_trajectory, joint_state_to_arrays
from msg_adapters.point_cloud2 import cloud_to_xyz, field_names, read_rgb
from voxafford_core.grasping.trajectory import TrajectoryConfig, plan_segment
from voxafford_core.perception.calibration import load_calibration
from voxafford_core.robot import PANDA_JOINT_NAMES
from voxafford_interfaces.srv import ResetScene
from voxafford_ros.sim_node import SimNode

ARM = PANDA_JOINT_NAMES


@pytest.fixture
def sim(ros_context, tmp_path):
    import rclpy

    node = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("camera_scale", value=0.25),
            Parameter("real_time_factor", value=0.0),
            Parameter("calibration_file", value=str(tmp_path / "cameras.yaml")),
            Parameter("world.renderer", value="tiny"),
        ],
    )
    probe = rclpy.create_node("sim_probe", context=ros_context)
    got: dict[str, list] = {"clouds": [], "info": [], "joints": [], "truth": [], "results": []}
    probe.create_subscription(
        PointCloud2, "/camera_1/points", got["clouds"].append, qos_profile_sensor_data
    )
    probe.create_subscription(
        CameraInfo, "/camera_1/camera_info", got["info"].append, qos_profile_sensor_data
    )
    probe.create_subscription(JointState, "/joint_states", got["joints"].append, 10)
    probe.create_subscription(
        String, "/sim_node/ground_truth", lambda m: got["truth"].append(json.loads(m.data)), 10
    )
    probe.create_subscription(
        String,
        "/sim_node/trajectory_result",
        lambda m: got["results"].append(json.loads(m.data)),
        10,
    )
    executor = MultiThreadedExecutor(num_threads=3, context=ros_context)
    executor.add_node(node)
    executor.add_node(probe)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield node, probe, got
    executor.shutdown(timeout_sec=5)
    node.close()
    node.destroy_node()
    probe.destroy_node()


def q_now(got) -> np.ndarray:
    return joint_state_to_arrays(got["joints"][-1], ARM).positions


def test_cameras_calibration_and_state(sim, tmp_path, wait_until) -> None:
    _, _, got = sim
    assert wait_until(lambda: got["clouds"] and got["info"] and got["joints"] and got["truth"])
    cloud = got["clouds"][-1]
    assert (cloud.height, cloud.width) == (144, 160)
    assert cloud.header.frame_id == "camera_1_optical_frame"
    assert got["info"][-1].k[0] == pytest.approx(504.0 / 4)
    calibration = load_calibration(tmp_path / "cameras.yaml")
    t = calibration.transform("camera_1_optical_frame")
    xyz = cloud_to_xyz(cloud, remove_nonfinite=True)
    base = xyz @ t[:3, :3].T + t[:3, 3]
    # Most of what the camera sees is the table top, z = 0 in the base frame.
    assert abs(np.median(base[:, 2])) < 0.01
    # publish_colour (default true): PCL's packed rgb after x, y, z, on every point of the grid.
    assert field_names(cloud) == ["x", "y", "z", "rgb"] and cloud.point_step == 16
    rgb = read_rgb(cloud)
    assert rgb.shape == (144 * 160, 3)
    on_table = np.abs(base[:, 2]) < 0.005
    finite = np.isfinite(cloud_to_xyz(cloud)).all(axis=1)
    # The table's wood (table.png, mean (211, 186, 154)), shaded: red over blue as in the texture.
    table_rgb = rgb[finite][on_table].astype(float).mean(axis=0)
    assert table_rgb[0] / table_rgb[2] == pytest.approx(211 / 154, rel=0.05)
    # Invalid (NaN) points keep their pixel's colour: none is zeroed.
    assert (~finite).any() and rgb[~finite].max(axis=1).min() > 50
    joints = got["joints"][-1]
    assert list(joints.name)[:7] == list(ARM) and len(joints.name) == 9
    truth = got["truth"][-1]
    assert truth["object"] == "mug" and not truth["held"] and not truth["lifted"]


def test_reset_scene(sim, wait_until) -> None:
    _, probe, got = sim
    client = probe.create_client(ResetScene, "/sim_node/reset_scene")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(
        ResetScene.Request(object="pan", use_pose=True, x=0.5, y=0.05, yaw=3.0)
    )
    assert wait_until(future.done)
    assert future.result().success, future.result().message
    assert abs(future.result().object_pose.position.x - 0.5) < 0.05
    assert wait_until(lambda: got["truth"] and got["truth"][-1]["object"] == "pan")
    future = client.call_async(ResetScene.Request(object="spaceship"))
    assert wait_until(future.done)
    assert not future.result().success and "unknown object" in future.result().message


def test_trajectory_and_gripper(sim, wait_until) -> None:
    _, probe, got = sim
    traj_pub = probe.create_publisher(
        JointTrajectory, "/joint_trajectory_controller/joint_trajectory", 10
    )
    grip_pub = probe.create_publisher(Float64, "/gripper/command", 10)
    assert wait_until(lambda: got["joints"] and traj_pub.get_subscription_count() > 0)
    start = q_now(got)
    goal = start + np.array([0.2, -0.1, 0.0, 0.1, 0.0, 0.1, 0.2])
    traj = plan_segment(start, goal, TrajectoryConfig())
    traj_pub.publish(arrays_to_joint_trajectory(ARM, traj.times, traj.positions, traj.velocities))
    assert wait_until(lambda: got["results"], 60)
    assert got["results"][-1]["success"], got["results"][-1]
    assert wait_until(lambda: np.abs(q_now(got) - goal).max() < 0.01, 10)

    # Over the velocity limit: refused before any motion.
    here = q_now(got)
    jump = here.copy()
    jump[0] += 1.0
    times = np.array([0.0, 0.05])
    traj_pub.publish(
        arrays_to_joint_trajectory(ARM, times, np.stack([here, jump]), np.zeros((2, 7)))
    )
    assert wait_until(lambda: len(got["results"]) >= 2, 30)
    assert not got["results"][-1]["success"]
    assert "nothing was sent" in got["results"][-1]["message"]
    time.sleep(0.3)
    assert np.abs(q_now(got) - here).max() < 0.01

    grip_pub.publish(Float64(data=0.02))
    assert wait_until(lambda: abs(got["truth"][-1]["gripper_width"] - 0.02) < 0.002, 30)


BOX_FACES = (
    (0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
    (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 0, 4), (3, 4, 7),
)  # fmt: skip


def test_reset_scene_with_a_mesh_and_clutter(sim, tmp_path, wait_until) -> None:
    from voxafford_interfaces.srv import DetectAffordance

    _, probe, got = sim
    mesh = tmp_path / "thing.obj"
    # A 4 x 4 x 6 cm block (the body) with a tab on +x (the handle).
    verts, faces = [], []
    for lo, hi, group in (
        ((-0.02, -0.02, 0.0), (0.02, 0.02, 0.06), "body"),
        ((0.02, -0.005, 0.02), (0.04, 0.005, 0.04), "handle"),
    ):
        base = len(verts)
        verts += [(x, y, z) for z in (lo[2], hi[2]) for y, x in (
            (lo[1], lo[0]), (lo[1], hi[0]), (hi[1], hi[0]), (hi[1], lo[0]))]  # fmt: skip
        faces.append(f"o {group}")
        for a, b, c in BOX_FACES:
            faces.append(f"f {base + a + 1} {base + b + 1} {base + c + 1}")
    mesh.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in verts) + "\n".join(faces) + "\n")
    labels = tmp_path / "thing.yaml"
    labels.write_text(
        "category: mug\nhandle_affordances: [grasp]\naffordances:\n  grasp:\n    - part: handle\n"
    )
    reset = probe.create_client(ResetScene, "/sim_node/reset_scene")
    truth_client = probe.create_client(DetectAffordance, "/sim_node/ground_truth_affordance")
    assert reset.wait_for_service(timeout_sec=10)

    def call(client, request):
        future = client.call_async(request)
        assert wait_until(future.done, timeout_s=120)
        return future.result()

    reply = call(
        reset,
        ResetScene.Request(
            mesh=str(mesh), labels=str(labels), name="jug", mass=0.1, clutter=["fruit"], seed=2
        ),
    )
    assert reply.success, reply.message
    assert list(reply.object_names) == ["jug", "fruit"] and len(reply.object_poses) == 2
    assert wait_until(lambda: got["truth"] and "objects" in got["truth"][-1])
    truth = got["truth"][-1]
    assert truth["object"] == "jug" and [o["name"] for o in truth["objects"]] == ["jug", "fruit"]
    assert truth["strict"] is False and truth["fingers_on_region"] == [0.0, 0.0]
    jug = call(truth_client, DetectAffordance.Request(query="pick up the jug by its handle"))
    fruit = call(truth_client, DetectAffordance.Request(query="grab it", object_name="fruit"))
    assert jug.success and fruit.success, (jug.message, fruit.message)
    jug_xyz = cloud_to_xyz(jug.cloud, copy=True)
    fruit_xyz = cloud_to_xyz(fruit.cloud, copy=True)
    assert 0 < jug.num_masked < 0.5 * len(jug_xyz)  # the tab only
    assert fruit.num_masked > 0.9 * len(fruit_xyz)  # a fruit anywhere
    assert np.linalg.norm(jug_xyz.mean(axis=0) - fruit_xyz.mean(axis=0)) > 0.04
    # Each one's obstacles are the other one, as the cameras see it.
    jug_obstacles = cloud_to_xyz(jug.obstacles, copy=True)
    assert len(jug_obstacles) > 0.8 * len(fruit_xyz)
    assert np.linalg.norm(jug_obstacles.mean(axis=0) - fruit_xyz.mean(axis=0)) < 0.01
    missing = call(truth_client, DetectAffordance.Request(query="x", object_name="teapot"))
    assert not missing.success and "no object 'teapot'" in missing.message
    bad = call(reset, ResetScene.Request(mesh=str(tmp_path / "none.obj")))
    assert not bad.success and "does not exist" in bad.message


def test_a_bad_object_mesh_leaves_the_table_empty(ros_context, tmp_path, wait_until) -> None:
    import rclpy

    # Also the clouds without colour (one node start for both: starting a node is slow).
    node = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("camera_scale", value=0.25),
            Parameter("real_time_factor", value=0.0),
            Parameter("calibration_file", value=str(tmp_path / "cameras.yaml")),
            Parameter("world.renderer", value="tiny"),
            Parameter("object_mesh", value=str(tmp_path / "missing.obj")),
            Parameter("publish_colour", value=False),
        ],
    )
    probe = rclpy.create_node("sim_probe", context=ros_context)
    clouds: list[PointCloud2] = []
    probe.create_subscription(
        PointCloud2, "/camera_0/points", clouds.append, qos_profile_sensor_data
    )
    executor = MultiThreadedExecutor(num_threads=2, context=ros_context)
    executor.add_node(probe)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        assert node.world.objects == [] and node.world.object is None
        assert "does not exist" in node._scene_error and "missing.obj" in node._scene_error
        assert wait_until(lambda: clouds)
        cloud = clouds[-1]
        assert field_names(cloud) == ["x", "y", "z"] and cloud.point_step == 12
        assert (cloud.height, cloud.width) == (144, 160)
    finally:
        executor.shutdown(timeout_sec=5)
        node.close()
        node.destroy_node()
        probe.destroy_node()
