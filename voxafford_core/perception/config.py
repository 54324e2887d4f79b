"""Configuration of the perception front end (one dataclass; the node declares its parameters)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from voxafford_core.config import check_choice, check_positive, check_range, param

TARGET_SELECTIONS = ("nearest", "largest")


@dataclass
class PerceptionConfig:
    """Fusion, cropping, table removal, clustering and target choice, plus input freshness.

    Sizes are in metres and counts are of voxels (downsampled points), in ``base_frame``.
    """

    calibration_file: str = param(
        "",
        description="YAML file with the cameras' extrinsics (schema in "
        "voxafford_core.perception.calibration); empty: extrinsics come from TF only",
    )
    base_frame: str = param(
        "panda_link0", description="Frame the clouds are fused in and results are expressed in"
    )
    workspace_min: tuple[float, float, float] = param(
        (0.2, -0.45, -0.05),
        description="Lower corner (x, y, z) of the workspace box in base_frame, metres; it must "
        "include the table surface so the table plane can be found",
    )
    workspace_max: tuple[float, float, float] = param(
        (0.85, 0.45, 0.45),
        description="Upper corner (x, y, z) of the workspace box in base_frame, metres",
    )
    voxel_size: float = param(
        0.005, description="Edge of the downsampling voxel grid, metres (0.001 to 0.1)"
    )
    outlier_min_neighbors: int = param(
        3,
        description="A voxel above the table with fewer occupied voxels than this among its 26 "
        "neighbours is removed as noise (0 to 26; 0 disables)",
    )
    plane_distance_threshold: float = param(
        0.008, description="RANSAC inlier distance of the table plane, metres"
    )
    table_clearance: float = param(
        0.006,
        description="Points at most this high above the fitted table plane (and all points "
        "below it) are removed as table, metres",
    )
    plane_iterations: int = param(
        100, description="RANSAC hypotheses for the table plane (1 to 10000)"
    )
    plane_sample_points: int = param(
        4096, description="Voxels sampled to score RANSAC hypotheses (100 to 1000000)"
    )
    plane_max_tilt_deg: float = param(
        25.0,
        description="Largest angle between the table normal and base_frame z, degrees (0 to 90; "
        "90 accepts any plane)",
    )
    plane_min_inliers: int = param(
        200,
        description="Fewest inlier voxels for a table plane; below this no plane is removed (a "
        "warning says so)",
    )
    colour_distance: float = param(
        0.035,
        description="With coloured clouds (an rgb field), voxels on the table plane whose points "
        "mostly differ from the table's colour are kept as objects lying flat on the table, too "
        "thin for depth alone (a knife, a spoon): a chromaticity (R, G) / (R + G + B) farther "
        "than this from the table's, which shadows leave alone, or a brightness far outside the "
        "table's; 0 disables (0 to 1)",
    )
    cluster_eps: float = param(
        0.01,
        description="Voxels closer than this belong to the same object, metres (voxel_size to "
        "5 * voxel_size)",
    )
    cluster_min_points: int = param(
        20, description="Smaller clusters are noise, not objects (voxels, >= 1)"
    )
    cluster_max_points: int = param(
        20000,
        description="Larger clusters are not graspable objects and are skipped (voxels)",
    )
    target_selection: str = param(
        "nearest",
        description="Default target: 'nearest' (cluster centroid nearest the workspace centre in "
        "x, y) or 'largest'; an object named in the request (by its size) overrides it",
    )
    sync_slop_s: float = param(
        0.05, description="Largest stamp spread of a synchronised set of clouds, seconds"
    )
    sync_queue_size: int = param(10, description="Clouds kept per camera for synchronisation")
    max_cloud_age_s: float = param(
        0.5,
        description="Clouds older than this are stale: skipped with a warning naming the camera, "
        "seconds",
    )
    camera_wait_s: float = param(
        0.25,
        description="When a request finds a camera without a fresh cloud near the others, wait "
        "up to this long for one before fusing the rest (a camera that published a moment after "
        "the others is still fused; a stopped one costs each request this wait), seconds; 0: "
        "no wait",
    )
    default_threshold: float = param(
        0.5, description="Affordance score threshold of the mask when a request gives none, (0, 1]"
    )
    random_seed: int = param(0, description="Seed of the RANSAC sampling (results are repeatable)")

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not isinstance(self.base_frame, str) or not self.base_frame:
            raise ValueError(f"{owner}.base_frame must be a non-empty frame name")
        self.workspace_min = _xyz(owner, "workspace_min", self.workspace_min)
        self.workspace_max = _xyz(owner, "workspace_max", self.workspace_max)
        for axis, lo, hi in zip("xyz", self.workspace_min, self.workspace_max):
            if not lo < hi:
                raise ValueError(
                    f"{owner}.workspace_min must be below workspace_max on every axis; on {axis} "
                    f"min {lo} >= max {hi}"
                )
        check_range(owner, "voxel_size", self.voxel_size, 0.001, 0.1)
        _int_range(owner, "outlier_min_neighbors", self.outlier_min_neighbors, 0, 26)
        check_positive(owner, "plane_distance_threshold", self.plane_distance_threshold)
        check_range(owner, "table_clearance", self.table_clearance, 0.0, 1.0)
        _int_range(owner, "plane_iterations", self.plane_iterations, 1, 10000)
        _int_range(owner, "plane_sample_points", self.plane_sample_points, 100, 1_000_000)
        check_range(owner, "plane_max_tilt_deg", self.plane_max_tilt_deg, 0.0, 90.0)
        _int_range(owner, "plane_min_inliers", self.plane_min_inliers, 3, 10**9)
        check_range(owner, "colour_distance", self.colour_distance, 0.0, 1.0)
        check_range(owner, "cluster_eps", self.cluster_eps, self.voxel_size, 5 * self.voxel_size)
        _int_range(owner, "cluster_min_points", self.cluster_min_points, 1, 10**9)
        _int_range(
            owner, "cluster_max_points", self.cluster_max_points, self.cluster_min_points, 10**9
        )
        check_choice(owner, "target_selection", self.target_selection, TARGET_SELECTIONS)
        check_positive(owner, "sync_slop_s", self.sync_slop_s)
        _int_range(owner, "sync_queue_size", self.sync_queue_size, 1, 1000)
        check_positive(owner, "max_cloud_age_s", self.max_cloud_age_s)
        check_range(owner, "camera_wait_s", self.camera_wait_s, 0.0, 10.0)
        if not 0.0 < self.default_threshold <= 1.0:
            raise ValueError(
                f"{owner}.default_threshold must be in (0, 1], got {self.default_threshold!r}"
            )
        _int_range(owner, "random_seed", self.random_seed, 0, 2**63 - 1)

    @property
    def workspace_centre(self) -> tuple[float, float, float]:
        """Centre of the workspace box, ``(x, y, z)`` in ``base_frame``."""
        return tuple(  # type: ignore[return-value]
            (lo + hi) / 2 for lo, hi in zip(self.workspace_min, self.workspace_max)
        )


def _xyz(owner: str, name: str, value: object) -> tuple[float, float, float]:
    try:
        items = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be three numbers (x, y, z), got {value!r}") from None
    if len(items) != 3 or not all(math.isfinite(v) for v in items):
        raise ValueError(f"{owner}.{name} must be three finite numbers (x, y, z), got {value!r}")
    return items  # type: ignore[return-value]


def _int_range(owner: str, name: str, value: object, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{owner}.{name} must be an integer in [{low}, {high}], got {value!r}")
    check_range(owner, name, value, low, high)
