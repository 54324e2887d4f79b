"""Parallel-jaw grasp candidates on an affordance region of an object point cloud.

A candidate is a pose of the Panda's TCP (``panda_grasptarget``) in the base frame: its z
axis is the approach direction (into the object), its y axis the closing direction of the
fingers, x = y × z. Candidates are searched over grasp centres on the masked region, depths
along the approach, approach directions (top-down preferred, tilted and side approaches
allowed) and rotations about the approach axis. Each is kept only when

* the object points between the open fingers have antipodal contacts: on both jaws the
  surface normals lie inside a friction cone about the closing axis, or, where the region is a
  bar (a handle, too thin for reliable normals: linear within ``bar_radius``, or within
  ``long_bar_radius`` for a long handle as wide as a pan's), the jaws close across it;
* the contact width fits the Panda's 0.08 m stroke with a margin;
* no cloud point lies inside the fingers or the palm, swept back along the approach;
* no part of the hand comes below the table plane plus a clearance.

When no grasp survives at those depths (a knife lying flat, a few mm tall; the shallow band at
a bowl's rim), fingertip grasps are searched from straight above: the tips reach
``fingertip_overlaps`` past the region's nearest point between the fingers, stopped
``fingertip_table_clearance`` above the table by the hand's exact boxes (the table is a known
plane, so the cloud's collision margin does not apply), and the region must reach down to the
tips on both jaws, so that the pads, which end at the tips, touch the region alone.

Survivors are ranked by antipodal quality, distance to the mask centroid, approach
preference and closeness to the object's centroid (a grasp near the centre of mass lifts
with less torque on the fingers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from voxafford_core.config import check_positive, check_range, param


@dataclass
class GripperGeometryConfig:
    """Box model of the Franka hand in the TCP frame (z towards the object, y closing)."""

    max_width: float = param(0.08, description="Full stroke of the fingers (m)")
    width_margin: float = param(
        0.006, description="Free stroke kept on each side of the object (m)"
    )
    finger_width: float = param(0.021, description="Finger pad extent along x (m)")
    finger_thickness: float = param(0.026, description="Finger extent along y beyond its pad (m)")
    finger_tip_z: float = param(0.0072, description="Finger tip position along z from the TCP (m)")
    palm_z: float = param(-0.039, description="Palm surface position along z from the TCP (m)")
    palm_depth: float = param(0.10, description="Palm and wrist extent behind the palm surface (m)")
    palm_half_x: float = param(0.032, description="Palm half extent along x (m)")
    palm_half_y: float = param(0.105, description="Palm half extent along y (m)")

    def __post_init__(self) -> None:
        check_range("GripperGeometryConfig", "max_width", self.max_width, 0.01, 0.5)
        check_range(
            "GripperGeometryConfig", "width_margin", self.width_margin, 0.0, self.max_width / 4
        )
        for name in (
            "finger_width",
            "finger_thickness",
            "palm_depth",
            "palm_half_x",
            "palm_half_y",
        ):
            check_positive("GripperGeometryConfig", name, getattr(self, name))
        if not self.palm_z < self.finger_tip_z:
            raise ValueError("GripperGeometryConfig.palm_z must be below finger_tip_z")


@dataclass
class CandidateConfig:
    """Search space, checks and ranking of grasp candidates."""

    gripper: GripperGeometryConfig = param(
        description="Hand geometry used for collision checks", factory=GripperGeometryConfig
    )
    table_z: float = param(0.0, description="Table plane height in the base frame (m)")
    table_clearance: float = param(
        0.006, description="Least height of the hand above the table (m)"
    )
    num_centers: int = param(48, description="Grasp centres sampled on the masked region")
    center_radius: float = param(
        0.015, description="Radius of the local centroid that moves a centre into thin parts (m)"
    )
    depths: tuple[float, ...] = param(
        (0.0, 0.015, 0.03), description="TCP offsets beyond the centre along the approach (m)"
    )
    fingertip_overlaps: tuple[float, ...] = param(
        (0.003, 0.006, 0.012),
        description="Fingertip grasps, searched when no grasp at the depths above survives: how "
        "far the finger tips reach past the region's nearest point along the approach (m), each "
        "cut short where the table stops them; () turns them off",
    )
    fingertip_min_overlap: float = param(
        0.002,
        description="Least reach of the finger tips into the region in a fingertip grasp (m)",
    )
    fingertip_region_tolerance: float = param(
        0.002,
        description="How far the finger tips of a fingertip grasp may pass the region's deepest "
        "point on each jaw (m): about half the voxel size",
    )
    fingertip_max_tilt_deg: float = param(
        0.0,
        description="Largest tilt from straight down of a fingertip grasp's approach (deg): a "
        "tilted shallow pinch takes a solid's edge for a thin wall",
    )
    fingertip_table_clearance: float = param(
        0.0015,
        description="Least height of the hand (its exact boxes, no collision margin) above the "
        "table in a fingertip grasp (m)",
    )
    tilts_deg: tuple[float, ...] = param(
        (0.0, 30.0, 60.0, 90.0),
        description="Approach tilts from straight down (deg); 90 is a side grasp",
    )
    num_azimuths: int = param(8, description="Azimuths of tilted approaches")
    num_yaws: int = param(8, description="Rotations about the approach axis over 180 deg")
    approach_distance: float = param(
        0.10, description="Straight approach length swept by the hand (m)"
    )
    friction_cone_deg: float = param(35.0, description="Half angle of the friction cone (deg)")
    min_antipodal_fraction: float = param(
        0.6, description="Fraction of contact normals inside the friction cone, on each jaw"
    )
    contact_band: float = param(0.004, description="Depth of the contact band on each jaw (m)")
    min_contact_points: int = param(4, description="Least cloud points between the fingers")
    collision_margin: float = param(0.003, description="Inflation of the hand boxes (m)")
    max_collision_points: int = param(
        1, description="Cloud points tolerated inside the hand (sensor outliers)"
    )
    voxel_size: float = param(
        0.004,
        description="Voxel size the cloud is downsampled to before the search (m); 0 keeps all",
    )
    bar_radius: float = param(0.03, description="Neighbourhood radius of the bar (handle) test (m)")
    long_bar_radius: float = param(
        0.05,
        description="A wider neighbourhood for the bar test, tried where the region is not a bar "
        "at bar_radius: a long handle wider than a mug's (a pan's) is linear only at this scale "
        "(m); 0 turns it off",
    )
    min_linearity: float = param(
        0.45, description="Linearity (1 - s2/s1 of the local PCA) above which a region is a bar"
    )
    normal_radius: float = param(0.012, description="Neighbourhood radius of normal estimation (m)")
    normal_max_nn: int = param(30, description="Most neighbours in normal estimation")
    min_mask_fraction: float = param(
        0.8, description="Fraction of the contact points on each jaw that must lie in the mask"
    )
    max_reach_back: float = param(
        0.3, description="Largest horizontal approach component pointing back at the robot"
    )
    weight_quality: float = param(1.0, description="Ranking weight of antipodal quality")
    weight_top_down: float = param(0.4, description="Ranking weight of a top-down approach")
    weight_mask_center: float = param(
        0.3, description="Ranking weight of closeness to the mask centroid"
    )
    weight_object_center: float = param(
        0.3, description="Ranking weight of horizontal closeness to the object's centroid"
    )
    max_candidates: int = param(40, description="Most candidates returned, best first")
    seed: int = param(0, description="Seed of centre sampling")

    def __post_init__(self) -> None:
        check_range("CandidateConfig", "num_centers", self.num_centers, 1, 10_000)
        check_range("CandidateConfig", "num_azimuths", self.num_azimuths, 1, 64)
        check_range("CandidateConfig", "num_yaws", self.num_yaws, 1, 64)
        check_range("CandidateConfig", "friction_cone_deg", self.friction_cone_deg, 1.0, 89.0)
        check_range(
            "CandidateConfig", "min_antipodal_fraction", self.min_antipodal_fraction, 0.0, 1.0
        )
        check_range("CandidateConfig", "min_contact_points", self.min_contact_points, 1, 10_000)
        check_range("CandidateConfig", "max_collision_points", self.max_collision_points, 0, 10_000)
        # Normal estimation fits a plane to the neighbours (Open3D crashes on fewer than one).
        check_range("CandidateConfig", "normal_max_nn", self.normal_max_nn, 3, 1000)
        check_range("CandidateConfig", "max_candidates", self.max_candidates, 1, 10_000)
        check_range("CandidateConfig", "min_linearity", self.min_linearity, 0.0, 1.0)
        check_range("CandidateConfig", "voxel_size", self.voxel_size, 0.0, 0.05)
        check_range("CandidateConfig", "min_mask_fraction", self.min_mask_fraction, 0.0, 1.0)
        check_range("CandidateConfig", "max_reach_back", self.max_reach_back, -1.0, 1.0)
        check_range("CandidateConfig", "long_bar_radius", self.long_bar_radius, 0.0, 0.5)
        for name in (
            "center_radius",
            "approach_distance",
            "contact_band",
            "normal_radius",
            "bar_radius",
        ):
            check_positive("CandidateConfig", name, getattr(self, name))
        self.depths = tuple(float(d) for d in self.depths)
        self.fingertip_overlaps = tuple(float(d) for d in self.fingertip_overlaps)
        if any(not 0.0 < d <= 0.05 for d in self.fingertip_overlaps):
            raise ValueError(
                "CandidateConfig.fingertip_overlaps must lie in (0, 0.05] m, got "
                f"{self.fingertip_overlaps}"
            )
        check_range(
            "CandidateConfig",
            "fingertip_region_tolerance",
            self.fingertip_region_tolerance,
            0.0,
            0.05,
        )
        check_range(
            "CandidateConfig", "fingertip_max_tilt_deg", self.fingertip_max_tilt_deg, 0.0, 90.0
        )
        check_range(
            "CandidateConfig", "fingertip_min_overlap", self.fingertip_min_overlap, 0.0, 0.05
        )
        check_range(
            "CandidateConfig",
            "fingertip_table_clearance",
            self.fingertip_table_clearance,
            0.0,
            0.05,
        )
        self.tilts_deg = tuple(float(t) for t in self.tilts_deg)
        if not self.depths or not self.tilts_deg:
            raise ValueError("CandidateConfig.depths and tilts_deg need at least one value")
        if any(not 0.0 <= t <= 90.0 for t in self.tilts_deg):
            raise ValueError(f"CandidateConfig.tilts_deg must lie in [0, 90], got {self.tilts_deg}")


@dataclass
class GraspCandidate:
    """A ranked grasp: TCP ``pose (4, 4)`` in the base frame and its measures."""

    pose: np.ndarray
    width: float
    quality: float
    score: float
    num_contacts: int

    @property
    def approach(self) -> np.ndarray:
        """Unit approach direction ``(3,)`` (the TCP z axis)."""
        return self.pose[:3, 2].copy()

    @property
    def position(self) -> np.ndarray:
        return self.pose[:3, 3].copy()


@dataclass
class CandidateStats:
    """Why candidates were rejected, for failure messages."""

    evaluated: int = 0
    too_few_points: int = 0
    too_wide: int = 0
    not_antipodal: int = 0
    off_mask: int = 0
    in_collision: int = 0
    touching_others: int = 0
    below_table: int = 0

    def summary(self) -> str:
        others = f"{self.touching_others} touching another object, " if self.touching_others else ""
        return (
            f"{self.evaluated} poses tried: {self.too_few_points} with too few points between the "
            f"fingers, {self.too_wide} wider than the stroke, {self.not_antipodal} not antipodal, "
            f"{self.off_mask} touching outside the mask, "
            f"{self.in_collision} colliding with the cloud, {others}"
            f"{self.below_table} hitting the table"
        )


def estimate_normals(points: np.ndarray, radius: float = 0.012, max_nn: int = 30) -> np.ndarray:
    """Unit normals ``(N, 3)`` of ``points (N, 3)`` by local PCA (Open3D), sign arbitrary."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    normals = np.asarray(pcd.normals)
    if normals.shape[0] != points.shape[0]:
        return np.tile([0.0, 0.0, 1.0], (points.shape[0], 1))
    return normals


