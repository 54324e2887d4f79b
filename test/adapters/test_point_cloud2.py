"""PointCloud2 adapters on message literals (no rclpy.init)."""

from __future__ import annotations

import array

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import PointCloud2, PointField

from msg_adapters.point_cloud2 import (
    DATATYPES,
    cloud_dtype,
    cloud_to_structured,
    cloud_to_xyz,
    colour_field,
    create_cloud,
    pack_rgb,
    read_field,
    read_packed_rgb,
    read_rgb,
    unpack_rgb,
)


def femto_like_cloud(points: np.ndarray, height: int = 1) -> PointCloud2:
    """x, y, z float32 + 4 bytes padding (point_step 16), as depth-camera drivers publish."""
    n = points.shape[0]
    raw = np.zeros((n, 4), dtype="<f4")
    raw[:, :3] = points
    msg = PointCloud2()
    msg.height, msg.width = height, n // height
    msg.fields = [
        PointField(name=c, offset=4 * i, datatype=PointField.FLOAT32, count=1)
        for i, c in enumerate("xyz")
    ]
    msg.point_step, msg.row_step = 16, 16 * (n // height)
    msg.is_bigendian = False
    msg.data = array.array("B", raw.tobytes())
    return msg


def test_xyz_view_is_zero_copy_and_exact() -> None:
    pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    msg = femto_like_cloud(pts)
    xyz = cloud_to_xyz(msg)
    assert xyz.shape == (100, 3) and xyz.dtype == np.float32
    np.testing.assert_array_equal(xyz, pts)
    assert np.shares_memory(xyz, np.frombuffer(msg.data, dtype=np.uint8))
    assert not xyz.flags.writeable
    copied = cloud_to_xyz(msg, copy=True)
    assert copied.flags.c_contiguous and not np.shares_memory(copied, xyz)


def test_organized_cloud_is_height_by_width_row_major() -> None:
    h, w = 3, 4
    grid = np.arange(h * w * 3, dtype=np.float32).reshape(h, w, 3)
    msg = create_cloud(grid)
    assert (msg.height, msg.width) == (3, 4)
    out = cloud_to_xyz(msg, organized=True)
    assert out.shape == (h, w, 3)
    np.testing.assert_array_equal(out, grid)
    # Row r, column c is point r * width + c, as in the depth image.
    np.testing.assert_array_equal(cloud_to_xyz(msg)[1 * w + 2], grid[1, 2])
    assert cloud_to_structured(msg).shape == (h, w)


def test_row_padding_is_skipped() -> None:
    pts = np.arange(2 * 3 * 3, dtype=np.float32).reshape(6, 3)
    raw = np.zeros((2, 3 * 12 + 8), dtype=np.uint8)  # 8 bytes of padding per row
    for r in range(2):
        raw[r, :36] = np.frombuffer(pts[r * 3 : r * 3 + 3].tobytes(), dtype=np.uint8)
    msg = PointCloud2(height=2, width=3, point_step=12, row_step=44, is_bigendian=False)
    msg.fields = [
        PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")
    ]
    msg.data = array.array("B", raw.tobytes())
    np.testing.assert_array_equal(cloud_to_xyz(msg), pts)


@pytest.mark.parametrize("datatype", sorted(DATATYPES))
@pytest.mark.parametrize("bigendian", [False, True])
def test_every_datatype_both_endians(datatype: int, bigendian: bool) -> None:
    kind = DATATYPES[datatype]
    order = ">" if bigendian else "<"
    values = np.array([0, 1, 2, 100], dtype=order + kind)
    xyz = np.arange(12, dtype=order + "f4").reshape(4, 3)
    point = np.dtype(
        {
            "names": ["x", "y", "z", "v"],
            "formats": [order + "f4"] * 3 + [order + kind],
            "offsets": [0, 4, 8, 16],
            "itemsize": 24,
        }
    )
    raw = np.zeros(4, dtype=point)
    raw["x"], raw["y"], raw["z"], raw["v"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], values
    msg = PointCloud2(height=1, width=4, point_step=24, row_step=96, is_bigendian=bigendian)
    msg.fields = [
        PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")
    ]
    msg.fields.append(PointField(name="v", offset=16, datatype=datatype, count=1))
    msg.data = array.array("B", raw.tobytes())
    np.testing.assert_array_equal(read_field(msg, "v"), values.astype(kind))
    np.testing.assert_array_equal(cloud_to_xyz(msg), xyz.astype(np.float32))
    assert cloud_dtype(msg).itemsize == 24


def test_float64_xyz_is_converted() -> None:
    pts = np.random.default_rng(1).normal(size=(10, 3))
    msg = create_cloud(pts.astype(np.float32))
    raw = np.zeros(10, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
    raw["x"], raw["y"], raw["z"] = pts.T
    msg.fields = [
        PointField(name=c, offset=8 * i, datatype=8, count=1) for i, c in enumerate("xyz")
    ]
    msg.point_step, msg.row_step = 24, 240
    msg.data = array.array("B", raw.tobytes())
    out = cloud_to_xyz(msg)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, pts, rtol=1e-6)


def test_nonfinite_filtering() -> None:
    pts = np.ones((5, 3), dtype=np.float32)
    pts[1, 0] = np.nan
    pts[3, 2] = np.inf
    msg = create_cloud(pts)
    assert not msg.is_dense
    assert cloud_to_xyz(msg).shape == (5, 3)
    assert cloud_to_xyz(msg, remove_nonfinite=True).shape == (3, 3)
    with pytest.raises(ValueError, match="organized"):
        cloud_to_xyz(msg, remove_nonfinite=True, organized=True)


def test_extra_fields_affordance_and_mask() -> None:
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    score = rng.random(50).astype(np.float32)
    mask = score > 0.5
    msg = create_cloud(pts, fields={"affordance": score, "mask": mask}, frame_id="base")
    assert [f.name for f in msg.fields] == ["x", "y", "z", "affordance", "mask"]
    assert [f.datatype for f in msg.fields] == [7, 7, 7, 7, PointField.UINT8]
    assert msg.point_step == 17 and msg.header.frame_id == "base"
    assert len(msg.data) == 50 * 17
    np.testing.assert_array_equal(read_field(msg, "affordance"), score)
    np.testing.assert_array_equal(read_field(msg, "mask"), mask.astype(np.uint8))
    np.testing.assert_array_equal(cloud_to_xyz(msg), pts)


def test_packed_rgb_round_trip() -> None:
    rgb = np.array([[255, 0, 0], [0, 128, 255], [1, 2, 3]], dtype=np.uint8)
    msg = create_cloud(np.zeros((3, 3)), fields={"rgb": pack_rgb(rgb)})
    np.testing.assert_array_equal(read_rgb(msg), rgb)
    as_uint = np.array([0xFF0000, 0x0080FF], dtype=np.uint32)
    np.testing.assert_array_equal(unpack_rgb(as_uint), rgb[:2])


def test_packed_rgb_is_read_without_unpacking_or_copying() -> None:
    rgb = np.random.default_rng(4).integers(0, 256, size=(12, 3)).astype(np.uint8)
    organised = create_cloud(np.zeros((3, 4, 3)), fields={"rgb": pack_rgb(rgb)})
    assert colour_field(organised) == "rgb" and organised.point_step == 16
    bits = read_packed_rgb(organised)
    assert bits.dtype == np.uint32 and bits.shape == (12,) and not bits.flags.writeable
    assert not bits.flags.owndata  # a view of the message buffer
    np.testing.assert_array_equal(unpack_rgb(bits), rgb)
    # An rgba field (uint32, PCL's PointXYZRGBA) reads the same way; no field: None.
    rgba = create_cloud(np.zeros((12, 3)), fields={"rgba": pack_rgb(rgb).view(np.uint32)})
    assert colour_field(rgba) == "rgba"
    np.testing.assert_array_equal(unpack_rgb(read_packed_rgb(rgba, "rgba")), rgb)
    assert colour_field(create_cloud(np.zeros((2, 3)))) is None
    with pytest.raises(ValueError, match="no field 'rgb'"):
        read_packed_rgb(create_cloud(np.zeros((2, 3))))
    wide = create_cloud(np.zeros((2, 3)), fields={"rgb": np.zeros(2, dtype=np.float64)})
    with pytest.raises(ValueError, match="4-byte packed colour"):
        read_packed_rgb(wide)


def test_multi_count_field() -> None:
    normals = np.random.default_rng(3).normal(size=(7, 3)).astype(np.float32)
    msg = create_cloud(np.zeros((7, 3)), fields={"normal": normals})
    assert msg.fields[3].count == 3
    np.testing.assert_array_equal(read_field(msg, "normal"), normals)


def test_empty_cloud() -> None:
    msg = create_cloud(np.zeros((0, 3)))
    assert msg.width == 0 and len(msg.data) == 0
    assert cloud_to_xyz(msg).shape == (0, 3)


def test_plain_list_data_from_a_literal() -> None:
    raw = np.array([[1, 2, 3]], dtype="<f4").tobytes()
    msg = PointCloud2(height=1, width=1, point_step=12, row_step=12, data=list(raw))
    msg.fields = [
        PointField(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")
    ]
    np.testing.assert_array_equal(cloud_to_xyz(msg), [[1, 2, 3]])


# --- malformed messages -------------------------------------------------------------------


def _xyz_rgb_msg() -> PointCloud2:
    msg = PointCloud2(height=1, width=100, point_step=12, row_step=1200, is_bigendian=False)
    msg.fields = [
        PointField(name="x", offset=0, datatype=7, count=1),
        PointField(name="y", offset=4, datatype=7, count=1),
        PointField(name="rgb", offset=8, datatype=7, count=1),
    ]
    msg.data = array.array("B", bytes(1200))
    return msg


def test_missing_field_names_the_fields() -> None:
    with pytest.raises(ValueError) as err:
        cloud_to_xyz(_xyz_rgb_msg())
    assert str(err.value) == "cloud has no field 'z'; fields are ['x', 'y', 'rgb']"


def test_short_data_says_how_many_bytes() -> None:
    msg = femto_like_cloud(np.zeros((75, 3), dtype=np.float32))
    msg.width, msg.point_step, msg.row_step = 100, 12, 1200
    msg.data = array.array("B", bytes(1000))
    with pytest.raises(ValueError) as err:
        cloud_to_xyz(msg)
    assert "data has 1000 bytes, width*height*point_step needs 1200" in str(err.value)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda m: m.fields.__setitem__(2, PointField(name="z", offset=8, datatype=42, count=1)),
            "unknown datatype 42",
        ),
        (lambda m: setattr(m, "point_step", 8), "runs past point_step 8"),
        (
            lambda m: m.fields.append(PointField(name="x", offset=0, datatype=7, count=1)),
            "field 'x' twice",
        ),
        (lambda m: setattr(m, "row_step", 10), "row_step 10 is smaller"),
        (
            lambda m: m.fields.__setitem__(0, PointField(name="x", offset=0, datatype=7, count=0)),
            "count 0",
        ),
    ],
)
def test_malformed_layouts(mutate, message: str) -> None:
    msg = femto_like_cloud(np.zeros((10, 3), dtype=np.float32))
    mutate(msg)
    with pytest.raises(ValueError, match=message):
        cloud_to_xyz(msg)


