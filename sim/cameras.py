"""Three simulated RGB-D cameras around the workspace, like the paper's Femto Bolts.

Each camera renders PyBullet's depth buffer, linearises it to metric depth along the optical
axis, adds a Femto/Azure-Kinect-like noise model and marks invalid pixels (out of range,
grazing angles, background) as NaN. The colour image rendered with it is registered to the
depth pixel for pixel, as an RGB-D camera's colour-to-depth registered output is, and carries
its own sensor noise; invalid pixels keep their colour. Points are in the ROS optical frame of
the camera (x right, y down, z forward); ``T_base_camera`` maps them into the robot base frame
``panda_link0``. The projection matrix is built from the intrinsics ``K`` so that pixel
``(r, c)`` holds the point on the ray ``((c - cx) / fx, (r - cy) / fy, 1)`` exactly, with
the renderer's own pixel sampling position accounted for (TinyRenderer samples pixel
``(r, c)`` at NDC ``x = 2c/W - 1, y = 1 - 2(r+1)/H``, not at pixel centres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pybullet as p

from voxafford_core.config import check_positive, check_range, param
from voxafford_core.perception.calibration import (
    Calibration,
    CameraExtrinsics,
    save_calibration,
)


@dataclass
class CameraConfig:
    """One RGB-D camera: image size, intrinsics, range, and depth and colour noise."""

    width: int = param(640, description="Image width (pixels); Femto Bolt NFOV unbinned is 640")
    height: int = param(576, description="Image height (pixels); Femto Bolt NFOV unbinned is 576")
    fx: float = param(504.0, description="Focal length x (pixels) at the configured width")
    fy: float = param(504.0, description="Focal length y (pixels) at the configured height")
    cx: float = param(320.0, description="Principal point x (pixels)")
    cy: float = param(288.0, description="Principal point y (pixels)")
    min_range: float = param(0.25, description="Nearest valid depth (m)")
    max_range: float = param(3.86, description="Farthest valid depth (m)")
    noise_sigma0: float = param(0.0012, description="Depth noise standard deviation at 0 m (m)")
    noise_sigma_z2: float = param(0.001, description="Depth noise growth per m^2 of depth (m/m^2)")
    grazing_angle_deg: float = param(
        80.0, description="Surface angle beyond which pixels are invalid"
    )
    dropout: float = param(0.002, description="Fraction of valid pixels randomly invalidated")
    colour_noise: float = param(
        2.0, description="Colour noise standard deviation (8-bit levels, per channel)"
    )

    def __post_init__(self) -> None:
        check_range("CameraConfig", "width", self.width, 16, 4096)
        check_range("CameraConfig", "height", self.height, 16, 4096)
        for name in ("fx", "fy", "min_range"):
            check_positive("CameraConfig", name, getattr(self, name))
        if not self.max_range > self.min_range:
            raise ValueError("CameraConfig.max_range must exceed min_range")
        check_range("CameraConfig", "noise_sigma0", self.noise_sigma0, 0.0, 0.1)
        check_range("CameraConfig", "noise_sigma_z2", self.noise_sigma_z2, 0.0, 0.1)
        check_range("CameraConfig", "grazing_angle_deg", self.grazing_angle_deg, 1.0, 90.0)
        check_range("CameraConfig", "dropout", self.dropout, 0.0, 0.5)
        check_range("CameraConfig", "colour_noise", self.colour_noise, 0.0, 64.0)

    def scaled(self, width: int, height: int) -> CameraConfig:
        """The same camera at another resolution (intrinsics scaled)."""
        sx, sy = width / self.width, height / self.height
        kwargs = {k: getattr(self, k) for k in self.__dataclass_fields__}
        kwargs.update(
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=self.cx * sx,
            cy=self.cy * sy,
        )
        return CameraConfig(**kwargs)


@dataclass
class CameraRigConfig:
    """The camera rig: shared camera model, and each camera's placement around the workspace.

    Camera ``i`` sits at ``distances[i]`` from ``look_at`` at ``azimuths_deg[i]`` (about the
    base z axis, 0 = along +x, away from the robot) and ``elevations_deg[i]`` above the table
    plane, looking at ``look_at``.
    """

    camera: CameraConfig = param(
        description="Image size, intrinsics, range and noise", factory=CameraConfig
    )
    names: tuple[str, ...] = param(("camera_0", "camera_1", "camera_2"), description="Camera names")
    # 120 degrees apart; none straight behind the robot, where the arm would block the view.
    azimuths_deg: tuple[float, ...] = param(
        (0.0, 120.0, 240.0), description="Camera azimuths (deg)"
    )
    elevations_deg: tuple[float, ...] = param(
        (40.0, 42.0, 42.0), description="Camera elevations (deg)"
    )
    distances: tuple[float, ...] = param((0.75, 0.72, 0.72), description="Distances to look_at (m)")
    look_at: tuple[float, ...] = param(
        (0.52, 0.0, 0.05), description="Point the cameras aim at (base frame, m)"
    )
    near: float = param(0.05, description="OpenGL near plane (m)")
    far: float = param(5.0, description="OpenGL far plane (m)")

    def __post_init__(self) -> None:
        n = len(self.names)
        if n == 0:
            raise ValueError("CameraRigConfig.names needs at least one camera")
        for name in ("azimuths_deg", "elevations_deg", "distances"):
            setattr(self, name, tuple(float(v) for v in getattr(self, name)))
            if len(getattr(self, name)) != n:
                raise ValueError(f"CameraRigConfig.{name} needs one entry per camera ({n})")
        self.names = tuple(self.names)
        if any(not 0.0 <= e <= 90.0 for e in self.elevations_deg):
            raise ValueError("CameraRigConfig.elevations_deg must lie in [0, 90]")
        if any(d <= 0 for d in self.distances):
            raise ValueError("CameraRigConfig.distances must be > 0")
        if len(self.look_at) != 3:
            raise ValueError("CameraRigConfig.look_at must be (x, y, z)")
        check_positive("CameraRigConfig", "near", self.near)
        if not self.far > self.near:
            raise ValueError("CameraRigConfig.far must exceed near")


@dataclass
class DepthFrame:
    """One rendered RGB-D frame.

    ``depth (H, W)`` float32 metres along the optical axis, NaN where invalid;
    ``points_camera (H*W, 3)`` float32 organised (row-major) in the optical frame, NaN where
    invalid; ``seg (H, W)`` int32 PyBullet body ids (-1 background); ``K (3, 3)``;
    ``T_base_camera (4, 4)`` optical frame → base frame; ``colours (H*W, 3)`` uint8 RGB of each
    point, row-major like ``points_camera``, kept where the point is NaN (white background).
    """

    name: str
    depth: np.ndarray
    points_camera: np.ndarray
    seg: np.ndarray
    K: np.ndarray
    T_base_camera: np.ndarray
    colours: np.ndarray

    def points_base(self, valid_only: bool = True) -> np.ndarray:
        """Points ``(M, 3)`` in the base frame (only the valid ones by default)."""
        pts = self.points_camera
        if valid_only:
            pts = pts[np.all(np.isfinite(pts), axis=1)]
        return (pts @ self.T_base_camera[:3, :3].T + self.T_base_camera[:3, 3]).astype(np.float32)


def look_at_optical(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``T (4, 4)`` of an optical frame at ``eye`` looking at ``target`` (z forward, y down)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.stack([x, y, z], axis=1)
    t[:3, 3] = eye
    return t


def camera_pose(
    azimuth_deg: float, elevation_deg: float, distance: float, look_at: np.ndarray
) -> np.ndarray:
    """``T_base_camera (4, 4)`` of a camera placed by azimuth, elevation and distance."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    offset = distance * np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )
    return look_at_optical(np.asarray(look_at) + offset, np.asarray(look_at, dtype=float))