def voxel_downsample(
    points: np.ndarray, mask: np.ndarray, voxel: float, normals: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Mean point per ``voxel`` cube: ``points (M, 3)``, majority ``mask (M,)``, mean normals."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    m = len(counts)
    out = np.zeros((m, 3))
    np.add.at(out, inverse, points)
    out /= counts[:, None]
    votes = np.zeros(m)
    np.add.at(votes, inverse, mask.astype(float))
    out_normals = None
    if normals is not None:
        out_normals = np.zeros((m, 3))
        # Sign-agnostic average: align each normal with the voxel's first one.
        first = np.zeros((m, 3))
        first[inverse[::-1]] = normals[::-1]
        signs = np.sign(np.einsum("ij,ij->i", normals, first[inverse]))
        np.add.at(out_normals, inverse, normals * np.where(signs == 0, 1.0, signs)[:, None])
        out_normals /= np.maximum(np.linalg.norm(out_normals, axis=1, keepdims=True), 1e-12)
    return out, votes / counts >= 0.5, out_normals


def hand_boxes(
    g: GripperGeometryConfig, margin: float, reach: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The open hand as boxes in the TCP frame, each inflated by ``margin`` and swept back
    along -z by ``reach``: ``(finger_lo, finger_hi, palm_lo, palm_hi)``. The finger box is one
    finger's in ``|x|`` and ``|y|`` (the fingers are mirror images across y = 0); the palm box
    holds the palm and the wrist behind it."""
    half_open = g.max_width / 2
    finger_lo = np.array([-g.finger_width / 2 - margin, half_open - margin, g.palm_z - reach])
    finger_hi = np.array(
        [
            g.finger_width / 2 + margin,
            half_open + g.finger_thickness + margin,
            g.finger_tip_z + margin,
        ]
    )
    palm_lo = np.array(
        [-g.palm_half_x - margin, -g.palm_half_y - margin, g.palm_z - g.palm_depth - reach]
    )
    palm_hi = np.array([g.palm_half_x + margin, g.palm_half_y + margin, g.palm_z + margin])
    return finger_lo, finger_hi, palm_lo, palm_hi


def _in_hand(
    ax: np.ndarray,
    ay: np.ndarray,
    z: np.ndarray,
    finger_lo: np.ndarray,
    finger_hi: np.ndarray,
    palm_lo: np.ndarray,
    palm_hi: np.ndarray,
) -> np.ndarray:
    """Whether points at TCP-frame ``|x|``, ``|y|``, ``z`` lie in a finger's or the palm's box
    (:func:`hand_boxes`)."""
    in_finger = (
        (ax <= finger_hi[0])
        & (ay >= finger_lo[1])
        & (ay <= finger_hi[1])
        & (z >= finger_lo[2])
        & (z <= finger_hi[2])
    )
    in_palm = (ax <= palm_hi[0]) & (ay <= palm_hi[1]) & (z >= palm_lo[2]) & (z <= palm_hi[2])
    return in_finger | in_palm


def open_hand_hits(
    poses: np.ndarray, points: np.ndarray, gripper: GripperGeometryConfig, margin: float
) -> np.ndarray:
    """How many ``points (N, 3)`` lie inside the open hand at each TCP pose ``poses (P, 4, 4)``
    (all in one frame): per pose ``(P,)``. For checking a motion of the open hand, sampled
    densely enough that the hand moves less than ``margin`` between poses."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(points) or not len(poses):
        return np.zeros(len(poses), dtype=int)
    finger_lo, finger_hi, palm_lo, palm_hi = hand_boxes(gripper, margin)
    radius = max(
        float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))
        for lo, hi in ((finger_lo, finger_hi), (palm_lo, palm_hi))
    )
    hits = np.zeros(len(poses), dtype=int)
    centre = points.mean(axis=0)
    spread = float(np.linalg.norm(points - centre, axis=1).max())
    near = np.linalg.norm(poses[:, :3, 3] - centre, axis=1) <= spread + radius
    for k in np.flatnonzero(near):
        local = (points - poses[k, :3, 3]) @ poses[k, :3, :3]  # TCP-frame coordinates
        ax, ay, z = np.abs(local[:, 0]), np.abs(local[:, 1]), local[:, 2]
        hits[k] = int(_in_hand(ax, ay, z, finger_lo, finger_hi, palm_lo, palm_hi).sum())
    return hits