def test_create_cloud_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        create_cloud(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="field 'mask' has shape"):
        create_cloud(np.zeros((4, 3)), fields={"mask": np.zeros(3)})
    with pytest.raises(ValueError, match="cannot represent"):
        create_cloud(np.zeros((4, 3)), fields={"c": np.zeros(4, dtype=np.complex64)})
    with pytest.raises(ValueError, match="clashes"):
        create_cloud(np.zeros((4, 3)), fields={"x": np.zeros(4)})


# --- property-based ------------------------------------------------------------------------

_finite = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 40),
    seed=st.integers(0, 2**31 - 1),
    extra=st.lists(st.sampled_from(sorted(DATATYPES)), max_size=4),
)
def test_round_trip_any_fields(n: int, seed: int, extra: list[int]) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=10, size=(n, 3)).astype(np.float32)
    fields = {}
    for i, datatype in enumerate(extra):
        kind = np.dtype(DATATYPES[datatype])
        if kind.kind == "f":
            fields[f"f{i}"] = rng.normal(size=n).astype(kind)
        else:
            info = np.iinfo(kind)
            fields[f"f{i}"] = rng.integers(info.min, info.max, size=n, dtype=kind, endpoint=True)
    msg = create_cloud(pts, fields=fields)
    np.testing.assert_array_equal(cloud_to_xyz(msg), pts)
    for name, values in fields.items():
        np.testing.assert_array_equal(read_field(msg, name), values)


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 6), w=st.integers(1, 6), seed=st.integers(0, 1000))
def test_round_trip_organized(h: int, w: int, seed: int) -> None:
    grid = np.random.default_rng(seed).normal(size=(h, w, 3)).astype(np.float32)
    msg = create_cloud(grid)
    np.testing.assert_array_equal(cloud_to_xyz(msg, organized=True), grid)


@settings(max_examples=150, deadline=None)
@given(
    width=st.integers(0, 20),
    height=st.integers(0, 4),
    point_step=st.integers(0, 40),
    row_step=st.integers(0, 400),
    nbytes=st.integers(0, 800),
    fields=st.lists(
        st.tuples(
            st.sampled_from(["x", "y", "z", "rgb", "i"]),
            st.integers(0, 40),
            st.integers(0, 10),
            st.integers(0, 3),
        ),
        max_size=5,
    ),
    bigendian=st.booleans(),
)
def test_malformed_clouds_raise_value_error_only(
    width, height, point_step, row_step, nbytes, fields, bigendian
) -> None:
    msg = PointCloud2(
        height=height, width=width, point_step=point_step, row_step=row_step, is_bigendian=bigendian
    )
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields]
    msg.data = array.array("B", bytes(nbytes))
    try:
        xyz = cloud_to_xyz(msg)
    except ValueError:
        return
    assert xyz.shape == (width * height, 3)
