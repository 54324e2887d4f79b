"""sensor_msgs/JointState and trajectory_msgs/JointTrajectory <-> numpy arrays."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from msg_adapters.time import duration_to_seconds, seconds_to_duration


@dataclass(frozen=True)
class JointStateArrays:
    """Joint states reordered to ``names``; each array is ``(J,)`` (empty if not published)."""

    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    efforts: np.ndarray


def joint_state_to_arrays(
    msg: JointState, joint_names: Sequence[str] | None = None
) -> JointStateArrays:
    """JointState -> arrays, reordered to ``joint_names`` (default: the message's order).

    Raises ``ValueError`` when a requested joint is missing or the array lengths disagree.
    """
    names = list(msg.name)
    n = len(names)
    for label, values in (
        ("position", msg.position),
        ("velocity", msg.velocity),
        ("effort", msg.effort),
    ):
        if len(values) not in (0, n):
            raise ValueError(f"JointState has {n} names but {len(values)} {label} values")
    wanted = list(joint_names) if joint_names is not None else names
    index = {name: i for i, name in enumerate(names)}
    missing = [name for name in wanted if name not in index]
    if missing:
        raise ValueError(f"JointState lacks joints {missing}; it has {names}")
    order = np.array([index[name] for name in wanted], dtype=np.int64)

    def pick(values: Sequence[float]) -> np.ndarray:
        arr = np.asarray(values, dtype=np.float64)
        return arr[order] if arr.size else np.zeros(0)

    return JointStateArrays(
        names=tuple(wanted),
        positions=pick(msg.position),
        velocities=pick(msg.velocity),
        efforts=pick(msg.effort),
    )


def arrays_to_joint_state(
    names: Sequence[str],
    positions: np.ndarray,
    velocities: np.ndarray | None = None,
    efforts: np.ndarray | None = None,
) -> JointState:
    n = len(names)
    msg = JointState()
    msg.name = list(names)
    for attr, values in (("position", positions), ("velocity", velocities), ("effort", efforts)):
        if values is None:
            continue
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
        if arr.size != n:
            raise ValueError(f"{n} joint names but {arr.size} {attr} values")
        setattr(msg, attr, arr.tolist())
    return msg


@dataclass(frozen=True)
class TrajectoryArrays:
    """A joint trajectory as arrays: ``times (T,)`` seconds from start, ``positions (T, J)``,
    ``velocities`` / ``accelerations`` ``(T, J)`` or ``None`` when the message has none."""

    joint_names: tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None
    accelerations: np.ndarray | None


def joint_trajectory_to_arrays(msg: JointTrajectory) -> TrajectoryArrays:
    """JointTrajectory -> :class:`TrajectoryArrays`.

    Raises ``ValueError`` for an empty trajectory, points of the wrong width, non-finite
    values, or times that do not strictly increase (joint_trajectory_controller rejects those).
    """
    names = tuple(msg.joint_names)
    j = len(names)
    if j == 0:
        raise ValueError("trajectory has no joint_names")
    if len(set(names)) != j:
        raise ValueError(f"trajectory has duplicate joint names: {list(names)}")
    if not msg.points:
        raise ValueError("trajectory has no points")
    t = len(msg.points)
    times = np.array([duration_to_seconds(p.time_from_start) for p in msg.points])
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"trajectory time_from_start must strictly increase, got {times.tolist()}")

    def stack(attr: str, required: bool) -> np.ndarray | None:
        rows = [getattr(p, attr) for p in msg.points]
        lengths = {len(r) for r in rows}
        if lengths == {0} and not required:
            return None
        if lengths != {j}:
            raise ValueError(
                f"every trajectory point needs {j} {attr} for joints {list(names)}; "
                f"got lengths {sorted(lengths)}"
            )
        arr = np.asarray(rows, dtype=np.float64).reshape(t, j)
        if not np.isfinite(arr).all():
            raise ValueError(f"trajectory {attr} contain NaN or inf")
        return arr

    return TrajectoryArrays(
        joint_names=names,
        times=times,
        positions=stack("positions", True),
        velocities=stack("velocities", False),
        accelerations=stack("accelerations", False),
    )


def arrays_to_joint_trajectory(
    joint_names: Sequence[str],
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
) -> JointTrajectory:
    """Arrays -> JointTrajectory (header stamp zero: "start now", as the controller reads it)."""
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    positions = np.asarray(positions, dtype=np.float64)
    t, j = times.size, len(joint_names)
    if positions.shape != (t, j):
        raise ValueError(
            f"positions must be ({t}, {j}) for {t} times and {j} joints, got {positions.shape}"
        )
    for label, arr in (("velocities", velocities), ("accelerations", accelerations)):
        if arr is not None and np.shape(arr) != (t, j):
            raise ValueError(f"{label} must be ({t}, {j}), got {np.shape(arr)}")
    msg = JointTrajectory()
    msg.joint_names = list(joint_names)
    for i in range(t):
        point = JointTrajectoryPoint()
        point.positions = positions[i].tolist()
        if velocities is not None:
            point.velocities = np.asarray(velocities[i], dtype=np.float64).tolist()
        if accelerations is not None:
            point.accelerations = np.asarray(accelerations[i], dtype=np.float64).tolist()
        point.time_from_start = seconds_to_duration(float(times[i]))
        msg.points.append(point)
    return msg
