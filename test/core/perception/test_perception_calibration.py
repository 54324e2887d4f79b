"""Calibration files: round trip, both pose forms, and clear errors on malformed entries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from voxafford_core.geometry import compose
from voxafford_core.perception import (
    Calibration,
    CalibrationError,
    CameraExtrinsics,
    UnknownFrameError,
    calibration_from_dict,
    load_calibration,
    save_calibration,
)

Q_90Z = [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]  # 90 degrees about z


def _calibration() -> Calibration:
    rng = np.random.default_rng(3)
    cams = []
    for k in range(3):
        q = rng.normal(size=4)
        cams.append(
            CameraExtrinsics.from_pose(
                f"camera_{k}", f"camera_{k}_optical", rng.normal(size=3), q / np.linalg.norm(q)
            )
        )
    return Calibration("panda_link0", cams)


def _entry(**pose: object) -> dict:
    return {
        "base_frame": "panda_link0",
        "cameras": {"cam": {"frame_id": "cam_optical", "T_base_camera": pose}},
    }


def test_save_load_round_trip(tmp_path: Path) -> None:
    cal = _calibration()
    path = tmp_path / "calibration.yaml"
    save_calibration(cal, path)
    loaded = load_calibration(path)
    assert loaded.base_frame == "panda_link0"
    assert loaded.frame_ids == cal.frame_ids
    for a, b in zip(cal.cameras, loaded.cameras):
        assert a.name == b.name
        np.testing.assert_allclose(a.T_base_camera, b.T_base_camera, atol=1e-12)
    # Saving again gives the same numbers (to rounding): nothing drifts.
    again = tmp_path / "again.yaml"
    save_calibration(loaded, again)
    first, second = yaml.safe_load(path.read_text()), yaml.safe_load(again.read_text())
    for name, entry in first["cameras"].items():
        other = second["cameras"][name]
        assert other["frame_id"] == entry["frame_id"]
        for key in ("translation", "rotation_xyzw"):
            np.testing.assert_allclose(
                other["T_base_camera"][key], entry["T_base_camera"][key], atol=1e-12
            )


def test_quaternion_and_matrix_forms() -> None:
    cal = calibration_from_dict(_entry(translation=[1.0, 2.0, 3.0], rotation_xyzw=Q_90Z))
    t = cal.transform("cam_optical")
    np.testing.assert_allclose(t @ [1.0, 0.0, 0.0, 1.0], [1.0, 3.0, 3.0, 1.0], atol=1e-12)
    matrix = compose([1.0, 2.0, 3.0], Q_90Z).tolist()
    cal2 = calibration_from_dict(_entry(matrix=matrix))
    np.testing.assert_allclose(cal2.transform("cam_optical"), t, atol=1e-12)
    both = calibration_from_dict(
        _entry(translation=[1.0, 2.0, 3.0], rotation_xyzw=Q_90Z, matrix=matrix)
    )
    np.testing.assert_allclose(both.transform("cam_optical"), t, atol=1e-12)


def test_base_frame_is_identity_and_unknown_frames_raise() -> None:
    cal = _calibration()
    np.testing.assert_array_equal(cal.transform("panda_link0"), np.eye(4))
    assert "camera_1_optical" in cal and "panda_link0" in cal and "nope" not in cal
    with pytest.raises(UnknownFrameError, match=r"no calibration for frame 'nope'.*camera_0"):
        cal.transform("nope")


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ([1, 2], "expected a mapping"),
        ({"cameras": {}}, "base_frame"),
        ({"base_frame": "b", "cameras": {}}, "'cameras' must map"),
        ({"base_frame": "b", "cameras": {"c": {"T_base_camera": {}}}}, "frame_id"),
        ({"base_frame": "b", "cameras": {"c": {"frame_id": "f"}}}, "T_base_camera"),
        ({"base_frame": "b", "extra": 1, "cameras": {}}, "unknown keys"),
        (_entry(translation=[0, 0, 0]), "not rotation_xyzw"),
        (_entry(rotation_xyzw=[0, 0, 0, 1]), "not translation"),
        (_entry(translation=[0, 0], rotation_xyzw=[0, 0, 0, 1]), "translation must be a list of 3"),
        (_entry(translation=[0, 0, "x"], rotation_xyzw=[0, 0, 0, 1]), "list of 3 numbers"),
        (_entry(translation=[0, 0, 0], rotation_xyzw=[0, 0, 0, 2]), "unit quaternion.*2.000000"),
        (_entry(translation=[0, 0, 0], rotation_xyzw=[0, 0, 0, float("nan")]), "finite"),
        (_entry(matrix=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "4 rows of 4"),
        (
            _entry(matrix=[[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
            "not orthonormal",
        ),
        (
            _entry(matrix=[[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
            "not orthonormal",
        ),
        (_entry(matrix=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]), "last row"),
        (
            _entry(translation=[1, 0, 0], rotation_xyzw=[0, 0, 0, 1], matrix=np.eye(4).tolist()),
            "disagree",
        ),
        (_entry(), "needs translation"),
        (_entry(quaternion=[0, 0, 0, 1]), "unknown keys"),
    ],
)
def test_malformed_entries_raise_clear_errors(data: object, match: str) -> None:
    with pytest.raises(CalibrationError, match=match):
        calibration_from_dict(data)


def test_duplicate_frames_rejected() -> None:
    data = {
        "base_frame": "b",
        "cameras": {
            "a": {"frame_id": "f", "T_base_camera": {"matrix": np.eye(4).tolist()}},
            "c": {"frame_id": "f", "T_base_camera": {"matrix": np.eye(4).tolist()}},
        },
    }
    with pytest.raises(CalibrationError, match="both use frame_id 'f'"):
        calibration_from_dict(data)


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cameras: [unclosed\n")
    with pytest.raises(CalibrationError, match="cannot read calibration file"):
        load_calibration(bad)
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("base_frame: b\ncameras:\n  c:\n    frame_id: f\n    T_base_camera: {}\n")
    with pytest.raises(CalibrationError, match=r"wrong.yaml: camera 'c'"):
        load_calibration(wrong)


def test_with_camera_replaces_by_frame() -> None:
    cal = _calibration()
    new = CameraExtrinsics("camera_0", "camera_0_optical", np.eye(4))
    replaced = cal.with_camera(new)
    np.testing.assert_array_equal(replaced.transform("camera_0_optical"), np.eye(4))
    assert replaced.frame_ids == cal.frame_ids
    assert replaced != cal
