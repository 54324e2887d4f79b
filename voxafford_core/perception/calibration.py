"""Camera extrinsics: where each depth camera sits in the robot's base frame.

The calibration file is YAML::

    base_frame: panda_link0              # frame every camera pose is expressed in
    cameras:
      camera_0:                          # a name for people and logs (any string)
        frame_id: camera_0_depth_optical_frame   # header.frame_id of that camera's clouds
        T_base_camera:                   # pose of the camera frame in base_frame
          translation: [0.95, 0.12, 0.55]         # metres
          rotation_xyzw: [0.61, 0.60, -0.36, -0.37]  # unit quaternion (x, y, z, w), ROS order
      camera_1:
        frame_id: camera_1_depth_optical_frame
        T_base_camera:
          matrix:                        # or a 4 x 4 homogeneous matrix, row-major
            - [1.0, 0.0, 0.0, 0.5]
            - [0.0, 1.0, 0.0, 0.0]
            - [0.0, 0.0, 1.0, 0.8]
            - [0.0, 0.0, 0.0, 1.0]

``T_base_camera`` maps camera-frame points to the base frame: ``p_base = R p_cam + t``. It may
give ``translation`` + ``rotation_xyzw`` or ``matrix``; if it gives both they must agree (to
0.1 mm and 1e-4 in rotation). A quaternion must have unit norm (to 1e-3; it is then
normalised) and a matrix an orthonormal rotation with determinant +1 (to 1e-4) and last row
``[0, 0, 0, 1]``. Frame ids must be unique. :func:`save_calibration` writes the
``translation`` + ``rotation_xyzw`` form, which :func:`load_calibration` reads back to
within 1e-12 (floats are written with full precision). Every problem raises
:class:`CalibrationError` naming the file, the camera and the key.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml

from voxafford_core.geometry import check_homogeneous, compose, matrix_to_quaternion
from voxafford_core.perception.errors import CalibrationError, UnknownFrameError

_QUAT_NORM_TOL = 1e-3
_AGREE_TRANSLATION_TOL = 1e-4
_AGREE_ROTATION_TOL = 1e-4


@dataclass(frozen=True)
class CameraExtrinsics:
    """One camera: a ``name``, the ``frame_id`` of its clouds and ``T_base_camera`` ``(4, 4)``."""

    name: str
    frame_id: str
    T_base_camera: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise CalibrationError(f"camera {self.name!r}: frame_id must be a non-empty string")
        try:
            matrix = check_homogeneous(self.T_base_camera)
        except ValueError as exc:
            raise CalibrationError(f"camera {self.name!r}: T_base_camera: {exc}") from None
        matrix.setflags(write=False)
        object.__setattr__(self, "T_base_camera", matrix)

    @classmethod
    def from_pose(
        cls, name: str, frame_id: str, translation: Iterable[float], rotation_xyzw: Iterable[float]
    ) -> CameraExtrinsics:
        """Build from a translation ``(3,)`` and a unit quaternion ``(x, y, z, w)``."""
        t = _vector(translation, 3, f"camera {name!r}: translation")
        q = _vector(rotation_xyzw, 4, f"camera {name!r}: rotation_xyzw")
        _check_unit(q, f"camera {name!r}: rotation_xyzw")
        return cls(name, frame_id, compose(t, q))


class Calibration:
    """The extrinsics of every camera, looked up by the ``frame_id`` of a cloud."""

    def __init__(self, base_frame: str, cameras: Iterable[CameraExtrinsics]) -> None:
        if not isinstance(base_frame, str) or not base_frame:
            raise CalibrationError("base_frame must be a non-empty string")
        self.base_frame = base_frame
        self._by_frame: dict[str, CameraExtrinsics] = {}
        for cam in cameras:
            if cam.frame_id in self._by_frame:
                other = self._by_frame[cam.frame_id].name
                raise CalibrationError(
                    f"cameras {other!r} and {cam.name!r} both use frame_id {cam.frame_id!r}; "
                    "each camera needs its own frame"
                )
            self._by_frame[cam.frame_id] = cam

    @property
    def cameras(self) -> list[CameraExtrinsics]:
        return list(self._by_frame.values())

    @property
    def frame_ids(self) -> list[str]:
        return list(self._by_frame)

    def __contains__(self, frame_id: object) -> bool:
        return frame_id == self.base_frame or frame_id in self._by_frame

    def transform(self, frame_id: str) -> np.ndarray:
        """``(4, 4)`` ``T_base_frame``: identity for the base frame itself.

        Raises:
            UnknownFrameError: the frame is neither the base frame nor a calibrated camera.
        """
        if frame_id == self.base_frame:
            return np.eye(4)
        try:
            return self._by_frame[frame_id].T_base_camera
        except (KeyError, TypeError):
            raise UnknownFrameError(
                f"no calibration for frame {frame_id!r}; calibrated frames are "
                f"{sorted(self._by_frame)} (base frame {self.base_frame!r}). Add the camera to "
                "the calibration file or fix the driver's frame_id"
            ) from None

    def with_camera(self, camera: CameraExtrinsics) -> Calibration:
        """A copy with ``camera`` added, or replacing the camera of the same frame id."""
        cams = {c.frame_id: c for c in self.cameras}
        cams[camera.frame_id] = camera
        return Calibration(self.base_frame, cams.values())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Calibration):
            return NotImplemented
        if self.base_frame != other.base_frame or self.frame_ids != other.frame_ids:
            return False
        return all(
            a.name == b.name and np.array_equal(a.T_base_camera, b.T_base_camera)
            for a, b in zip(self.cameras, other.cameras)
        )

    def __repr__(self) -> str:
        return f"Calibration(base_frame={self.base_frame!r}, frames={self.frame_ids})"


def calibration_from_dict(data: Any, source: str = "calibration") -> Calibration:
    """Parse the YAML schema above (already loaded into Python objects)."""
    if not isinstance(data, Mapping):
        raise CalibrationError(
            f"{source}: expected a mapping with 'base_frame' and 'cameras', got "
            f"{type(data).__name__}"
        )
    unknown = sorted(set(map(str, data)) - {"base_frame", "cameras"})
    if unknown:
        raise CalibrationError(f"{source}: unknown keys {unknown}; expected base_frame, cameras")
    base = data.get("base_frame")
    if not isinstance(base, str) or not base:
        raise CalibrationError(f"{source}: 'base_frame' must be a non-empty string, got {base!r}")
    cams = data.get("cameras")
    if not isinstance(cams, Mapping) or not cams:
        raise CalibrationError(
            f"{source}: 'cameras' must map camera names to entries with frame_id and "
            f"T_base_camera, got {cams!r}"
        )
    cameras = []
    for name, entry in cams.items():
        where = f"{source}: camera {name!r}"
        if not isinstance(entry, Mapping):
            raise CalibrationError(f"{where}: expected a mapping, got {entry!r}")
        extra = sorted(set(map(str, entry)) - {"frame_id", "T_base_camera"})
        if extra:
            raise CalibrationError(
                f"{where}: unknown keys {extra}; expected frame_id, T_base_camera"
            )
        frame = entry.get("frame_id")
        if not isinstance(frame, str) or not frame:
            raise CalibrationError(f"{where}: 'frame_id' must be a non-empty string, got {frame!r}")
        pose = entry.get("T_base_camera")
        if not isinstance(pose, Mapping):
            raise CalibrationError(
                f"{where}: 'T_base_camera' must be a mapping with translation + rotation_xyzw "
                f"or matrix, got {pose!r}"
            )
        cameras.append(CameraExtrinsics(str(name), frame, _parse_pose(pose, where)))
    return Calibration(base, cameras)


def calibration_to_dict(calibration: Calibration) -> dict[str, Any]:
    """The YAML-ready dict of ``calibration`` (translation + ``rotation_xyzw`` form)."""
    cameras: dict[str, Any] = {}
    for cam in calibration.cameras:
        t = cam.T_base_camera
        cameras[cam.name] = {
            "frame_id": cam.frame_id,
            "T_base_camera": {
                "translation": [float(x) for x in t[:3, 3]],
                "rotation_xyzw": [float(x) for x in matrix_to_quaternion(t[:3, :3])],
            },
        }
    return {"base_frame": calibration.base_frame, "cameras": cameras}


def load_calibration(path: str | os.PathLike[str]) -> Calibration:
    """Read a calibration YAML file (schema in the module docstring)."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except FileNotFoundError:
        raise CalibrationError(
            f"calibration file {path!r} does not exist; set calibration_file to the YAML file "
            "of the camera extrinsics"
        ) from None
    except (OSError, yaml.YAMLError) as exc:
        raise CalibrationError(f"cannot read calibration file {path!r}: {exc}") from None
    return calibration_from_dict(data, source=path)


