"""sensor_msgs/CameraInfo <-> pinhole intrinsics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one camera.

    ``K`` is the ``(3, 3)`` camera matrix, ``D`` the distortion coefficients of
    ``distortion_model`` (empty for an ideal pinhole), ``width`` x ``height`` pixels.
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        k = np.asarray(self.K, dtype=np.float64)
        if k.shape != (3, 3) or not np.isfinite(k).all():
            raise ValueError(f"K must be a finite (3, 3) matrix, got {k.shape}")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={k[0, 0]}, fy={k[1, 1]}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "K", k)
        object.__setattr__(self, "D", np.asarray(self.D, dtype=np.float64).reshape(-1))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])


def camera_info_to_intrinsics(msg: CameraInfo) -> CameraIntrinsics:
    """CameraInfo -> :class:`CameraIntrinsics`. Raises ``ValueError`` on an uncalibrated camera."""
    k = np.asarray(msg.k, dtype=np.float64)
    if k.size != 9:
        raise ValueError(f"CameraInfo.k must have 9 elements, got {k.size}")
    if not k.any():
        raise ValueError(
            f"CameraInfo of frame {msg.header.frame_id!r} has an all-zero K: the camera is "
            "not calibrated"
        )
    return CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        K=k.reshape(3, 3),
        D=np.asarray(msg.d, dtype=np.float64),
        distortion_model=msg.distortion_model or "plumb_bob",
    )


def intrinsics_to_camera_info(
    intrinsics: CameraIntrinsics, header: Header | None = None
) -> CameraInfo:
    """:class:`CameraIntrinsics` -> CameraInfo with identity rectification and ``P = [K | 0]``."""
    msg = CameraInfo()
    if header is not None:
        msg.header = header
    msg.width = intrinsics.width
    msg.height = intrinsics.height
    msg.distortion_model = intrinsics.distortion_model
    msg.d = [float(v) for v in intrinsics.D]
    msg.k = [float(v) for v in intrinsics.K.reshape(-1)]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = np.zeros((3, 4))
    p[:, :3] = intrinsics.K
    msg.p = [float(v) for v in p.reshape(-1)]
    return msg
