"""Rigid-transform helpers shared by perception, grasping and the message adapters.

Quaternions are ``(x, y, z, w)`` as in ROS. Conversions validate their input: a zero
quaternion or a matrix whose rotation is not orthonormal raises ``ValueError``.
"""

from __future__ import annotations

import numpy as np

_ORTHONORMAL_TOL = 1e-4


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """``(4,)`` quaternion ``(x, y, z, w)`` -> ``(3, 3)`` rotation; normalises, rejects zero."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.isfinite(q).all():
        raise ValueError(f"quaternion must be 4 finite numbers (x, y, z, w), got {q}")
    norm = np.linalg.norm(q)
    if norm < 1e-9:
        raise ValueError("quaternion has zero norm; the identity is (0, 0, 0, 1)")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation -> ``(4,)`` unit quaternion ``(x, y, z, w)`` with ``w >= 0``."""
    r = np.asarray(rotation, dtype=np.float64)
    check_rotation(r)
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array(
            [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
        )
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = np.empty(4)
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
        q[3] = (r[k, j] - r[j, k]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def check_rotation(r: np.ndarray) -> None:
    if r.shape != (3, 3) or not np.isfinite(r).all():
        raise ValueError(f"rotation must be a finite (3, 3) matrix, got shape {r.shape}")
    err = np.abs(r @ r.T - np.eye(3)).max()
    if err > _ORTHONORMAL_TOL or np.linalg.det(r) < 0:
        raise ValueError(
            f"rotation is not orthonormal with det +1 (|R R^T - I| = {err:.2e}, "
            f"det = {np.linalg.det(r):.4f})"
        )


def check_homogeneous(matrix: np.ndarray) -> np.ndarray:
    """Validate a 4x4 rigid transform and return it as float64."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"transform must be (4, 4), got {m.shape}")
    if not np.allclose(m[3], [0, 0, 0, 1]):
        raise ValueError(f"last row of a rigid transform must be [0, 0, 0, 1], got {m[3]}")
    check_rotation(m[:3, :3])
    if not np.isfinite(m[:3, 3]).all():
        raise ValueError(f"translation must be finite, got {m[:3, 3]}")
    return m


def compose(translation: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Translation ``(3,)`` and quaternion ``(x, y, z, w)`` -> ``(4, 4)`` rigid transform."""
    t = np.asarray(translation, dtype=np.float64)
    if not np.isfinite(t).all():
        raise ValueError(f"translation must be finite, got {t}")
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(q)
    m[:3, 3] = t
    return m


def invert(matrix: np.ndarray) -> np.ndarray:
    """Inverse of a rigid ``(4, 4)`` transform (``R^T``, ``-R^T t``), exact and cheap."""
    m = np.asarray(matrix, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out
