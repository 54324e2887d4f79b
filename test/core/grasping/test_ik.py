"""Pinocchio FK matches PyBullet; IK converges within Franka's limits or fails clearly."""

import numpy as np
import pybullet as p
import pytest

from voxafford_core.grasping.ik import IKConfig, PandaKinematics, default_panda_urdf
from voxafford_core.grasping.trajectory import FRANKA_Q_LOWER, FRANKA_Q_UPPER


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics(IKConfig(seed=3))


def test_fk_matches_pybullet(kin):
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(default_panda_urdf(), useFixedBase=True, physicsClientId=client)
        rng = np.random.default_rng(0)
        for _ in range(10):
            q = rng.uniform(kin.q_lower, kin.q_upper)
            for j in range(7):
                p.resetJointState(robot, j, q[j], physicsClientId=client)
            for link, frame in ((11, "panda_grasptarget"), (8, "panda_hand")):
                state = p.getLinkState(
                    robot, link, computeForwardKinematics=True, physicsClientId=client
                )
                rot = np.asarray(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                t = kin.fk(q, frame)
                np.testing.assert_allclose(t[:3, 3], state[4], atol=1e-6)
                np.testing.assert_allclose(t[:3, :3], rot, atol=1e-6)
    finally:
        p.disconnect(client)


def test_ik_reaches_random_reachable_poses_within_franka_limits(kin):
    rng = np.random.default_rng(1)
    successes = 0
    for _ in range(20):
        target = kin.fk(rng.uniform(kin.q_lower, kin.q_upper))
        result = kin.solve(target)
        if result.success:
            successes += 1
            assert result.position_error <= 1e-4 and result.rotation_error <= 1e-3
            np.testing.assert_allclose(kin.fk(result.q)[:3, 3], target[:3, 3], atol=2e-4)
            assert np.all(result.q >= np.asarray(FRANKA_Q_LOWER)) and np.all(
                result.q <= np.asarray(FRANKA_Q_UPPER)
            )
    assert successes >= 19


def test_ik_top_down_grasp_from_seed_is_fast_and_close(kin):
    target = np.eye(4)
    target[:3, :3] = np.diag([1.0, -1.0, -1.0])
    target[:3, 3] = [0.5, 0.1, 0.05]
    result = kin.solve(target, seeds=[np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])])
    assert result.success and result.attempts == 1


def test_ik_unreachable_pose_fails_with_a_clear_message(kin):
    target = np.eye(4)
    target[:3, 3] = [1.5, 0.0, 0.5]
    result = kin.solve(target)
    assert not result.success
    assert result.attempts == kin.config.restarts + 1
    assert "did not converge" in result.message and "reach" in result.message
    assert result.position_error > 0.5


def test_ik_rejects_malformed_targets(kin):
    with pytest.raises(ValueError, match="finite"):
        kin.solve(np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="restarts"):
        IKConfig(restarts=-1)
