"""CameraInfo, JointState, JointTrajectory, Pose/Transform and time adapters (no rclpy.init)."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Pose, Quaternion, Transform
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from msg_adapters.camera_info import (
    CameraIntrinsics,
    camera_info_to_intrinsics,
    intrinsics_to_camera_info,
)
from msg_adapters.geometry import (
    matrix_to_pose,
    matrix_to_transform,
    pose_to_matrix,
    transform_to_matrix,
)
from msg_adapters.joints import (
    arrays_to_joint_state,
    arrays_to_joint_trajectory,
    joint_state_to_arrays,
    joint_trajectory_to_arrays,
)
from msg_adapters.time import duration_to_seconds, ns_to_stamp, seconds_to_duration, stamp_to_ns
from voxafford_core.geometry import invert, quaternion_to_matrix
from voxafford_core.robot import PANDA_JOINT_NAMES


def _random_transform(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(q)
    m[:3, 3] = rng.normal(size=3)
    return m


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_pose_and_transform_round_trip(seed: int) -> None:
    m = _random_transform(np.random.default_rng(seed))
    np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(m)), m, atol=1e-9)
    np.testing.assert_allclose(transform_to_matrix(matrix_to_transform(m)), m, atol=1e-9)
    np.testing.assert_allclose(invert(m) @ m, np.eye(4), atol=1e-9)


def test_known_quaternion() -> None:
    # 90 degrees about z maps x to y.
    pose = Pose(orientation=Quaternion(x=0.0, y=0.0, z=np.sqrt(0.5), w=np.sqrt(0.5)))
    pose.position.x = 1.0
    m = pose_to_matrix(pose)
    np.testing.assert_allclose(m[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], [1, 0, 0])


def test_bad_rotations_are_rejected() -> None:
    with pytest.raises(ValueError, match="zero norm"):
        transform_to_matrix(Transform(rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="not orthonormal"):
        matrix_to_pose(bad)
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="det"):
        matrix_to_pose(mirror)


def test_camera_info_round_trip() -> None:
    k = np.array([[504.0, 0, 320.5], [0, 503.0, 288.0], [0, 0, 1]])
    intr = CameraIntrinsics(width=640, height=576, K=k, D=np.zeros(5))
    msg = intrinsics_to_camera_info(intr)
    assert msg.p[0] == 504.0 and msg.p[3] == 0.0 and len(msg.r) == 9
    back = camera_info_to_intrinsics(msg)
    np.testing.assert_array_equal(back.K, k)
    assert (back.width, back.height, back.fx, back.cy) == (640, 576, 504.0, 288.0)


def test_uncalibrated_camera_info_is_rejected() -> None:
    with pytest.raises(ValueError, match="not calibrated"):
        camera_info_to_intrinsics(CameraInfo(width=640, height=480))
    with pytest.raises(ValueError, match="focal lengths"):
        CameraIntrinsics(width=10, height=10, K=np.diag([0.0, 1.0, 1.0]))


def test_joint_state_reorders_and_reports_missing() -> None:
    msg = JointState(name=["b", "a", "c"], position=[2.0, 1.0, 3.0], velocity=[0.2, 0.1, 0.3])
    arr = joint_state_to_arrays(msg, ["a", "b"])
    np.testing.assert_array_equal(arr.positions, [1.0, 2.0])
    np.testing.assert_array_equal(arr.velocities, [0.1, 0.2])
    assert arr.efforts.size == 0
    with pytest.raises(ValueError, match=r"lacks joints \['d'\]"):
        joint_state_to_arrays(msg, ["a", "d"])
    with pytest.raises(ValueError, match="3 names but 2 position"):
        joint_state_to_arrays(JointState(name=["a", "b", "c"], position=[1.0, 2.0]))
    back = joint_state_to_arrays(arrays_to_joint_state(["a", "b"], np.array([1.0, 2.0])))
    np.testing.assert_array_equal(back.positions, [1.0, 2.0])


def test_trajectory_round_trip() -> None:
    rng = np.random.default_rng(0)
    times = np.array([0.0, 0.1, 0.25, 1.5])
    pos, vel = rng.normal(size=(4, 7)), rng.normal(size=(4, 7))
    names = list(PANDA_JOINT_NAMES)
    msg = arrays_to_joint_trajectory(names, times, pos, vel)
    assert msg.points[2].time_from_start == Duration(sec=0, nanosec=250_000_000)
    arr = joint_trajectory_to_arrays(msg)
    assert arr.joint_names == tuple(names)
    np.testing.assert_allclose(arr.times, times)
    np.testing.assert_array_equal(arr.positions, pos)
    np.testing.assert_array_equal(arr.velocities, vel)
    assert arr.accelerations is None


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([], "no points"),
        ([([0.0], 0.0), ([0.0], 0.0)], "strictly increase"),
        ([([0.0, 1.0], 0.1)], "needs 1 positions"),
        ([([float("nan")], 0.1)], "NaN"),
    ],
)
def test_malformed_trajectories(points, message: str) -> None:
    msg = JointTrajectory(joint_names=["j"])
    for positions, t in points:
        msg.points.append(
            JointTrajectoryPoint(positions=positions, time_from_start=seconds_to_duration(t))
        )
    with pytest.raises(ValueError, match=message):
        joint_trajectory_to_arrays(msg)


def test_time_conversions() -> None:
    assert stamp_to_ns(Time(sec=3, nanosec=5)) == 3_000_000_005
    assert ns_to_stamp(3_000_000_005) == Time(sec=3, nanosec=5)
    assert duration_to_seconds(seconds_to_duration(1.25)) == 1.25
    with pytest.raises(ValueError, match="negative"):
        ns_to_stamp(-1)
