"""A synthetic tabletop scene seen by depth cameras, for tests and benchmarks.

The scene is ray-cast analytically (no renderer needed): a table top at ``z = 0`` of the base
frame (the robot stands on the table), the floor below it and the room's walls, the robot's base
column, a mug (an open cylinder with a C-shaped handle) near the workspace centre, and clutter
(a box, a ball and a cup without a handle). Each camera is a pinhole depth camera in the ROS
optical convention (``z`` forward, ``x`` right, ``y`` down) whose cloud is organised row-major,
``(H * W, 3)`` float32 in the camera frame, with NaN where the sensor gives no depth, as a depth
driver publishes it. Noise follows a time-of-flight camera: depth noise that grows with range,
random dropouts and a few flying pixels in front of surfaces.

Every pixel carries a ground-truth label: :data:`LABEL_NONE` (no return), :data:`LABEL_BACKGROUND`
(table, floor, robot), :data:`LABEL_NOISE` (a flying pixel), or the object's id ``1..``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from voxafford_core.geometry import matrix_to_quaternion
from voxafford_core.perception.calibration import Calibration, CameraExtrinsics

LABEL_NONE = -2
LABEL_NOISE = -1
LABEL_BACKGROUND = 0

_TABLE_X = (-0.35, 1.1)
_TABLE_Y = (-0.8, 0.8)
_FLOOR_Z = -0.75


@dataclass(frozen=True)
class SceneObject:
    """One object of the scene: an id (``>= 1``), a name and its primitives (see ``_cast``)."""

    object_id: int
    name: str
    primitives: tuple[tuple, ...]


@dataclass
class SyntheticScene:
    """The rendered scene.

    Attributes:
        clouds: frame id -> ``(H * W, 3)`` float32 points in that camera's frame (NaN = no depth).
        labels: frame id -> ``(H * W,)`` int32 ground-truth label of every pixel.
        calibration: the cameras' extrinsics in ``base_frame``.
        objects: the objects placed, by id.
        width, height: image size of every camera.
    """

    clouds: dict[str, np.ndarray]
    labels: dict[str, np.ndarray]
    calibration: Calibration
    objects: dict[int, SceneObject]
    width: int
    height: int
    base_frame: str = "panda_link0"
    target_id: int = 1
    extra: dict = field(default_factory=dict)

    def object_points_base(self, object_id: int) -> np.ndarray:
        """``(K, 3)`` float64 base-frame points of every camera labelled ``object_id``."""
        parts = []
        for frame, cloud in self.clouds.items():
            mask = self.labels[frame] == object_id
            t = self.calibration.transform(frame)
            parts.append(cloud[mask].astype(np.float64) @ t[:3, :3].T + t[:3, 3])
        return np.concatenate(parts) if parts else np.zeros((0, 3))

    def points_base(self) -> tuple[np.ndarray, np.ndarray]:
        """All finite points ``(P, 3)`` float64 in the base frame and their labels ``(P,)``."""
        pts, labs = [], []
        for frame, cloud in self.clouds.items():
            ok = np.isfinite(cloud).all(axis=1)
            t = self.calibration.transform(frame)
            pts.append(cloud[ok].astype(np.float64) @ t[:3, :3].T + t[:3, 3])
            labs.append(self.labels[frame][ok])
        return np.concatenate(pts), np.concatenate(labs)


def look_at(eye: Sequence[float], target: Sequence[float]) -> np.ndarray:
    """``(4, 4)`` pose of an optical-frame camera at ``eye`` looking at ``target`` (base ``z`` up).

    The optical frame has ``z`` along the view direction, ``x`` to the image right and ``y``
    down, so image "up" is as close to the base ``+z`` as the view allows.
    """
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:  # looking straight down: pick any right vector
        right = np.array([0.0, -1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose


def default_objects() -> dict[int, SceneObject]:
    """A mug (id 1, nearest the default workspace centre) and three clutter objects."""
    mug_c = np.array([0.55, 0.04])
    r_mug, h_mug = 0.04, 0.095
    # The handle: a C of capsules on the mug's +y side, from 2 cm to 8 cm high.
    arc = [(0.0, 0.02), (0.028, 0.028), (0.036, 0.05), (0.028, 0.072), (0.0, 0.08)]
    handle = []
    for (a0, z0), (a1, z1) in itertools.pairwise(arc):
        p0 = (mug_c[0], mug_c[1] + r_mug - 0.004 + a0, z0)
        p1 = (mug_c[0], mug_c[1] + r_mug - 0.004 + a1, z1)
        handle.append(("capsule", p0, p1, 0.0065))
    mug = SceneObject(
        1,
        "mug",
        (("tube", (*mug_c, 0.0), r_mug, h_mug), ("disc", (*mug_c, 0.006), r_mug), *handle),
    )
    box = SceneObject(2, "box", (("box", (0.40, -0.30, 0.0), (0.49, -0.22, 0.05)),))
    ball = SceneObject(3, "ball", (("capsule", (0.70, 0.27, 0.032), (0.70, 0.27, 0.032), 0.032),))
    cup = SceneObject(
        4, "cup", (("tube", (0.36, 0.25, 0.0), 0.033, 0.12), ("disc", (0.36, 0.25, 0.006), 0.033))
    )
    return {o.object_id: o for o in (mug, box, ball, cup)}


def default_camera_poses(target: Sequence[float] = (0.55, 0.0, 0.05)) -> list[np.ndarray]:
    """Three cameras around the table, 0.85 m from ``target`` horizontally, 0.55 m up."""
    target = np.asarray(target, dtype=np.float64)
    poses = []
    for azimuth in (0.15, 2.2, -2.0):
        eye = target + np.array([0.85 * np.cos(azimuth), 0.85 * np.sin(azimuth), 0.5])
        poses.append(look_at(eye, target))
    return poses


def render_scene(
    *,
    width: int = 640,
    height: int = 576,
    fov_deg: tuple[float, float] = (75.0, 65.0),
    camera_poses: Sequence[np.ndarray] | None = None,
    objects: dict[int, SceneObject] | None = None,
    depth_noise: float = 0.0015,
    dropout: float = 0.02,
    flying_pixels: float = 0.003,
    max_range: float = 5.0,
    base_frame: str = "panda_link0",
    seed: int = 0,
) -> SyntheticScene:
    """Ray-cast the scene into one depth cloud per camera.

    Args:
        width, height: image size (a Femto Bolt / Azure Kinect NFOV mode is 640 x 576).
        fov_deg: horizontal and vertical field of view.
        camera_poses: ``(4, 4)`` camera poses in the base frame; :func:`default_camera_poses`.
        objects: the objects; :func:`default_objects`.
        depth_noise: depth standard deviation at 1 m in metres; it grows with range squared.
        dropout: fraction of pixels with no depth (NaN).
        flying_pixels: fraction of pixels whose depth is pulled towards the camera at random.
        max_range: returns farther than this are NaN.
        seed: the noise seed.
    """
    rng = np.random.default_rng(seed)
    poses = list(camera_poses) if camera_poses is not None else default_camera_poses()
    objects = dict(objects) if objects is not None else default_objects()
    fx = (width / 2) / np.tan(np.radians(fov_deg[0]) / 2)
    fy = (height / 2) / np.tan(np.radians(fov_deg[1]) / 2)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_cam = np.stack(
        [(u.ravel() - width / 2) / fx, (v.ravel() - height / 2) / fy, np.ones(u.size)], axis=1
    )
    background = (
        ("rect", 0.0, _TABLE_X, _TABLE_Y),
        ("rect", _FLOOR_Z, (-3.0, 3.0), (-3.0, 3.0)),
        ("box", (-1.6, -2.0, _FLOOR_Z), (-1.5, 2.0, 2.0)),
        ("box", (2.5, -2.0, _FLOOR_Z), (2.6, 2.0, 2.0)),
        ("box", (-1.6, -2.0, _FLOOR_Z), (2.6, -1.9, 2.0)),
        ("box", (-1.6, 1.9, _FLOOR_Z), (2.6, 2.0, 2.0)),
        ("tube", (0.0, 0.0, 0.0), 0.09, 0.4),
        ("disc", (0.0, 0.0, 0.4), 0.09),
    )
    clouds: dict[str, np.ndarray] = {}
    labels: dict[str, np.ndarray] = {}
    cameras = []
    for k, pose in enumerate(poses):
        frame = f"camera_{k}_depth_optical_frame"
        origin = pose[:3, 3]
        # Directions with unit optical-axis component, so the ray parameter is the depth.
        dirs = rays_cam @ pose[:3, :3].T
        depth = np.full(len(dirs), np.inf)
        label = np.full(len(dirs), LABEL_NONE, dtype=np.int32)
        for prim in background:
            t = _cast(prim, origin, dirs)
            closer = t < depth
            depth[closer], label[closer] = t[closer], LABEL_BACKGROUND
        for obj in objects.values():
            for prim in obj.primitives:
                t = _cast(prim, origin, dirs)
                closer = t < depth
                depth[closer], label[closer] = t[closer], obj.object_id
        hit = np.isfinite(depth) & (depth <= max_range)
        depth[~hit] = 0.0
        depth = depth + rng.normal(0.0, 1.0, depth.shape) * depth_noise * depth**2
        flying = hit & (rng.random(depth.shape) < flying_pixels)
        depth[flying] *= rng.uniform(0.3, 0.97, int(flying.sum()))
        label[flying] = LABEL_NOISE
        missing = ~hit | (rng.random(depth.shape) < dropout)
        depth[missing] = np.nan
        label[missing] = LABEL_NONE
        clouds[frame] = (rays_cam * depth[:, None]).astype(np.float32)
        labels[frame] = label
        q = matrix_to_quaternion(pose[:3, :3])
        cameras.append(CameraExtrinsics.from_pose(f"camera_{k}", frame, origin, q))
    return SyntheticScene(
        clouds=clouds,
        labels=labels,
        calibration=Calibration(base_frame, cameras),
        objects=objects,
        width=width,
        height=height,
        base_frame=base_frame,
    )


def _cast(prim: tuple, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray parameter of the first hit of rays ``origin + t * dirs`` ``(R, 3)``; inf for misses.

    Primitives: ``("rect", z, (x0, x1), (y0, y1))`` horizontal rectangle; ``("disc", centre,
    r)`` horizontal disc; ``("tube", base_centre, r, h)`` open vertical cylinder wall (both the
    outside and, through the open top, the inside are visible); ``("capsule", p0, p1, r)``;
    ``("box", lo, hi)`` axis-aligned box.
    """
    kind = prim[0]
    ox, oy, oz = origin
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind in ("rect", "disc"):
            if kind == "rect":
                z = prim[1]
            else:
                z = prim[1][2]
            t = (z - oz) / dz
            x, y = ox + t * dx, oy + t * dy
            if kind == "rect":
                (x0, x1), (y0, y1) = prim[2], prim[3]
                ok = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
            else:
                cx, cy, _ = prim[1]
                ok = (x - cx) ** 2 + (y - cy) ** 2 <= prim[2] ** 2
            return np.where(ok & (t > 0), t, np.inf)
        if kind == "tube":
            (cx, cy, z0), r, h = prim[1], prim[2], prim[3]
            px, py = ox - cx, oy - cy
            a = dx * dx + dy * dy
            b = 2 * (px * dx + py * dy)
            c = px * px + py * py - r * r
            disc = b * b - 4 * a * c
            sq = np.sqrt(np.maximum(disc, 0.0))
            best = np.full(len(dirs), np.inf)
            for t in ((-b - sq) / (2 * a), (-b + sq) / (2 * a)):
                z = oz + t * dz
                ok = (disc >= 0) & (t > 0) & (z >= z0) & (z <= z0 + h) & (t < best)
                best[ok] = t[ok]
            return best
        if kind == "capsule":
            p0, p1, r = np.asarray(prim[1]), np.asarray(prim[2]), prim[3]
            best = _sphere(origin, dirs, p0, r)
            best = np.minimum(best, _sphere(origin, dirs, p1, r))
            axis = p1 - p0
            length = np.linalg.norm(axis)
            if length > 0:
                best = np.minimum(best, _cylinder(origin, dirs, p0, axis / length, length, r))
            return best
        if kind == "box":
            lo, hi = np.asarray(prim[1]), np.asarray(prim[2])
            t0 = (lo - origin) / dirs
            t1 = (hi - origin) / dirs
            tmin = np.minimum(t0, t1).max(axis=1)
            tmax = np.maximum(t0, t1).min(axis=1)
            return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
    raise ValueError(f"unknown primitive {kind!r}")


def _sphere(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, r: float) -> np.ndarray:
    p = origin - centre
    a = np.einsum("ij,ij->i", dirs, dirs)
    b = 2 * dirs @ p
    c = p @ p - r * r
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _cylinder(
    origin: np.ndarray, dirs: np.ndarray, p0: np.ndarray, axis: np.ndarray, length: float, r: float
) -> np.ndarray:
    p = origin - p0
    d_perp = dirs - np.outer(dirs @ axis, axis)
    p_perp = p - (p @ axis) * axis
    a = np.einsum("ij,ij->i", d_perp, d_perp)
    b = 2 * d_perp @ p_perp
    c = p_perp @ p_perp - r * r
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    s = p @ axis + t * (dirs @ axis)
    return np.where((disc >= 0) & (t > 0) & (s >= 0) & (s <= length), t, np.inf)
