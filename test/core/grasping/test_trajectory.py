"""Ruckig trajectories stay within Franka's limits; the checker catches every violation."""

import numpy as np
import pytest

from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.grasping.trajectory import (
    FRANKA_V_MAX,
    JointTrajectoryData,
    TrajectoryConfig,
    TrajectoryLimitError,
    assert_within_limits,
    check_limits,
    plan_segment,
    plan_through,
)

READY = np.asarray(PANDA_READY_Q)
GOAL = READY + np.array([0.6, 0.3, -0.4, 0.5, 0.7, -0.5, 1.0])


def test_segment_within_scaled_limits_and_exact_endpoints():
    cfg = TrajectoryConfig(velocity_scale=0.4, acceleration_scale=0.3, jerk_scale=0.3)
    traj = plan_segment(READY, GOAL, cfg)
    assert check_limits(traj).ok
    np.testing.assert_allclose(traj.positions[0], READY)
    np.testing.assert_allclose(traj.positions[-1], GOAL)
    assert np.abs(traj.velocities[[0, -1]]).max() == 0.0
    # Peak velocity uses at most the configured 40 % of Franka's limit.
    assert (np.abs(traj.velocities).max(axis=0) <= 0.4 * np.asarray(FRANKA_V_MAX) + 1e-6).all()
    # Sampled at the configured rate.
    assert np.diff(traj.times).max() <= 1 / cfg.sample_rate_hz + 1e-9


def test_phase_synchronised_segment_is_a_straight_joint_line():
    traj = plan_segment(READY, GOAL)
    s = (traj.positions - READY) @ (GOAL - READY) / np.sum((GOAL - READY) ** 2)
    line = READY + s[:, None] * (GOAL - READY)
    assert np.abs(traj.positions - line).max() < 1e-6


def test_through_waypoints_concatenates_and_stops_at_each():
    mid = READY + 0.3
    traj = plan_through([READY, mid, GOAL])
    k = int(np.argmin(np.abs(traj.positions - mid).sum(axis=1)))
    np.testing.assert_allclose(traj.positions[k], mid, atol=1e-9)
    assert np.abs(traj.velocities[k]).max() < 1e-9
    assert np.all(np.diff(traj.times) > 0)
    assert check_limits(traj).ok


def test_sample_matches_samples_and_interpolates():
    traj = plan_segment(READY, GOAL)
    q, v = traj.sample(traj.times[7])
    np.testing.assert_allclose(q, traj.positions[7], atol=1e-12)
    np.testing.assert_allclose(v, traj.velocities[7], atol=1e-12)
    q_mid, _ = traj.sample(0.5 * (traj.times[7] + traj.times[8]))
    assert np.all(np.minimum(traj.positions[7], traj.positions[8]) - 1e-9 <= q_mid)
    q_end, v_end = traj.sample(traj.duration + 1.0)
    np.testing.assert_allclose(q_end, GOAL)
    assert not v_end.any()


def _faster(traj: JointTrajectoryData, factor: float) -> JointTrajectoryData:
    acc = None if traj.accelerations is None else traj.accelerations * factor**2
    return JointTrajectoryData(traj.times / factor, traj.positions, traj.velocities * factor, acc)


def test_checker_catches_over_velocity():
    traj = _faster(
        plan_segment(
            READY,
            GOAL,
            TrajectoryConfig(velocity_scale=1.0, acceleration_scale=1.0, jerk_scale=1.0),
        ),
        2.0,
    )
    result = check_limits(traj)
    assert not result.ok
    assert "velocity" in result.message and "panda_joint" in result.message
    with pytest.raises(TrajectoryLimitError, match="nothing was sent"):
        assert_within_limits(traj)


def test_checker_catches_position_jump_hidden_behind_zero_velocities():
    traj = plan_segment(READY, GOAL)
    vel = np.zeros_like(traj.velocities)
    jump = JointTrajectoryData(traj.times[[0, -1]], traj.positions[[0, -1]], vel[[0, -1]])
    jump.times = np.array([0.0, 0.01])
    result = check_limits(jump)
    assert not result.ok and "mean velocity" in result.message


def test_checker_catches_positions_outside_limits_nan_and_time_order():
    traj = plan_segment(READY, GOAL)
    out = JointTrajectoryData(traj.times, traj.positions.copy(), traj.velocities)
    out.positions[:, 3] = 0.1  # joint 4 must stay below -0.0698
    assert "position of panda_joint4" in check_limits(out).message
    bad = JointTrajectoryData(traj.times, traj.positions.copy(), traj.velocities)
    bad.positions[3, 0] = np.nan
    assert "NaN" in check_limits(bad).message
    rev = JointTrajectoryData(traj.times[::-1].copy(), traj.positions, traj.velocities)
    assert "increasing" in check_limits(rev).message


def test_checker_catches_sparse_samples():
    traj = plan_segment(READY, GOAL)
    sparse = JointTrajectoryData(traj.times[::50], traj.positions[::50], traj.velocities[::50])
    assert "apart" in check_limits(sparse, max_sample_gap_s=0.05).message


def test_invalid_inputs_are_explained():
    with pytest.raises(ValueError, match="positions has shape"):
        JointTrajectoryData(np.zeros(3), np.zeros((3, 6)), np.zeros((3, 7)))
    with pytest.raises(ValueError, match="velocity_scale"):
        TrajectoryConfig(velocity_scale=1.5)
