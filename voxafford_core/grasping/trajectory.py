"""Joint trajectories for the Franka arm: Ruckig time-optimal segments and a limit checker.

A :class:`JointTrajectoryData` is the plain form every consumer shares: ``times (T,)``,
``positions (T, 7)``, ``velocities (T, 7)`` and optionally ``accelerations (T, 7)``. The ROS
adapter converts it from/to ``trajectory_msgs/JointTrajectory``; the simulated arm and a real
driver execute it only after :func:`check_limits` accepted it.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from voxafford_core.config import check_positive, check_range, param
from voxafford_core.robot import PANDA_JOINT_NAMES

# Franka's published joint limits (FR3/Panda datasheet); the pybullet_data URDF's are looser.
FRANKA_Q_LOWER: tuple[float, ...] = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
FRANKA_Q_UPPER: tuple[float, ...] = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
FRANKA_V_MAX: tuple[float, ...] = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
FRANKA_A_MAX: tuple[float, ...] = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
FRANKA_J_MAX: tuple[float, ...] = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)


class TrajectoryLimitError(RuntimeError):
    """A trajectory violates the joint limits, or is malformed; it must not be sent."""


class TrajectoryGenerationError(RuntimeError):
    """Ruckig could not compute a trajectory for the requested waypoints."""


@dataclass
class JointLimitsConfig:
    """Hard joint limits of the arm, checked before any trajectory is sent."""

    q_lower: tuple[float, ...] = param(
        FRANKA_Q_LOWER, description="Joint position lower limits (rad)"
    )
    q_upper: tuple[float, ...] = param(
        FRANKA_Q_UPPER, description="Joint position upper limits (rad)"
    )
    v_max: tuple[float, ...] = param(FRANKA_V_MAX, description="Joint velocity limits (rad/s)")
    a_max: tuple[float, ...] = param(
        FRANKA_A_MAX, description="Joint acceleration limits (rad/s^2)"
    )
    j_max: tuple[float, ...] = param(FRANKA_J_MAX, description="Joint jerk limits (rad/s^3)")

    def __post_init__(self) -> None:
        names = ("q_lower", "q_upper", "v_max", "a_max", "j_max")
        n = len(self.q_lower)
        for name in names:
            value = tuple(float(v) for v in getattr(self, name))
            setattr(self, name, value)
            if len(value) != n or n == 0:
                raise ValueError(
                    f"JointLimitsConfig.{name} has {len(value)} entries; every limit needs one "
                    f"entry per joint ({n})"
                )
        for name in ("v_max", "a_max", "j_max"):
            if min(getattr(self, name)) <= 0:
                raise ValueError(f"JointLimitsConfig.{name} must be > 0 for every joint")
        if any(lo >= hi for lo, hi in zip(self.q_lower, self.q_upper)):
            raise ValueError("JointLimitsConfig.q_lower must be below q_upper for every joint")

    @property
    def dof(self) -> int:
        return len(self.q_lower)


@dataclass
class TrajectoryConfig:
    """Ruckig trajectory generation: safety scaling of Franka's limits and sampling rate."""

    limits: JointLimitsConfig = param(description="Hard joint limits", factory=JointLimitsConfig)
    velocity_scale: float = param(0.4, description="Fraction of the velocity limit Ruckig may use")
    acceleration_scale: float = param(
        0.3, description="Fraction of the acceleration limit Ruckig may use"
    )
    jerk_scale: float = param(0.3, description="Fraction of the jerk limit Ruckig may use")
    sample_rate_hz: float = param(250.0, description="Sampling rate of generated trajectories (Hz)")
    max_sample_gap_s: float = param(
        0.05, description="Largest time between samples a checked trajectory may have (s)"
    )
    start_tolerance_rad: float = param(
        0.02, description="Largest distance of a trajectory's first point from the arm's state"
    )

    def __post_init__(self) -> None:
        for name in ("velocity_scale", "acceleration_scale", "jerk_scale"):
            check_range("TrajectoryConfig", name, getattr(self, name), 1e-3, 1.0)
        check_range("TrajectoryConfig", "sample_rate_hz", self.sample_rate_hz, 10.0, 5000.0)
        check_positive("TrajectoryConfig", "max_sample_gap_s", self.max_sample_gap_s)
        check_positive("TrajectoryConfig", "start_tolerance_rad", self.start_tolerance_rad)