def intrinsics(cam: CameraConfig) -> np.ndarray:
    return np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])


def projection_matrix(
    cam: CameraConfig, near: float, far: float, pixel_offset: tuple[float, float]
) -> list[float]:
    """Column-major OpenGL projection such that sampled pixel ``(r, c)`` lies on K's ray.

    The renderer samples pixel ``(r, c)`` at NDC ``x = 2(c + ox)/W - 1``,
    ``y = 1 - 2(r + oy)/H`` with ``(ox, oy) = pixel_offset``.
    """
    w, h = cam.width, cam.height
    ox, oy = pixel_offset
    # x_ndc = A x/z + B must equal 2(c + ox)/W - 1 where x/z = (c - cx)/fx.
    ax, bx = 2 * cam.fx / w, 2 * (cam.cx + ox) / w - 1
    # y_ndc (GL, y up) must equal 1 - 2(r + oy)/H where y_opt/z = (r - cy)/fy.
    ay, by = 2 * cam.fy / h, 1 - 2 * (cam.cy + oy) / h
    m = np.zeros((4, 4))
    m[0, 0], m[0, 2] = ax, -bx
    m[1, 1], m[1, 2] = ay, -by
    m[2, 2], m[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
    m[3, 2] = -1.0
    return m.T.reshape(-1).tolist()


def view_matrix(t_world_camera: np.ndarray) -> list[float]:
    """Column-major OpenGL view matrix of an optical-frame pose (GL camera: y up, z back)."""
    gl = t_world_camera.copy()
    gl[:3, 1] *= -1
    gl[:3, 2] *= -1
    return np.linalg.inv(gl).T.reshape(-1).tolist()


class CameraRig:
    """Renders the rig's cameras in one PyBullet client.

    ``seed`` seeds the noise: depth noise and dropout come from ``rng``, colour noise from a
    stream of its own, so that a seed's depth is the same whatever the colour noise.
    """

    # NDC sampling offsets per renderer: TinyRenderer's quirk; the OpenGL (EGL) renderer
    # samples pixel centres.
    PIXEL_OFFSETS: ClassVar[dict[str, tuple[float, float]]] = {
        "tiny": (0.0, 1.0),
        "egl": (0.5, 0.5),
    }

    def __init__(
        self,
        client: int,
        config: CameraRigConfig,
        t_world_base: np.ndarray,
        renderer: str = "tiny",
        seed: int = 0,
    ) -> None:
        if renderer not in self.PIXEL_OFFSETS:
            raise ValueError(
                f"renderer must be one of {list(self.PIXEL_OFFSETS)}, got {renderer!r}"
            )
        self.client = client
        self.config = config
        self.renderer = renderer
        self.t_world_base = np.asarray(t_world_base, dtype=float)
        self.rng = np.random.default_rng(seed)
        # Spawned, not drawn from ``rng``: colour draws in ``rng`` would shift the depth noise
        # of every later frame.
        self.colour_rng = self.rng.spawn(1)[0]
        self.poses = [
            camera_pose(a, e, d, np.asarray(config.look_at))
            for a, e, d in zip(config.azimuths_deg, config.elevations_deg, config.distances)
        ]

    @property
    def names(self) -> list[str]:
        return list(self.config.names)

    def render(self, index: int, noise: bool = True) -> DepthFrame:
        """Render camera ``index``; ``noise=False`` gives the exact (ideal) depth and colour."""
        cam = self.config.camera
        t_base_cam = self.poses[index]
        near, far = self.config.near, self.config.far
        proj = projection_matrix(cam, near, far, self.PIXEL_OFFSETS[self.renderer])
        view = view_matrix(self.t_world_base @ t_base_cam)
        renderer = p.ER_BULLET_HARDWARE_OPENGL if self.renderer == "egl" else p.ER_TINY_RENDERER
        _, _, rgba, zbuf, seg = p.getCameraImage(
            cam.width,
            cam.height,
            view,
            proj,
            renderer=renderer,
            physicsClientId=self.client,
        )
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(cam.height, cam.width)
        seg = np.asarray(seg, dtype=np.int32).reshape(cam.height, cam.width)
        # RGBA (H, W, 4) uint8, or a flat list where pybullet was built without numpy.
        colours = np.asarray(rgba, dtype=np.uint8).reshape(-1, 4)[:, :3]
        depth = far * near / (far - (far - near) * zbuf)
        valid = (zbuf < 1.0 - 1e-7) & (depth >= cam.min_range) & (depth <= cam.max_range)
        rays = self._rays(cam)
        if noise:
            valid &= self._not_grazing(depth, rays, cam)
            sigma = cam.noise_sigma0 + cam.noise_sigma_z2 * depth**2
            depth = depth + self.rng.normal(size=depth.shape) * sigma
            if cam.dropout > 0:
                valid &= self.rng.random(depth.shape) >= cam.dropout
            if cam.colour_noise > 0:
                shot = self.colour_rng.standard_normal(colours.shape, dtype=np.float32)
                colours = np.rint(colours + cam.colour_noise * shot).clip(0, 255)
        colours = np.ascontiguousarray(colours, dtype=np.uint8)
        depth = np.where(valid, depth, np.nan).astype(np.float32)
        pts = (rays * depth[..., None]).reshape(-1, 3).astype(np.float32)
        return DepthFrame(
            self.config.names[index], depth, pts, seg, intrinsics(cam), t_base_cam.copy(), colours
        )

    def render_all(self, noise: bool = True) -> list[DepthFrame]:
        return [self.render(i, noise) for i in range(len(self.config.names))]

    @staticmethod
    def _rays(cam: CameraConfig) -> np.ndarray:
        """Ray directions ``(H, W, 3)`` with unit z for every pixel."""
        c, r = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
        return np.stack(
            [(c - cam.cx) / cam.fx, (r - cam.cy) / cam.fy, np.ones_like(c, dtype=float)], axis=-1
        )

    @staticmethod
    def _not_grazing(depth: np.ndarray, rays: np.ndarray, cam: CameraConfig) -> np.ndarray:
        """Pixels whose surface (normal from depth gradients) is not seen at a grazing angle."""
        pts = rays * depth[..., None]
        du = np.zeros_like(pts)
        dv = np.zeros_like(pts)
        du[:, 1:-1] = pts[:, 2:] - pts[:, :-2]
        dv[1:-1] = pts[2:] - pts[:-2]
        normal = np.cross(du, dv)
        norm = np.linalg.norm(normal, axis=-1)
        view = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
        cos = np.abs(np.einsum("hwk,hwk->hw", normal, view)) / np.maximum(norm, 1e-12)
        # Depth discontinuities give huge gradients: treat them (flying pixels) as grazing too.
        ok = cos >= math.cos(math.radians(cam.grazing_angle_deg))
        ok[norm == 0] = True
        return ok


def optical_frame(name: str) -> str:
    """The ``frame_id`` of camera ``name``'s clouds."""
    return f"{name}_optical_frame"


def rig_calibration(rig: CameraRig, base_frame: str = "panda_link0") -> Calibration:
    """The rig's extrinsics as the perception front end reads them (see :func:`optical_frame`)."""
    return Calibration(
        base_frame,
        [
            CameraExtrinsics(name, optical_frame(name), t)
            for name, t in zip(rig.config.names, rig.poses)
        ],
    )


def write_calibration_yaml(
    path: str, rig: CameraRig, base_frame: str = "panda_link0"
) -> Calibration:
    """Write the rig's calibration file (schema: ``voxafford_core.perception.calibration``)."""
    calibration = rig_calibration(rig, base_frame)
    save_calibration(calibration, path)
    return calibration