def save_calibration(calibration: Calibration, path: str | os.PathLike[str]) -> None:
    """Write ``calibration`` as YAML; :func:`load_calibration` reads it back (to 1e-12)."""
    text = "# Camera extrinsics for voxafford_core.perception (T_base_camera: p_base = R p + t)\n"
    text += yaml.safe_dump(calibration_to_dict(calibration), sort_keys=False)
    with open(os.fspath(path), "w", encoding="utf-8") as f:
        f.write(text)


def _parse_pose(pose: Mapping[str, Any], where: str) -> np.ndarray:
    extra = sorted(set(map(str, pose)) - {"translation", "rotation_xyzw", "matrix"})
    if extra:
        raise CalibrationError(
            f"{where}: T_base_camera has unknown keys {extra}; expected translation + "
            "rotation_xyzw, or matrix"
        )
    from_quat = None
    if "translation" in pose or "rotation_xyzw" in pose:
        if "translation" not in pose or "rotation_xyzw" not in pose:
            missing = "rotation_xyzw" if "translation" in pose else "translation"
            raise CalibrationError(
                f"{where}: T_base_camera gives one of translation and "
                f"rotation_xyzw but not {missing}; give both"
            )
        t = _vector(pose["translation"], 3, f"{where}: T_base_camera.translation")
        q = _vector(pose["rotation_xyzw"], 4, f"{where}: T_base_camera.rotation_xyzw")
        _check_unit(q, f"{where}: T_base_camera.rotation_xyzw")
        from_quat = compose(t, q)
    from_matrix = None
    if "matrix" in pose:
        m = pose["matrix"]
        rows = m if isinstance(m, list | tuple) else None
        if (
            rows is None
            or len(rows) != 4
            or any(not isinstance(r, list | tuple) or len(r) != 4 for r in rows)
        ):
            raise CalibrationError(f"{where}: T_base_camera.matrix must be 4 rows of 4 numbers")
        flat = [x for r in rows for x in r]
        values = _vector(flat, 16, f"{where}: T_base_camera.matrix").reshape(4, 4)
        try:
            from_matrix = check_homogeneous(values)
        except ValueError as exc:
            raise CalibrationError(f"{where}: T_base_camera.matrix: {exc}") from None
    if from_quat is None and from_matrix is None:
        raise CalibrationError(
            f"{where}: T_base_camera needs translation + rotation_xyzw, or matrix"
        )
    if from_quat is not None and from_matrix is not None:
        dt = np.abs(from_quat[:3, 3] - from_matrix[:3, 3]).max()
        dr = np.abs(from_quat[:3, :3] - from_matrix[:3, :3]).max()
        if dt > _AGREE_TRANSLATION_TOL or dr > _AGREE_ROTATION_TOL:
            raise CalibrationError(
                f"{where}: T_base_camera gives both a quaternion pose and a matrix and they "
                f"disagree (translation by {dt:.2e} m, rotation by {dr:.2e}); keep one"
            )
    return from_quat if from_quat is not None else from_matrix


def _vector(values: Any, n: int, where: str) -> np.ndarray:
    if isinstance(values, str | bytes) or not isinstance(values, Iterable):
        raise CalibrationError(f"{where} must be a list of {n} numbers, got {values!r}")
    items = list(values)
    if len(items) != n or not all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in items
    ):
        raise CalibrationError(f"{where} must be a list of {n} numbers, got {items!r}")
    out = np.asarray(items, dtype=np.float64)
    if not np.isfinite(out).all():
        raise CalibrationError(f"{where} must be finite, got {items!r}")
    return out


def _check_unit(q: np.ndarray, where: str) -> None:
    norm = float(np.linalg.norm(q))
    if not math.isclose(norm, 1.0, abs_tol=_QUAT_NORM_TOL):
        raise CalibrationError(
            f"{where} must be a unit quaternion (x, y, z, w); its norm is {norm:.6f}. "
            "The identity is [0, 0, 0, 1]"
        )
