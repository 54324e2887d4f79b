"""~/plan_grasps on a real scene: sim_node's mug (PyBullet DIRECT) with its true handle region
as the detection (sim_node's ~/ground_truth_affordance answers like detect_affordance), real
Pinocchio IK and Ruckig trajectories in grasp_node, over DDS. Ranked grasps come back with their
checks, and nothing moves."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from msg_adapters.geometry import pose_to_matrix
from msg_adapters.joints import joint_state_to_arrays
from msg_adapters.point_cloud2 import cloud_to_xyz, read_field
from voxafford_core.grasping.ik import PandaKinematics
from voxafford_core.grasping.pick import grasp_on_region
from voxafford_core.grasping.trajectory import FRANKA_Q_LOWER, FRANKA_Q_UPPER
from voxafford_core.robot import PANDA_JOINT_NAMES
from voxafford_interfaces.srv import DetectAffordance, PlanGrasps
from voxafford_ros.grasp_node import GraspNode
from voxafford_ros.sim_node import GRASP_NODE_PARAMETERS, SimNode

SIM_GRASP_PARAMETERS = [Parameter(k, value=v) for k, v in GRASP_NODE_PARAMETERS.items()]

QUERY = "grasp the mug by its handle"
TRUTH = "/sim_node/ground_truth_affordance"


@pytest.fixture
def scene(ros_context, tmp_path, wait_until):
    import rclpy

    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("camera_scale", value=0.25),
            Parameter("real_time_factor", value=1.0),  # idle between requests
            Parameter("calibration_file", value=str(tmp_path / "cameras.yaml")),
            Parameter("world.renderer", value="tiny"),
            Parameter("seed", value=3),
        ],
    )
    grasp = GraspNode(
        context=ros_context,
        parameter_overrides=[Parameter("detect_service", value=TRUTH), *SIM_GRASP_PARAMETERS],
    )
    client = rclpy.create_node("plan_client", context=ros_context)
    states: list[JointState] = []
    client.create_subscription(JointState, "/joint_states", states.append, 10)
    executor = MultiThreadedExecutor(num_threads=6, context=ros_context)
    for node in (sim, grasp, client):
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    plan = client.create_client(PlanGrasps, "/grasp_node/plan_grasps")
    truth = client.create_client(DetectAffordance, TRUTH)
    assert plan.wait_for_service(timeout_sec=20) and truth.wait_for_service(timeout_sec=20)
    assert wait_until(lambda: len(states) > 0, timeout_s=20)

    def call(client_, request, timeout_s: float = 300.0):
        future = client_.call_async(request)
        assert wait_until(future.done, timeout_s=timeout_s), f"no answer from {client_.srv_name}"
        return future.result()

    def arm_q() -> np.ndarray:
        return joint_state_to_arrays(states[-1], PANDA_JOINT_NAMES).positions

    yield call, plan, truth, arm_q
    executor.shutdown(timeout_sec=5)
    sim.close()
    for node in (sim, grasp, client):
        node.destroy_node()


@pytest.mark.slow
def test_ranked_grasps_on_the_mug_handle(scene) -> None:
    call, plan, truth, arm_q = scene
    q_before = arm_q()
    by_query = call(plan, PlanGrasps.Request(query=QUERY, count=4))
    assert by_query.success, by_query.message
    assert len(by_query.grasps) == 4 and by_query.num_candidates >= 4
    assert {t.stage for t in by_query.timings} == {"detect", "plan", "total"}
    scores = [g.score for g in by_query.grasps]
    assert scores == sorted(scores, reverse=True)

    region = call(truth, DetectAffordance.Request(query=QUERY))
    points = cloud_to_xyz(region.cloud, copy=True)
    mask = read_field(region.cloud, "mask").astype(bool)
    kinematics = PandaKinematics()
    feasible = [g for g in by_query.grasps if g.ik_ok and g.limits_ok]
    assert feasible, [g.message for g in by_query.grasps]
    for g in by_query.grasps:
        assert g.pose.header.frame_id == "panda_link0"
        assert 0.0 < g.width <= 0.08
        pose = pose_to_matrix(g.pose.pose)
        # Each grasp is on the handle: most object points at both finger contacts are handle.
        on_region, frac_a, frac_b = grasp_on_region(pose, g.width, points, mask)
        assert on_region, (frac_a, frac_b)
        if g.ik_ok:
            # The returned joints put the TCP on the grasp pose (Pinocchio FK), within limits.
            q = np.asarray(g.joint_positions)
            assert q.shape == (7,)
            assert np.all(q >= FRANKA_Q_LOWER) and np.all(q <= FRANKA_Q_UPPER)
            reached = kinematics.fk(q)
            assert np.linalg.norm(reached[:3, 3] - pose[:3, 3]) < 1e-3
            assert np.abs(reached[:3, :3] - pose[:3, :3]).max() < 1e-2
        else:
            assert not g.limits_ok and not g.joint_positions and g.message
    # The region given as a cloud: grasps on it, and the same cloud ranks the same way again.
    by_cloud = call(plan, PlanGrasps.Request(cloud=region.cloud, count=4))
    assert by_cloud.success, by_cloud.message
    assert {t.stage for t in by_cloud.timings} == {"plan", "total"}
    assert any(g.ik_ok and g.limits_ok for g in by_cloud.grasps)
    for g in by_cloud.grasps:
        assert grasp_on_region(pose_to_matrix(g.pose.pose), g.width, points, mask)[0]
    again = call(plan, PlanGrasps.Request(cloud=region.cloud, count=4))
    assert [g.score for g in again.grasps] == [g.score for g in by_cloud.grasps]
    # Nothing was executed: the arm stands where it stood.
    time.sleep(0.5)
    assert np.abs(arm_q() - q_before).max() < 1e-3