def _bar_axis(
    region: np.ndarray, centre: np.ndarray, radius: float, min_linearity: float
) -> np.ndarray | None:
    """Axis ``(3,)`` of the region near ``centre`` when it is bar-like (a handle), else None."""
    near = region[np.linalg.norm(region - centre, axis=1) <= radius]
    if len(near) < 6:
        return None
    evals, evecs = np.linalg.eigh(np.cov((near - near.mean(axis=0)).T))
    s1, s2 = np.sqrt(np.maximum(evals[2], 1e-12)), np.sqrt(np.maximum(evals[1], 0.0))
    if (s1 - s2) / s1 < min_linearity:
        return None
    return evecs[:, 2]


def approach_rotations(config: CandidateConfig) -> np.ndarray:
    """Rotations ``(R, 3, 3)`` of the TCP: columns x, y (closing), z (approach), base frame."""
    rots = []
    for tilt in config.tilts_deg:
        t = np.radians(tilt)
        azimuths = (
            [0.0]
            if tilt == 0.0
            else np.arange(config.num_azimuths) * 2 * np.pi / config.num_azimuths
        )
        for a in azimuths:
            z = np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), -np.cos(t)])
            ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            u = ref - z * (ref @ z)
            u /= np.linalg.norm(u)
            w = np.cross(z, u)
            for k in range(config.num_yaws):
                phi = k * np.pi / config.num_yaws
                y = np.cos(phi) * u + np.sin(phi) * w
                x = np.cross(y, z)
                rots.append(np.stack([x, y, z], axis=1))
    return np.asarray(rots)


