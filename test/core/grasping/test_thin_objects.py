"""Fingertip grasps: thin flat handles lying on the table, and a shallow band at a rim."""

import numpy as np
import pytest
from grasp_test_helpers import box_cloud

from voxafford_core.grasping.candidates import CandidateConfig, generate_candidates


def _tip(cand, cfg: CandidateConfig) -> np.ndarray:
    """Centre of the finger tips ``(3,)`` in the base frame."""
    return cand.position + cfg.gripper.finger_tip_z * cand.approach


def _lowest_finger_z(cand, cfg: CandidateConfig) -> float:
    """Lowest base-frame z of the two open fingers (their exact boxes, no margin)."""
    g = cfg.gripper
    half = g.max_width / 2
    corners = np.array(
        [
            [sx * g.finger_width / 2, sy, sz]
            for sx in (-1, 1)
            for sy in (-half - g.finger_thickness, half + g.finger_thickness)
            for sz in (g.palm_z, g.finger_tip_z)
        ]
    )
    return float((corners @ cand.pose[:3, :3].T + cand.pose[:3, 3])[:, 2].min())


def _cylinder_cloud(centre, radius, wall, height, spacing=0.003, seed=0):
    """Points on a thin-walled open cylinder standing on the table: outer and inner walls and
    the rim's top, with 0.5 mm noise."""
    rng = np.random.default_rng(seed)
    pts = []
    zs = np.arange(0.0, height + 1e-9, spacing)
    for r in (radius, radius - wall):
        a = np.arange(int(2 * np.pi * r / spacing)) * 2 * np.pi / int(2 * np.pi * r / spacing)
        ang, z = np.meshgrid(a, zs)
        pts.append(np.stack([r * np.cos(ang.ravel()), r * np.sin(ang.ravel()), z.ravel()], 1))
    a = np.arange(int(2 * np.pi * radius / spacing)) * 2 * np.pi / int(2 * np.pi * radius / spacing)
    for r in np.linspace(radius - wall, radius, 3):
        pts.append(np.stack([r * np.cos(a), r * np.sin(a), np.full(len(a), height)], 1))
    pts = np.vstack(pts) + np.asarray(centre, float)
    return pts + rng.normal(scale=0.0005, size=pts.shape)


def test_flat_bar_on_the_table_is_grasped_by_its_fingertips():
    # A 12 mm wide, 8 mm tall bar lying on the table along x (a knife's or spoon's handle).
    top = 0.008
    pts = box_cloud([0.45, -0.006, 0.0], [0.55, 0.006, top], spacing=0.003)
    mask = np.ones(len(pts), bool)
    cfg = CandidateConfig(seed=0)
    cands, stats = generate_candidates(pts, mask, cfg)
    assert cands, stats.summary()
    best = cands[0]
    assert best.approach[2] < -0.8  # from above
    assert abs(best.pose[:3, 1] @ [1.0, 0.0, 0.0]) < 0.3  # closing across the bar
    assert 0.008 < best.width < 0.02
    for c in cands:
        # The fingers stay clear of the table, and their tips reach down beside the bar.
        assert _lowest_finger_z(c, cfg) >= cfg.fingertip_table_clearance - 1e-6
        assert _tip(c, cfg)[2] <= top - cfg.fingertip_min_overlap + 0.002
    # Without fingertip grasps the hand cannot get low enough: every grasp hits the table.
    none, stats = generate_candidates(pts, mask, CandidateConfig(seed=0, fingertip_overlaps=()))
    assert none == [] and stats.below_table > 0


def test_rim_band_of_a_thin_walled_cylinder_gets_a_pinch_on_the_band():
    # A 100 mm wide cylinder (too wide to take whole) with a 3 mm wall; the region is the top
    # 3 mm of the rim, inside and out.
    centre, radius, height, band = np.array([0.5, 0.0, 0.0]), 0.05, 0.04, 0.003
    pts = _cylinder_cloud(centre, radius, 0.003, height)
    mask = pts[:, 2] >= height - band
    cfg = CandidateConfig(seed=0, tilts_deg=(0.0,), num_centers=12)
    cands, stats = generate_candidates(pts, mask, cfg)
    assert cands, stats.summary()
    for c in cands:
        radial = c.position[:2] - centre[:2]
        radial /= np.linalg.norm(radial)
        assert abs(c.pose[:2, 1] @ radial) > np.cos(np.radians(30))  # across the wall
        assert c.width < 0.016  # the wall, not the 100 mm cylinder
        assert np.linalg.norm(c.position[:2] - centre[:2]) == pytest.approx(radius, abs=0.006)
        # Pads on the band: the tips reach into it and stop before its lower edge.
        tip = _tip(c, cfg)[2]
        assert height - band - 0.001 <= tip <= height - cfg.fingertip_min_overlap + 0.001


@pytest.mark.parametrize(
    "field, value",
    [
        ("fingertip_overlaps", (-0.003,)),
        ("fingertip_min_overlap", -0.001),
        ("fingertip_table_clearance", 0.2),
        ("fingertip_region_tolerance", -0.1),
        ("fingertip_max_tilt_deg", 95.0),
    ],
)
def test_bad_fingertip_parameters_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        CandidateConfig(**{field: value})