@dataclass
class JointTrajectoryData:
    """A sampled joint trajectory.

    ``times (T,)`` seconds from the start (strictly increasing, ``times[0] == 0`` by
    convention), ``positions (T, D)`` rad, ``velocities (T, D)`` rad/s, ``accelerations``
    ``(T, D)`` rad/s^2 or None.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray | None = None
    joint_names: tuple[str, ...] = PANDA_JOINT_NAMES

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.velocities = np.asarray(self.velocities, dtype=np.float64)
        t = self.times.shape[0]
        d = len(self.joint_names)
        for name in ("positions", "velocities"):
            arr = getattr(self, name)
            if arr.shape != (t, d):
                raise ValueError(
                    f"JointTrajectoryData.{name} has shape {arr.shape}; expected ({t}, {d})"
                )
        if self.accelerations is not None:
            self.accelerations = np.asarray(self.accelerations, dtype=np.float64)
            if self.accelerations.shape != (t, d):
                raise ValueError(
                    f"JointTrajectoryData.accelerations has shape {self.accelerations.shape}; "
                    f"expected ({t}, {d})"
                )
        if t == 0:
            raise ValueError("JointTrajectoryData needs at least one point")

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity ``(D,), (D,)`` at time ``t``, cubic Hermite between samples."""
        times = self.times
        if t <= times[0]:
            return self.positions[0].copy(), self.velocities[0].copy()
        if t >= times[-1]:
            return self.positions[-1].copy(), self.velocities[-1].copy()
        k = int(np.searchsorted(times, t, side="right") - 1)
        h = times[k + 1] - times[k]
        s = (t - times[k]) / h
        p0, p1 = self.positions[k], self.positions[k + 1]
        v0, v1 = self.velocities[k] * h, self.velocities[k + 1] * h
        h00, h10, h01, h11 = (
            2 * s**3 - 3 * s**2 + 1,
            s**3 - 2 * s**2 + s,
            -2 * s**3 + 3 * s**2,
            s**3 - s**2,
        )
        q = h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1
        dh00, dh10, dh01, dh11 = (
            6 * s**2 - 6 * s,
            3 * s**2 - 4 * s + 1,
            -6 * s**2 + 6 * s,
            3 * s**2 - 2 * s,
        )
        v = (dh00 * p0 + dh10 * v0 + dh01 * p1 + dh11 * v1) / h
        return q, v

    @staticmethod
    def concatenate(parts: list[JointTrajectoryData]) -> JointTrajectoryData:
        """Join segments end to start; each segment's first point repeats the previous last."""
        if not parts:
            raise ValueError("concatenate needs at least one trajectory")
        times, pos, vel, acc = (
            [parts[0].times - parts[0].times[0]],
            [parts[0].positions],
            [parts[0].velocities],
            [parts[0].accelerations],
        )
        offset = float(times[0][-1])
        for part in parts[1:]:
            times.append(part.times[1:] - part.times[0] + offset)
            pos.append(part.positions[1:])
            vel.append(part.velocities[1:])
            acc.append(None if part.accelerations is None else part.accelerations[1:])
            offset = float(times[-1][-1]) if len(times[-1]) else offset
        accelerations = None if any(a is None for a in acc) else np.concatenate(acc)
        return JointTrajectoryData(
            np.concatenate(times),
            np.concatenate(pos),
            np.concatenate(vel),
            accelerations,
            parts[0].joint_names,
        )


@dataclass
class LimitCheck:
    """Outcome of :func:`check_limits`: ``ok`` and, when not, every violation in words."""

    ok: bool
    violations: list[str] = dataclasses.field(default_factory=list)

    @property
    def message(self) -> str:
        return "within limits" if self.ok else "; ".join(self.violations)


def check_limits(
    trajectory: JointTrajectoryData,
    limits: JointLimitsConfig | None = None,
    max_sample_gap_s: float = 0.05,
    tolerance: float = 1e-6,
) -> LimitCheck:
    """Validate a trajectory against hard position, velocity, acceleration and jerk limits.

    Velocities are checked both as given and as finite differences of the positions (the mean
    velocity over a sample interval cannot exceed the peak), so a trajectory whose positions
    jump cannot hide behind small velocity fields; likewise accelerations from velocity
    differences, and jerk from acceleration differences when accelerations are given.
    """
    limits = limits or JointLimitsConfig()
    names = trajectory.joint_names
    if len(names) != limits.dof:
        return LimitCheck(False, [f"trajectory has {len(names)} joints, the limits {limits.dof}"])
    violations: list[str] = []
    t, q, v = trajectory.times, trajectory.positions, trajectory.velocities
    arrays = [q, v] + ([trajectory.accelerations] if trajectory.accelerations is not None else [])
    if not all(np.all(np.isfinite(a)) for a in [t, *arrays]):
        return LimitCheck(False, ["trajectory contains NaN or infinite values"])
    dt = np.diff(t)
    if np.any(dt <= 0):
        return LimitCheck(False, ["trajectory times are not strictly increasing"])
    if dt.size and dt.max() > max_sample_gap_s + 1e-9:
        violations.append(
            f"samples {dt.max():.3f} s apart exceed the allowed gap of {max_sample_gap_s:.3f} s"
        )
    lo, hi = np.asarray(limits.q_lower), np.asarray(limits.q_upper)
    vmax, amax, jmax = (np.asarray(x) for x in (limits.v_max, limits.a_max, limits.j_max))

    def report(kind: str, values: np.ndarray, bound: np.ndarray, unit: str) -> None:
        ratio = np.abs(values) / bound
        if ratio.size and ratio.max() > 1.0 + tolerance:
            k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
            violations.append(
                f"{kind} of {names[j]} reaches {abs(values[k, j]):.4f} {unit} "
                f"({ratio.max() * 100:.0f} % of the limit {bound[j]:.4f}) "
                f"at t = {t[min(k, len(t) - 1)]:.3f} s"
            )

    below, above = q < lo - tolerance, q > hi + tolerance
    if below.any() or above.any():
        k, j = np.argwhere(below | above)[0]
        violations.append(
            f"position of {names[j]} is {q[k, j]:.4f} rad at t = {t[k]:.3f} s, outside "
            f"[{lo[j]:.4f}, {hi[j]:.4f}]"
        )
    report("velocity", v, vmax, "rad/s")
    if dt.size:
        report("mean velocity between samples", np.diff(q, axis=0) / dt[:, None], vmax, "rad/s")
        report("acceleration (from velocities)", np.diff(v, axis=0) / dt[:, None], amax, "rad/s^2")
    if trajectory.accelerations is not None:
        acc = trajectory.accelerations
        report("acceleration", acc, amax, "rad/s^2")
        if dt.size:
            report("jerk", np.diff(acc, axis=0) / dt[:, None], jmax, "rad/s^3")
    return LimitCheck(not violations, violations)


def assert_within_limits(
    trajectory: JointTrajectoryData, limits: JointLimitsConfig | None = None, **kwargs: float
) -> None:
    """Raise :class:`TrajectoryLimitError` naming every violation, or return silently."""
    result = check_limits(trajectory, limits, **kwargs)
    if not result.ok:
        raise TrajectoryLimitError(
            f"trajectory rejected, nothing was sent: {result.message}. Re-plan with lower "
            "velocity/acceleration scaling or waypoints inside the joint limits."
        )


def plan_segment(
    start: np.ndarray, goal: np.ndarray, config: TrajectoryConfig | None = None
) -> JointTrajectoryData:
    """A rest-to-rest Ruckig trajectory ``start (D,) -> goal (D,)``, phase-synchronised.

    Phase synchronisation makes the joint-space path a straight line, so a short Cartesian
    approach stays close to straight in task space too.
    """
    config = config or TrajectoryConfig()
    lim = config.limits
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    if start.shape != (lim.dof,) or goal.shape != (lim.dof,):
        raise ValueError(
            f"start and goal must have shape ({lim.dof},); got {start.shape}, {goal.shape}"
        )
    for name, q in (("start", start), ("goal", goal)):
        if np.any(q < np.asarray(lim.q_lower)) or np.any(q > np.asarray(lim.q_upper)):
            raise TrajectoryGenerationError(
                f"{name} configuration {np.round(q, 4).tolist()} is outside the joint limits"
            )
    inp = InputParameter(lim.dof)
    inp.current_position = start.tolist()
    inp.current_velocity = [0.0] * lim.dof
    inp.current_acceleration = [0.0] * lim.dof
    inp.target_position = goal.tolist()
    inp.target_velocity = [0.0] * lim.dof
    inp.target_acceleration = [0.0] * lim.dof
    inp.max_velocity = (np.asarray(lim.v_max) * config.velocity_scale).tolist()
    inp.max_acceleration = (np.asarray(lim.a_max) * config.acceleration_scale).tolist()
    inp.max_jerk = (np.asarray(lim.j_max) * config.jerk_scale).tolist()
    inp.synchronization = Synchronization.Phase
    otg = Ruckig(lim.dof)
    traj = Trajectory(lim.dof)
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        # Phase synchronisation can be infeasible for some inputs; time sync always exists.
        inp.synchronization = Synchronization.Time
        result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise TrajectoryGenerationError(f"Ruckig failed with {result} from {start} to {goal}")
    duration = float(traj.duration)
    n = max(2, int(np.ceil(duration * config.sample_rate_hz)) + 1)
    times = np.linspace(0.0, duration, n)
    pos, vel, acc = np.empty((n, lim.dof)), np.empty((n, lim.dof)), np.empty((n, lim.dof))
    for i, ti in enumerate(times):
        p, v, a = traj.at_time(float(ti))
        pos[i], vel[i], acc[i] = p, v, a
    # Exact endpoints; Ruckig's samples differ from them by rounding only.
    pos[0], pos[-1] = start, goal
    vel[0] = vel[-1] = 0.0
    return JointTrajectoryData(times, pos, vel, acc)


def plan_through(
    waypoints: list[np.ndarray], config: TrajectoryConfig | None = None
) -> JointTrajectoryData:
    """Rest-to-rest segments through ``waypoints`` (each ``(D,)``), joined into one trajectory."""
    if len(waypoints) < 2:
        raise ValueError("plan_through needs at least two waypoints")
    parts = [plan_segment(a, b, config) for a, b in itertools.pairwise(waypoints)]
    return JointTrajectoryData.concatenate(parts)