def _box_min_z(rot: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Lowest base-frame z offset ``(R,)`` of a local axis-aligned box under ``rot (R, 3, 3)``."""
    r2 = rot[:, 2, :]
    return np.minimum(r2 * lo, r2 * hi).sum(axis=1)


def generate_candidates(
    points: np.ndarray,
    mask: np.ndarray,
    config: CandidateConfig | None = None,
    normals: np.ndarray | None = None,
    obstacles: np.ndarray | None = None,
) -> tuple[list[GraspCandidate], CandidateStats]:
    """Ranked grasp candidates on ``points[mask]``.

    Args:
        points: ``(N, 3)`` object cloud in the base frame (the whole object: the unmasked part
            is an obstacle for the hand and gives the object's centroid).
        mask: ``(N,)`` bool, the affordance region to grasp.
        normals: optional ``(N, 3)`` normals; estimated by PCA when None.
        obstacles: optional ``(M, 3)`` points of other objects (base frame): none may lie in
            the hand, swept along the approach, nor between the fingers (that would grasp
            them too); they never count as contacts.

    Returns:
        Candidates best first (at most ``config.max_candidates``) and rejection statistics.
    """
    cfg = config or CandidateConfig()
    g = cfg.gripper
    points = np.asarray(points, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool).reshape(-1)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    if mask.shape[0] != points.shape[0]:
        raise ValueError(f"mask has {mask.shape[0]} entries for {points.shape[0]} points")
    finite = np.all(np.isfinite(points), axis=1)
    points, mask = points[finite], mask[finite]
    stats = CandidateStats()
    if mask.sum() < cfg.min_contact_points:
        return [], stats
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)[finite]
    if cfg.voxel_size > 0:
        points, mask, normals = voxel_downsample(points, mask, cfg.voxel_size, normals)
    if normals is None:
        normals = estimate_normals(points, cfg.normal_radius, cfg.normal_max_nn)
    others = np.zeros((0, 3))
    if obstacles is not None and len(obstacles):
        others = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
        others = others[np.all(np.isfinite(others), axis=1)]
        if cfg.voxel_size > 0 and len(others):
            others = voxel_downsample(others, np.zeros(len(others), bool), cfg.voxel_size)[0]
    rng = np.random.default_rng(cfg.seed)
    region = points[mask]
    mask_centroid = region.mean(axis=0)
    object_centroid = points.mean(axis=0)
    idx = rng.choice(len(region), size=min(cfg.num_centers, len(region)), replace=False)
    centres, bar_axes = [], []
    for i in idx:
        near = np.linalg.norm(region - region[i], axis=1) <= cfg.center_radius
        centres.append(region[near].mean(axis=0))
        bar = _bar_axis(region, centres[-1], cfg.bar_radius, cfg.min_linearity)
        if bar is None and cfg.long_bar_radius > 0:
            bar = _bar_axis(region, centres[-1], cfg.long_bar_radius, cfg.min_linearity)
        bar_axes.append(bar)

    rots_all = approach_rotations(cfg)
    cos_cone = np.cos(np.radians(cfg.friction_cone_deg))
    half_open = g.max_width / 2
    m = cfg.collision_margin
    reach = cfg.approach_distance
    # Hand boxes in the TCP frame, swept back along -z over the approach.
    finger_lo, finger_hi, palm_lo, palm_hi = hand_boxes(g, m, reach)
    hand_lo = np.minimum(palm_lo, [-finger_hi[0], -finger_hi[1], finger_lo[2]])
    hand_hi = np.maximum(palm_hi, finger_hi)
    found: list[GraspCandidate] = []
    max_w = g.max_width - 2 * g.width_margin
    radius = np.linalg.norm(np.maximum(np.abs(palm_lo), np.abs(palm_hi))) + 0.01

    # The hand without the collision margin: the table is a known plane, not a noisy cloud.
    tip_lo = np.minimum(
        [-g.palm_half_x, -g.palm_half_y, g.palm_z - g.palm_depth - reach],
        [-g.finger_width / 2, -half_open - g.finger_thickness, g.palm_z - reach],
    )
    tip_hi = np.maximum(
        [g.palm_half_x, g.palm_half_y, g.palm_z],
        [g.finger_width / 2, half_open + g.finger_thickness, g.finger_tip_z],
    )

    def search(fingertip: bool) -> None:
        """Evaluate every centre, rotation and depth; the depths are offsets from the centre
        (deep grasps), or with ``fingertip`` the tips' reach into the region (see the module
        docstring)."""
        for c0, bar in zip(centres, bar_axes):
            _search_centre(c0, bar, fingertip)

    def _search_centre(c0: np.ndarray, bar: np.ndarray | None, fingertip: bool) -> None:
        # Reject approaches that point back at the robot base (unreachable with a Panda).
        horiz = c0[:2] / max(np.linalg.norm(c0[:2]), 1e-9)
        keep = rots_all[:, :2, 2] @ horiz >= -cfg.max_reach_back
        rots = rots_all[keep]
        near = np.linalg.norm(points - c0, axis=1) <= radius
        p_near = (points[near] - c0).astype(np.float32)
        o_near = (others[np.linalg.norm(others - c0, axis=1) <= radius] - c0).astype(np.float32)
        n_near, m_near = normals[near].astype(np.float32), mask[near]
        r32 = rots.astype(np.float32)
        x = p_near @ r32[:, :, 0].T  # (n, R) coordinates in the TCP axes
        y = p_near @ r32[:, :, 1].T
        z0 = p_near @ r32[:, :, 2].T
        x, y, z0 = x.T, y.T, z0.T  # (R, n)
        n_y = np.abs(n_near @ r32[:, :, 1].T).T  # (R, n)
        slab = (np.abs(x) <= g.finger_width / 2) & (np.abs(y) <= half_open)
        if fingertip:
            depth_sets = _fingertip_depths(
                c0, rots, z0, slab & m_near, cfg, _box_min_z(rots, tip_lo, tip_hi)
            )
        else:
            depth_sets = [(np.full(len(rots), d), np.ones(len(rots), bool)) for d in cfg.depths]
        for depth, valid in depth_sets:
            z = z0 - depth[:, None].astype(np.float32)
            stats.evaluated += len(rots)
            # A fingertip grasp the table stops short of the region is one that hits the table.
            stats.below_table += int((~valid).sum())
            inside = slab & (z >= g.palm_z) & (z <= g.finger_tip_z)
            count = inside.sum(axis=1)
            ok = valid & (count >= cfg.min_contact_points)
            stats.too_few_points += int((valid & ~ok).sum())
            sel = np.flatnonzero(ok)
            if not sel.size:
                continue
            ins, ysel = inside[sel], y[sel]
            y_min = np.where(ins, ysel, np.inf).min(axis=1)
            y_max = np.where(ins, ysel, -np.inf).max(axis=1)
            width = y_max - y_min
            fits = width <= max_w
            stats.too_wide += int((~fits).sum())
            sel, ins, ysel, y_min, y_max, width = (
                a[fits] for a in (sel, ins, ysel, y_min, y_max, width)
            )
            if not sel.size:
                continue
            shift = (y_min + y_max) / 2
            ys = ysel - shift[:, None]
            band_l = ins & (ysel <= y_min[:, None] + cfg.contact_band)
            band_r = ins & (ysel >= y_max[:, None] - cfg.contact_band)
            n_l, n_r = np.maximum(band_l.sum(axis=1), 1), np.maximum(band_r.sum(axis=1), 1)
            good = n_y[sel] >= cos_cone
            quality = np.minimum(
                (band_l & good).sum(axis=1) / n_l, (band_r & good).sum(axis=1) / n_r
            )
            if bar is not None:
                # A bar too thin for reliable normals (a handle): the jaws are antipodal when
                # they close across it, i.e. the closing axis is perpendicular to the bar.
                across = 1.0 - np.abs(rots[sel][:, :, 1] @ bar)
                quality = np.maximum(quality, across)
            anti = quality >= cfg.min_antipodal_fraction
            stats.not_antipodal += int((~anti).sum())
            # Both jaws must touch the affordance region, not a neighbouring part.
            on_mask = np.minimum(
                (band_l & m_near).sum(axis=1) / n_l, (band_r & m_near).sum(axis=1) / n_r
            )
            on_ok = anti & (on_mask >= cfg.min_mask_fraction)
            if fingertip:
                # The pads end at the tips: the region must reach down to them on both jaws, or
                # a tip hangs past a shallow region (a rim band) onto its neighbour.
                zk = z[sel]
                deepest = np.minimum(
                    np.where(band_l & m_near, zk, -np.inf).max(axis=1),
                    np.where(band_r & m_near, zk, -np.inf).max(axis=1),
                )
                on_ok &= deepest >= g.finger_tip_z - cfg.fingertip_region_tolerance
            stats.off_mask += int((anti & ~on_ok).sum())
            keep_k = np.flatnonzero(on_ok)
            if not keep_k.size:
                continue
            rows = sel[keep_k]
            xs, zs, ay = x[rows], z[rows], np.abs(ys[keep_k])
            in_hand = _in_hand(np.abs(xs), ay, zs, finger_lo, finger_hi, palm_lo, palm_hi)
            hits = in_hand.sum(axis=1)
            free = hits <= cfg.max_collision_points
            stats.in_collision += int((~free).sum())
            if len(o_near):
                hits = hits + _obstacle_hits(
                    o_near, rots[rows], depth[rows], shift[keep_k], g, finger_hi, palm_lo, palm_hi
                )
                clear = hits <= cfg.max_collision_points
                stats.touching_others += int((free & ~clear).sum())
                free = clear
            rots_k = rots[rows]
            centre = (
                c0 + depth[rows, None] * rots_k[:, :, 2] + shift[keep_k, None] * rots_k[:, :, 1]
            )
            if fingertip:
                low = centre[:, 2] + _box_min_z(rots_k, tip_lo, tip_hi)
                above = low >= cfg.table_z + cfg.fingertip_table_clearance - 1e-9
            else:
                low = centre[:, 2] + _box_min_z(rots_k, hand_lo, hand_hi)
                above = low >= cfg.table_z + cfg.table_clearance
            stats.below_table += int((free & ~above).sum())
            for k in np.flatnonzero(free & above):
                kk = keep_k[k]
                pose = np.eye(4)
                pose[:3, :3] = rots_k[k]
                pose[:3, 3] = centre[k]
                top_down = -rots_k[k][2, 2]
                d_mask = np.linalg.norm(centre[k] - mask_centroid)
                d_obj = np.linalg.norm((centre[k] - object_centroid)[:2])
                score = (
                    cfg.weight_quality * quality[kk]
                    + cfg.weight_top_down * top_down
                    - cfg.weight_mask_center * d_mask / 0.05
                    - cfg.weight_object_center * d_obj / 0.1
                )
                found.append(
                    GraspCandidate(
                        pose,
                        float(width[kk]),
                        float(quality[kk]),
                        float(score),
                        int(count[rows[k]]),
                    )
                )

    search(fingertip=False)
    if not found and cfg.fingertip_overlaps:
        search(fingertip=True)
    found.sort(key=lambda cand: -cand.score)
    return _deduplicate(found, cfg.max_candidates), stats


def _fingertip_depths(
    c0: np.ndarray,
    rots: np.ndarray,
    z0: np.ndarray,
    region: np.ndarray,
    cfg: CandidateConfig,
    low: np.ndarray,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """TCP offsets of fingertip grasps about ``c0 (3,)``, one ``(depth (R,), valid (R,))`` per
    ``cfg.fingertip_overlaps``.

    ``z0 (R, n)`` holds the nearby points' coordinates along each rotation's approach (from
    ``c0``), ``region (R, n)`` which of them are region points between the open fingers, and
    ``low (R,)`` the lowest base-frame z of the hand's exact boxes relative to its TCP. The tips
    go ``overlap`` past the region's nearest point, no lower than ``fingertip_table_clearance``
    above the table; a rotation is valid when they still reach ``fingertip_min_overlap`` into
    the region.
    """
    tip = cfg.gripper.finger_tip_z
    nearest = np.where(region, z0, np.inf).min(axis=1).astype(np.float64)
    down = -rots[:, 2, 2]  # how much the approach points down
    seen = np.isfinite(nearest) & (down >= np.cos(np.radians(cfg.fingertip_max_tilt_deg)) - 1e-9)
    nearest = np.where(seen, nearest, 0.0)
    room = c0[2] + low - cfg.table_z - cfg.fingertip_table_clearance
    limit = np.full(len(rots), np.inf)
    going_down = down > 1e-6
    limit[going_down] = room[going_down] / down[going_down]
    out = []
    for overlap in cfg.fingertip_overlaps:
        depth = np.minimum(nearest + overlap - tip, limit)
        valid = seen & (depth + tip - nearest >= cfg.fingertip_min_overlap - 1e-9)
        out.append((np.where(valid, depth, 0.0), valid))
    return out


def _obstacle_hits(
    obstacles: np.ndarray,
    rots: np.ndarray,
    depth: np.ndarray,
    shift: np.ndarray,
    g: GripperGeometryConfig,
    finger_hi: np.ndarray,
    palm_lo: np.ndarray,
    palm_hi: np.ndarray,
) -> np.ndarray:
    """Per candidate ``(C,)``, how many ``obstacles (M, 3)`` (relative to the centre point)
    lie in its hand boxes or between its open fingers. Candidate ``c`` has rotation
    ``rots[c]``, its TCP ``depth[c]`` along the approach and ``shift[c]`` along the closing
    axis."""
    r32 = rots.astype(np.float32)
    x = np.einsum("md,cd->cm", obstacles, r32[:, :, 0])
    y = np.einsum("md,cd->cm", obstacles, r32[:, :, 1]) - shift[:, None].astype(np.float32)
    z = np.einsum("md,cd->cm", obstacles, r32[:, :, 2]) - depth[:, None].astype(np.float32)
    ax, ay = np.abs(x), np.abs(y)
    # The fingers' whole span along the closing axis (both fingers and the gap), swept back.
    in_hand = (ax <= finger_hi[0]) & (ay <= finger_hi[1]) & (z >= palm_lo[2]) & (z <= finger_hi[2])
    in_palm = (ax <= palm_hi[0]) & (ay <= palm_hi[1]) & (z >= palm_lo[2]) & (z <= palm_hi[2])
    return (in_hand | in_palm).sum(axis=1)


def _deduplicate(cands: list[GraspCandidate], limit: int) -> list[GraspCandidate]:
    """Drop candidates within 5 mm and 10 deg of a better one, keeping at most ``limit``."""
    kept: list[GraspCandidate] = []
    for cand in cands:
        similar = False
        for k in kept:
            if np.linalg.norm(cand.position - k.position) < 0.005:
                cos = (np.trace(k.pose[:3, :3].T @ cand.pose[:3, :3]) - 1) / 2
                if cos > np.cos(np.radians(10)):
                    similar = True
                    break
        if not similar:
            kept.append(cand)
            if len(kept) >= limit:
                break
    return kept
