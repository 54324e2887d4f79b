"""Point clouds, a recording arm and a planned pick for the grasping tests."""

import numpy as np

from voxafford_core.grasping.arm import ArmInterface, ExecutionResult
from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.grasping.planner import GraspPlan
from voxafford_core.grasping.trajectory import TrajectoryConfig, plan_segment
from voxafford_core.robot import PANDA_JOINT_NAMES


def box_cloud(lo, hi, spacing=0.003, seed=0):
    """Points on the surface of an axis-aligned box, with 1 mm noise."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts = []
    for axis in range(3):
        for side in (lo[axis], hi[axis]):
            others = [a for a in range(3) if a != axis]
            g = np.meshgrid(
                *[np.arange(lo[a], hi[a] + 1e-9, spacing) for a in others], indexing="ij"
            )
            face = np.zeros((g[0].size, 3))
            face[:, others[0]], face[:, others[1]], face[:, axis] = g[0].ravel(), g[1].ravel(), side
            pts.append(face)
    pts = np.vstack(pts)
    return pts + rng.normal(scale=0.001, size=pts.shape)


Q0 = np.asarray(PANDA_READY_Q)
Q_GRASP = Q0 + np.array([0.2, 0.1, 0.0, 0.1, 0.0, -0.1, 0.0])
Q_LIFT = Q_GRASP + np.array([0.0, -0.1, 0.0, 0.1, 0.0, 0.0, 0.0])


class RecordingArm(ArmInterface):
    """Moves instantly to each trajectory's end and closes on a 2 cm object."""

    def __init__(self) -> None:
        super().__init__()
        self.q = Q0.copy()
        self.width = 0.08
        self.calls: list[str] = []

    @property
    def joint_names(self):
        return PANDA_JOINT_NAMES

    def joint_positions(self):
        return self.q.copy()

    def joint_velocities(self):
        return np.zeros(7)

    def _execute_checked(self, trajectory):
        self.calls.append("execute")
        self.q = trajectory.positions[-1].copy()
        return ExecutionResult(True, "done", trajectory.duration)

    def stop(self):
        self.calls.append("stop")

    def open_gripper(self, width=0.08):
        self.calls.append("open")
        self.width = width
        return width

    def close_gripper(self, width=0.0, force=40.0):
        self.calls.append("close")
        self.width = 0.02
        return self.width

    def gripper_width(self):
        return self.width


def simple_plan(**fields) -> GraspPlan:
    """A successful plan from Q0 to Q_GRASP, lifting to Q_LIFT; ``fields`` add to it."""
    cfg = TrajectoryConfig()
    return GraspPlan(
        True,
        "planned",
        stage="done",
        approach=plan_segment(Q0, Q_GRASP, cfg),
        lift=plan_segment(Q_GRASP, Q_LIFT, cfg),
        **fields,
    )
