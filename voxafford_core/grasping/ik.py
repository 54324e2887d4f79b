"""Pinocchio kinematics of the Franka Panda: forward kinematics and damped least-squares IK.

The model is the Panda URDF shipped with ``pybullet_data`` (the one the simulation loads), so
FK here matches PyBullet's link frames. The fingers are locked, leaving the 7-DoF arm, and the
joint range is Franka's published limits (tighter than the URDF's) less a small margin.
All poses are in the base frame ``panda_link0``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from voxafford_core.config import check_positive, check_range, param
from voxafford_core.grasping.trajectory import FRANKA_Q_LOWER, FRANKA_Q_UPPER
from voxafford_core.robot import PANDA_JOINT_NAMES

# A comfortable "ready" pose, well inside every limit; used as the first IK seed after the
# caller's own seed.
PANDA_READY_Q: tuple[float, ...] = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


def default_panda_urdf() -> str:
    """Path of ``franka_panda/panda.urdf`` in ``pybullet_data`` (no network needed)."""
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} is missing; reinstall pybullet (it ships pybullet_data)")
    return path


@dataclass
class IKConfig:
    """Damped least-squares closed-loop IK on the SE(3) log error, with random restarts."""

    urdf_path: str = param("", description="Panda URDF; empty uses pybullet_data's panda.urdf")
    tip_frame: str = param("panda_grasptarget", description="Frame that IK places (the TCP)")
    max_iterations: int = param(300, description="CLIK iterations per attempt")
    restarts: int = param(10, description="Random restarts after the seeded attempts fail")
    position_tolerance: float = param(1e-4, description="Accepted position error (m)")
    rotation_tolerance: float = param(1e-3, description="Accepted rotation error (rad)")
    damping: float = param(1e-4, description="Damping of the least-squares step")
    step_size: float = param(1.0, description="Integration step of the CLIK update")
    max_step_rad: float = param(0.3, description="Largest joint change per iteration (rad)")
    limit_margin_rad: float = param(
        0.02, description="Margin kept from Franka's published joint limits (rad)"
    )
    seed: int = param(0, description="Seed of the random restarts (reproducible IK)")

    def __post_init__(self) -> None:
        check_range("IKConfig", "max_iterations", self.max_iterations, 1, 100_000)
        check_range("IKConfig", "restarts", self.restarts, 0, 1000)
        check_positive("IKConfig", "position_tolerance", self.position_tolerance)
        check_positive("IKConfig", "rotation_tolerance", self.rotation_tolerance)
        check_positive("IKConfig", "damping", self.damping)
        check_range("IKConfig", "step_size", self.step_size, 1e-3, 2.0)
        check_positive("IKConfig", "max_step_rad", self.max_step_rad)
        check_range("IKConfig", "limit_margin_rad", self.limit_margin_rad, 0.0, 0.2)


@dataclass
class IKResult:
    """IK outcome: ``q (7,)`` is the best configuration found even when ``success`` is False."""

    success: bool
    q: np.ndarray
    position_error: float
    rotation_error: float
    iterations: int
    attempts: int
    message: str


class PandaKinematics:
    """FK and IK for the 7-DoF Panda arm (fingers locked) in the base frame."""

    def __init__(self, config: IKConfig | None = None) -> None:
        self.config = config or IKConfig()
        urdf = self.config.urdf_path or default_panda_urdf()
        full = pin.buildModelFromUrdf(urdf)
        locked = [full.getJointId(n) for n in full.names if "finger" in n]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        self.data = self.model.createData()
        names = tuple(self.model.names[i] for i in range(1, self.model.njoints))
        if names != PANDA_JOINT_NAMES:
            raise ValueError(f"{urdf} has arm joints {names}; expected {PANDA_JOINT_NAMES}")
        if not self.model.existFrame(self.config.tip_frame):
            raise ValueError(f"{urdf} has no frame {self.config.tip_frame!r}")
        self.tip_id = self.model.getFrameId(self.config.tip_frame)
        m = self.config.limit_margin_rad
        self.q_lower = np.asarray(FRANKA_Q_LOWER) + m
        self.q_upper = np.asarray(FRANKA_Q_UPPER) - m
        self._rng = np.random.default_rng(self.config.seed)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return PANDA_JOINT_NAMES

    def fk(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """Pose ``(4, 4)`` of ``frame`` (default: the TCP) in the base frame for ``q (7,)``."""
        fid = self.tip_id if frame is None else self.model.getFrameId(frame)
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[fid].homogeneous.copy()

    def within_limits(self, q: np.ndarray) -> bool:
        return bool(np.all(q >= self.q_lower - 1e-9) and np.all(q <= self.q_upper + 1e-9))

    def solve(self, target: np.ndarray, seeds: list[np.ndarray] | None = None) -> IKResult:
        """Configuration placing the TCP at ``target (4, 4)``.

        Tries each seed, then :data:`PANDA_READY_Q`, then ``restarts`` random configurations;
        the first converged solution inside the joint limits wins. ``success`` is False and
        ``message`` says why when none converged.
        """
        target = np.asarray(target, dtype=float)
        if target.shape != (4, 4) or not np.all(np.isfinite(target)):
            raise ValueError(f"IK target must be a finite (4, 4) pose, got shape {target.shape}")
        goal = pin.SE3(target[:3, :3], target[:3, 3])
        tries = [
            np.clip(np.asarray(s, dtype=float), self.q_lower, self.q_upper) for s in seeds or []
        ]
        tries.append(np.asarray(PANDA_READY_Q))
        tries += [
            self._rng.uniform(self.q_lower, self.q_upper) for _ in range(self.config.restarts)
        ]
        best: IKResult | None = None
        total = 0
        for attempt, q0 in enumerate(tries, start=1):
            q, pos_err, rot_err, iters = self._clik(goal, q0)
            total += iters
            ok = (
                pos_err <= self.config.position_tolerance
                and rot_err <= self.config.rotation_tolerance
                and self.within_limits(q)
            )
            if ok:
                return IKResult(True, q, pos_err, rot_err, total, attempt, "converged")
            if (
                best is None
                or pos_err + 0.1 * rot_err < best.position_error + 0.1 * best.rotation_error
            ):
                best = IKResult(False, q, pos_err, rot_err, total, attempt, "")
        assert best is not None
        best.attempts = len(tries)
        best.message = (
            f"IK did not converge after {len(tries)} attempts: best position error "
            f"{best.position_error * 1000:.1f} mm, rotation error "
            f"{np.degrees(best.rotation_error):.2f} deg; the pose is probably outside the arm's "
            "reach or joint limits"
        )
        return best

    def _clik(self, goal: pin.SE3, q0: np.ndarray) -> tuple[np.ndarray, float, float, int]:
        cfg = self.config
        q = q0.copy()
        eye = np.eye(6)
        err = np.zeros(6)
        for it in range(1, cfg.max_iterations + 1):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[self.tip_id]
            # Error expressed in the TCP frame; log6 of current^-1 * goal.
            delta = current.actInv(goal)
            err = pin.log6(delta).vector
            if (
                np.linalg.norm(err[:3]) <= cfg.position_tolerance
                and np.linalg.norm(err[3:]) <= cfg.rotation_tolerance
            ):
                return q, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:])), it
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.tip_id, pin.LOCAL)
            jac = pin.Jlog6(delta.inverse()) @ jac
            dq = jac.T @ np.linalg.solve(jac @ jac.T + cfg.damping * eye, err)
            step = np.abs(dq).max()
            if step > cfg.max_step_rad:
                dq *= cfg.max_step_rad / step
            q = np.clip(
                pin.integrate(self.model, q, cfg.step_size * dq), self.q_lower, self.q_upper
            )
        pin.framesForwardKinematics(self.model, self.data, q)
        err = pin.log6(self.data.oMf[self.tip_id].actInv(goal)).vector
        return q, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:])), cfg.max_iterations
