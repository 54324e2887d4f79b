"""geometry_msgs Pose / Transform <-> 4x4 homogeneous matrices (float64).

Quaternions are ``(x, y, z, w)``; the maths lives in :mod:`voxafford_core.geometry`.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Transform, Vector3

from voxafford_core.geometry import check_homogeneous, compose, matrix_to_quaternion


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """geometry_msgs/Pose -> ``(4, 4)`` float64."""
    p, o = pose.position, pose.orientation
    return compose(np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]))


def matrix_to_pose(matrix: np.ndarray) -> Pose:
    m = check_homogeneous(matrix)
    q = matrix_to_quaternion(m[:3, :3])
    return Pose(
        position=Point(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
        orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def transform_to_matrix(transform: Transform) -> np.ndarray:
    """geometry_msgs/Transform -> ``(4, 4)`` float64."""
    t, r = transform.translation, transform.rotation
    return compose(np.array([t.x, t.y, t.z]), np.array([r.x, r.y, r.z, r.w]))


def matrix_to_transform(matrix: np.ndarray) -> Transform:
    m = check_homogeneous(matrix)
    q = matrix_to_quaternion(m[:3, :3])
    return Transform(
        translation=Vector3(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
        rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )
