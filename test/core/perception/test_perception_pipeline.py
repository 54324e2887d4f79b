"""The whole front end on clouds with known answers, and every bad-input failure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from perception_scenes import BOX_A, BOX_B, TABLE, tabletop

from voxafford_core.geometry import compose, invert
from voxafford_core.perception import (
    Calibration,
    CalibrationError,
    CameraExtrinsics,
    PerceptionConfig,
    PerceptionPipeline,
    PerceptionResult,
    save_calibration,
)
from voxafford_core.perception.synthetic import render_scene

BASE = "panda_link0"
T_CAM = compose([0.5, -0.6, 0.5], [0.3, -0.2, 0.6, 0.71])  # some oblique camera


def _rows(points: np.ndarray) -> set[bytes]:
    return set(map(bytes, np.ascontiguousarray(points, dtype=np.float32)))


def _pipeline(**kw: object) -> PerceptionPipeline:
    cam = CameraExtrinsics("cam", "cam_optical", T_CAM)
    return PerceptionPipeline(PerceptionConfig(**kw), Calibration(BASE, [cam]))


def test_plane_and_box_recovers_the_box_and_no_table() -> None:
    points, labels = tabletop()
    result = _pipeline().process({BASE: points})  # base-frame cloud: raw points stay exact
    assert result.success, result.message
    assert result.plane is not None and result.plane[2] > 0.999
    raw = _rows(result.raw_object_points())
    on_object = np.array([bytes(p) in raw for p in points])
    box = labels == BOX_A
    # A plane cut cannot tell the box's bottom voxel layer from the table: judge the rest.
    height = points @ result.plane[:3].astype(np.float32) + result.plane[3]
    clear = box & (height > PerceptionConfig().table_clearance + PerceptionConfig().voxel_size)
    assert on_object[clear].mean() > 0.95
    assert on_object[box].mean() > 0.90
    assert not on_object[labels == TABLE].any()
    # The model's input: voxel centroids, all on the box.
    obj = result.object_points
    assert obj.dtype == np.float32 and obj.shape[1] == 3
    assert np.all(np.abs(obj[:, :2] - [0.55, 0.05]) <= 0.031)
    assert obj[:, 2].max() <= 0.081
    assert set(result.timings) >= {"transform_crop", "voxelize", "plane", "cluster", "total"}


def test_camera_frame_cloud_is_transformed() -> None:
    points, _ = tabletop()
    t_cam_base = invert(T_CAM)
    cam_points = points.astype(np.float64) @ t_cam_base[:3, :3].T + t_cam_base[:3, 3]
    result = _pipeline().process({"cam_optical": cam_points.astype(np.float32)})
    assert result.success, result.message
    centroid = result.object_points.mean(axis=0)
    np.testing.assert_allclose(centroid[:2], [0.55, 0.05], atol=0.003)
    assert result.frames == ["cam_optical"]


def test_two_objects_nearest_largest_and_scored() -> None:
    boxes = (((0.53, 0.02), (0.05, 0.05, 0.06)), ((0.75, -0.3), (0.08, 0.08, 0.1)))
    points, labels = tabletop(boxes=boxes)
    near = points[labels == BOX_A]
    far = points[labels == BOX_B]

    def is_box(result: PerceptionResult, pts: np.ndarray) -> bool:
        return bool(
            np.allclose(result.object_points.mean(axis=0)[:2], pts.mean(axis=0)[:2], atol=0.01)
        )

    result = _pipeline().process({BASE: points})
    assert result.success and len(result.clusters) == 2
    assert is_box(result, near)
    assert len(result.clusters[0]) >= len(result.clusters[1])  # largest first
    assert is_box(_pipeline(target_selection="largest").process({BASE: points}), far)
    # A caller that wants the other object takes it; clusters and raw points follow.
    other = result.with_target(1 - result.object_index)
    assert is_box(other, far) and other.object_index == 1 - result.object_index
    assert len(other.raw_object_points()) > len(far) / 2
    assert is_box(result, near)  # the original is unchanged
    with pytest.raises(ValueError, match="not one of the 2 clusters"):
        result.with_target(2)


def test_stage_timings_add_up_to_the_total() -> None:
    points, _ = tabletop()
    ok = _pipeline().process({BASE: points})
    failed = _pipeline().process({"nowhere": points})
    for result in (ok, failed):
        stages = sum(v for k, v in result.timings.items() if k != "total")
        assert result.timings["total"] == pytest.approx(stages, rel=1e-9)
    assert list(ok.timings) == [
        "transform_crop", "voxelize", "plane", "colour", "outliers", "cluster", "select", "total"
    ]  # fmt: skip
    assert not failed.success and list(failed.timings) == ["failed", "total"]


def test_map_scores_onto_raw_points() -> None:
    points, _ = tabletop()
    result = _pipeline().process({BASE: points})
    obj = result.object_points
    scores = obj[:, 2] / obj[:, 2].max()  # any per-point score: here height
    raw = result.raw_object_points()
    mapped = result.map_scores(scores)
    assert mapped.shape == (len(raw),)
    # Each raw point carries its voxel's score: close to its own normalised height.
    np.testing.assert_allclose(mapped, raw[:, 2] / obj[:, 2].max(), atol=0.005 / obj[:, 2].max())
    with pytest.raises(ValueError, match="one score per object point"):
        result.map_scores(scores[:-1])


def test_synthetic_scene_finds_the_mug() -> None:
    scene = render_scene(width=320, height=288, seed=1)
    result = PerceptionPipeline(PerceptionConfig(), scene.calibration).process(scene.clouds)
    assert result.success, result.message
    assert len(result.clusters) == 4  # mug, box, ball, cup
    truth = scene.object_points_base(scene.target_id)
    np.testing.assert_allclose(
        result.object_points.mean(axis=0)[:2], truth.mean(axis=0)[:2], atol=0.01
    )


def test_calibration_file_from_config(tmp_path: Path) -> None:
    path = tmp_path / "cal.yaml"
    save_calibration(Calibration(BASE, [CameraExtrinsics("cam", "cam_optical", T_CAM)]), path)
    pipeline = PerceptionPipeline(PerceptionConfig(calibration_file=str(path)))
    assert pipeline.calibration.frame_ids == ["cam_optical"]
    with pytest.raises(CalibrationError, match="does not exist"):
        PerceptionPipeline(PerceptionConfig(calibration_file=str(tmp_path / "none.yaml")))
    with pytest.raises(CalibrationError, match="base_frame is 'world'"):
        PerceptionPipeline(PerceptionConfig(base_frame="world", calibration_file=str(path)))


# --- bad input: a result with success = False and a message, never an exception -------------


def _fails(result: PerceptionResult, match: str) -> None:
    assert isinstance(result, PerceptionResult)
    assert not result.success and result.object_index == -1
    assert match in result.message, result.message
    assert "total" in result.timings


def test_no_clouds() -> None:
    _fails(_pipeline().process({}), "no clouds")


def test_unknown_frame() -> None:
    points, _ = tabletop()
    _fails(_pipeline().process({"camera_9": points}), "no calibration for frame 'camera_9'")


def test_nan_and_inf_points_are_dropped() -> None:
    points, _ = tabletop()
    noisy = points.copy()
    rng = np.random.default_rng(0)
    noisy[rng.random(len(noisy)) < 0.2] = np.nan
    noisy[rng.random(len(noisy)) < 0.05, 1] = np.inf
    noisy[rng.random(len(noisy)) < 0.05, 2] = -np.inf
    result = _pipeline().process({BASE: noisy})
    assert result.success, result.message
    assert np.isfinite(result.fused).all()


def test_all_nan_or_empty_or_cropped_clouds_fail() -> None:
    nan = np.full((1000, 3), np.nan, dtype=np.float32)
    _fails(_pipeline().process({BASE: nan}), "no finite points inside the workspace box")
    _fails(_pipeline().process({BASE: np.zeros((0, 3))}), "no finite points inside")
    far = np.full((1000, 3), 5.0, dtype=np.float32)
    result = _pipeline().process({BASE: far})
    _fails(result, "check workspace_min / workspace_max and the calibration")
    assert any("none of its 1000 points" in w for w in result.warnings)


def test_malformed_cloud_fails() -> None:
    _fails(_pipeline().process({BASE: np.zeros((10, 4))}), "expected points of shape (N, 3)")
    _fails(_pipeline().process({BASE: "points"}), "real numbers")


def test_table_only_finds_no_object() -> None:
    points, labels = tabletop()
    result = _pipeline().process({BASE: points[labels == TABLE]})
    _fails(result, "no object found")
    assert result.plane is not None and len(result.fused) > 0


def test_no_plane_warns_and_clusters_anyway() -> None:
    points, labels = tabletop()
    box = points[labels == BOX_A]
    result = _pipeline(workspace_min=(0.2, -0.45, 0.03)).process({BASE: box})
    assert result.success, result.message
    assert any("no table plane found" in w for w in result.warnings)


def test_stale_clouds() -> None:
    points, _ = tabletop()
    t_cam_base = invert(T_CAM)
    cam = (points.astype(np.float64) @ t_cam_base[:3, :3].T + t_cam_base[:3, 3]).astype(np.float32)
    now = 10_000_000_000
    clouds = {BASE: points, "cam_optical": cam}
    # One stale camera: the other is used, and the stale one is named.
    result = _pipeline().process(
        clouds, stamps_ns={BASE: now - 10**8, "cam_optical": now - 2 * 10**9}, now_ns=now
    )
    assert result.success and result.frames == [BASE]
    assert any("'cam_optical' is stale" in w and "2.000 s old" in w for w in result.warnings)
    # All stale: a failure naming them.
    _fails(
        _pipeline().process(clouds, stamps_ns={BASE: 0, "cam_optical": 0}, now_ns=now),
        "every cloud is older than max_cloud_age_s",
    )
    _fails(_pipeline().process(clouds, stamps_ns={BASE: 1.5}, now_ns=now), "integer nanoseconds")


def test_transforms_override_the_calibration() -> None:
    points, _ = tabletop()
    shifted = points - np.array([0.0, 0.0, 0.1], dtype=np.float32)
    bad = _pipeline().process({"tf_frame": shifted})
    _fails(bad, "no calibration for frame 'tf_frame'")
    lift = compose([0.0, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0])
    result = _pipeline().process({"tf_frame": shifted}, transforms={"tf_frame": lift})
    assert result.success, result.message
    broken = np.eye(4)
    broken[0, 1] = 0.5
    _fails(
        _pipeline().process({"tf_frame": shifted}, transforms={"tf_frame": broken}),
        "not orthonormal",
    )


TABLE_RGB, KNIFE_RGB, BOX_RGB = (191, 140, 89), (178, 178, 178), (200, 30, 30)


def _flat_knife_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The table and box of :func:`tabletop`, and a 20 x 2 cm plate 2 mm thick lying on the
    table (a table knife: within the depth noise of the table), each in its own colour with
    a little noise, and a shadow on the table: points ``(N, 3)``, colours ``(N, 3)`` uint8,
    labels (the knife is 3)."""
    rng = np.random.default_rng(seed)
    points, labels = tabletop(seed)
    knife = (np.abs(points[:, 0] - 0.45) < 0.1) & (np.abs(points[:, 1] + 0.2) < 0.01)
    knife &= labels == TABLE
    points = points.copy()
    points[knife, 2] += 0.002
    labels = np.where(knife, 3, labels)
    palette = {TABLE: TABLE_RGB, BOX_A: BOX_RGB, 3: KNIFE_RGB}
    colours = np.array([palette.get(int(k), BOX_RGB) for k in labels], dtype=np.float64)
    # A shadow on the table: darker, the same chromaticity; not an object.
    shadow = (labels == TABLE) & (np.abs(points[:, 0] - 0.35) < 0.06)
    shadow &= np.abs(points[:, 1] - 0.28) < 0.08
    colours[shadow] *= 0.6
    colours += rng.normal(0.0, 2.0, colours.shape)
    return points, np.clip(colours, 0, 255).astype(np.uint8), labels


def test_colour_keeps_what_lies_flat_on_the_table() -> None:
    points, colours, _ = _flat_knife_scene()
    pipeline = _pipeline(target_selection="largest")
    plain = pipeline.process({BASE: points})
    coloured = pipeline.process({BASE: points}, colours={BASE: colours})
    assert plain.success and coloured.success
    # Depth alone: the knife is table.
    assert len(plain.clusters) == 1 and plain.colour_voxels == 0 and plain.table_colour is None
    assert list(plain.timings)[3] == "colour"
    # With colours it is an object of its own, the box is found as before.
    assert len(coloured.clusters) == 2
    np.testing.assert_allclose(coloured.table_colour, TABLE_RGB, atol=1.5)
    found = next(c for c in coloured.clusters if abs(c[:, 1].mean() + 0.2) < 0.01)
    assert np.all(np.abs(found[:, 0] - 0.45) <= 0.1 + 0.0025)
    assert np.all(np.abs(found[:, 1] + 0.2) <= 0.01 + 0.0025)
    assert len(found) >= 0.8 * (0.2 / 0.005) * (0.02 / 0.005)  # most of its 5 mm voxels
    assert coloured.colour_voxels >= len(found)
    # The box, the largest, gains its bottom layer, which the plane cut took for table.
    box, box_before = coloured.object_points, plain.object_points
    assert len(box_before) < len(box) <= len(box_before) + (0.06 / 0.005 + 1) ** 2
    assert (_rows(box_before) <= _rows(box)) and box[:, 2].min() < box_before[:, 2].min()
    # No table voxel joins, the shadow's neither: everything kept is on the knife or the box.
    kept = np.concatenate(coloured.clusters)
    near_box = (np.abs(kept[:, 0] - 0.55) < 0.04) & (np.abs(kept[:, 1] - 0.05) < 0.04)
    near_knife = (np.abs(kept[:, 0] - 0.45) < 0.11) & (np.abs(kept[:, 1] + 0.2) < 0.015)
    assert np.all(near_box | near_knife)
    # Packed 0x00RRGGBB (PointCloud2's rgb field) reads the same; 0 switches colour off.
    c = colours.astype(np.uint32)
    packed = ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).view(np.float32)
    again = pipeline.process({BASE: points}, colours={BASE: packed})
    assert [len(k) for k in again.clusters] == [len(k) for k in coloured.clusters]
    off = _pipeline(colour_distance=0.0).process({BASE: points}, colours={BASE: colours})
    assert len(off.clusters) == 1 and off.colour_voxels == 0


def test_colours_that_do_not_fit_their_cloud_are_left_out_with_a_warning() -> None:
    points, colours, _ = _flat_knife_scene()
    pipeline = _pipeline()
    short = pipeline.process({BASE: points}, colours={BASE: colours[:-1]})
    assert short.success and short.colour_voxels == 0
    assert any("colours for" in w and "without colours" in w for w in short.warnings)
    for bad in (colours[:, :2], np.zeros(len(points), dtype=np.int16), "red"):
        result = pipeline.process({BASE: points}, colours={BASE: bad})
        assert result.success and result.colour_voxels == 0, bad
        assert any("without colours" in w for w in result.warnings)


def test_a_camera_without_colours_is_fused_with_coloured_ones() -> None:
    points, colours, _ = _flat_knife_scene()
    half = np.arange(len(points)) % 2 == 0
    cam = CameraExtrinsics("cam", "cam_optical", T_CAM)
    pipeline = PerceptionPipeline(PerceptionConfig(), Calibration(BASE, [cam]))
    in_cam = (points[~half] - T_CAM[:3, 3]) @ T_CAM[:3, :3]  # the other half, camera frame
    result = pipeline.process(
        {BASE: points[half], "cam_optical": in_cam}, colours={BASE: colours[half]}
    )
    assert result.success and len(result.clusters) == 2 and result.colour_voxels > 0
    np.testing.assert_allclose(result.table_colour, TABLE_RGB, atol=1.5)
