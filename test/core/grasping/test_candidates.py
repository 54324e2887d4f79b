"""Grasp candidates: antipodal, within the stroke, collision-free, above the table."""

import numpy as np
import pytest
from grasp_test_helpers import box_cloud

from voxafford_core.grasping.candidates import CandidateConfig, generate_candidates


def test_bar_handle_is_grasped_across_its_thickness():
    # A 1.5 cm wide, 1 cm tall bar along x, 4-5 cm above the table.
    pts = box_cloud([0.45, -0.0075, 0.04], [0.60, 0.0075, 0.05])
    cands, stats = generate_candidates(pts, np.ones(len(pts), bool), CandidateConfig(seed=1))
    assert cands, stats.summary()
    best = cands[0]
    assert abs(best.pose[:3, 1] @ [1.0, 0.0, 0.0]) < 0.3  # closing across, not along the bar
    assert 0.008 < best.width < 0.025
    assert 0.035 < best.position[2] < 0.055
    assert best.approach[2] < -0.8  # top-down is preferred
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True)
    for c in cands:
        np.testing.assert_allclose(c.pose[:3, :3] @ c.pose[:3, :3].T, np.eye(3), atol=1e-9)
        assert c.width <= 0.08 - 2 * 0.006


def test_grasps_only_touch_the_masked_part():
    pts = box_cloud([0.45, -0.0075, 0.04], [0.60, 0.0075, 0.05])
    mask = pts[:, 0] > 0.55
    cands, _ = generate_candidates(pts, mask, CandidateConfig(seed=2))
    assert cands
    assert all(c.position[0] > 0.54 for c in cands)


def test_object_wider_than_the_stroke_has_no_grasp():
    pts = box_cloud([0.45, -0.05, 0.0], [0.55, 0.05, 0.10], spacing=0.005)
    cands, stats = generate_candidates(pts, np.ones(len(pts), bool), CandidateConfig(seed=0))
    assert cands == []
    assert stats.too_wide > 0
    assert "wider than the stroke" in stats.summary()


def test_flat_object_on_the_table_has_no_grasp_that_hits_the_table():
    # 2 mm tall plate: any finger reaching its sides would go through the table.
    pts = box_cloud([0.45, -0.01, 0.0], [0.50, 0.01, 0.002], spacing=0.002)
    cands, stats = generate_candidates(pts, np.ones(len(pts), bool), CandidateConfig(seed=0))
    assert stats.below_table > 0
    for c in cands:
        assert c.position[2] - 0.0072 >= 0.0  # the finger tips stay above the table


def test_empty_mask_gives_nothing():
    pts = box_cloud([0.45, -0.0075, 0.04], [0.60, 0.0075, 0.05])
    cands, stats = generate_candidates(pts, np.zeros(len(pts), bool))
    assert cands == [] and stats.evaluated == 0


def _hand_points(cand, g, step=0.004):
    """Points of the hand boxes of a candidate (fingers, gap and palm), base frame."""
    half = g.max_width / 2 + g.finger_thickness
    xs = np.arange(-g.finger_width / 2, g.finger_width / 2 + 1e-9, step)
    ys = np.arange(-half, half + 1e-9, step)
    zs = np.arange(g.palm_z, g.finger_tip_z + 1e-9, step)
    local = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)
    return local @ cand.pose[:3, :3].T + cand.pose[:3, 3]


def test_no_grasp_touches_another_object():
    # The bar of the first test with a 1.5 cm cube 3 cm to one side of its middle.
    bar = box_cloud([0.45, -0.0075, 0.04], [0.60, 0.0075, 0.05])
    cube = box_cloud([0.515, 0.03, 0.035], [0.53, 0.045, 0.05], seed=1)
    cfg = CandidateConfig(seed=1)
    alone, _ = generate_candidates(bar, np.ones(len(bar), bool), cfg)
    beside, stats = generate_candidates(bar, np.ones(len(bar), bool), cfg, obstacles=cube)
    assert alone and beside, stats.summary()
    assert stats.touching_others > 0 and "touching another object" in stats.summary()
    g = cfg.gripper
    lo, hi = cube.min(axis=0), cube.max(axis=0)

    def hits_cube(cand) -> bool:
        pts = _hand_points(cand, g)
        return bool(np.any(np.all((pts >= lo) & (pts <= hi), axis=1)))

    assert any(hits_cube(c) for c in alone)  # without it, some grasps go through the cube
    assert not any(hits_cube(c) for c in beside)  # fingers, the gap between them, palm


def test_a_wide_flat_handle_is_a_bar_at_the_longer_radius():
    # A pan's handle as a camera above sees it: 30 mm wide, 6 mm thick, 15 cm long, its top and
    # the upper half of its sides only. Within bar_radius (3 cm) it is as wide as it is long.
    pts = box_cloud([0.45, -0.015, 0.04], [0.60, 0.015, 0.046], spacing=0.005)
    seen = pts[pts[:, 2] > 0.041]
    mask = np.ones(len(seen), bool)
    cands, stats = generate_candidates(seen, mask, CandidateConfig(seed=1, long_bar_radius=0.0))
    assert not cands and stats.not_antipodal > 0
    cands, _ = generate_candidates(seen, mask, CandidateConfig(seed=1))
    assert len(cands) >= 10
    for c in cands[:5]:
        assert abs(c.pose[:3, 1] @ [1.0, 0.0, 0.0]) < 0.2  # closing across the handle
        assert 0.025 < c.width < 0.04


def test_bad_long_bar_radius_is_refused():
    with pytest.raises(ValueError, match="long_bar_radius"):
        CandidateConfig(long_bar_radius=-0.01)
