"""sensor_msgs/PointCloud2 <-> numpy, as pure functions over message objects.

Layout rules followed here (REP / sensor_msgs documentation):

- A point is ``point_step`` bytes; each ``PointField`` sits at ``offset`` within it with
  ``count`` elements of ``datatype``. Bytes not covered by a field are padding.
- Rows are ``row_step`` bytes (``>= width * point_step``; extra bytes are row padding) and there
  are ``height`` rows. An organized cloud (``height > 1``) is ``height x width`` in row-major
  order, exactly like the depth image it came from (rows are ``height``).
- ``is_bigendian`` applies to every field.

Decoding never copies when it does not have to: :func:`cloud_to_structured` and, for the common
float32 x/y/z layout, :func:`cloud_to_xyz` return read-only views of the message buffer.
"""

from __future__ import annotations

import array
from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

#: PointField datatype constant -> numpy type character.
DATATYPES: dict[int, str] = {
    PointField.INT8: "i1",
    PointField.UINT8: "u1",
    PointField.INT16: "i2",
    PointField.UINT16: "u2",
    PointField.INT32: "i4",
    PointField.UINT32: "u4",
    PointField.FLOAT32: "f4",
    PointField.FLOAT64: "f8",
}
_NUMPY_TO_DATATYPE: dict[str, int] = {v: k for k, v in DATATYPES.items()}


def field_names(msg: PointCloud2) -> list[str]:
    return [f.name for f in msg.fields]


def cloud_dtype(msg: PointCloud2) -> np.dtype:
    """The structured numpy dtype of one point, padding included (``itemsize == point_step``).

    Raises ``ValueError`` for unknown datatypes, duplicate names, zero counts and fields that
    run past ``point_step``.
    """
    order = ">" if msg.is_bigendian else "<"
    names: list[str] = []
    formats: list[np.dtype] = []
    offsets: list[int] = []
    for f in msg.fields:
        if f.datatype not in DATATYPES:
            raise ValueError(
                f"field {f.name!r} has unknown datatype {f.datatype}; "
                f"valid PointField datatypes are {sorted(DATATYPES)}"
            )
        if f.name in names:
            raise ValueError(f"cloud has field {f.name!r} twice; fields are {field_names(msg)}")
        if f.count < 1:
            raise ValueError(f"field {f.name!r} has count {f.count}; it must be at least 1")
        base = np.dtype(order + DATATYPES[f.datatype])
        fmt = base if f.count == 1 else np.dtype((base, (f.count,)))
        if f.offset + fmt.itemsize > msg.point_step:
            raise ValueError(
                f"field {f.name!r} at offset {f.offset} with {fmt.itemsize} bytes runs past "
                f"point_step {msg.point_step}"
            )
        names.append(f.name)
        formats.append(fmt)
        offsets.append(f.offset)
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
    )


def _check_sizes(msg: PointCloud2) -> None:
    n = msg.width * msg.height
    if n == 0:
        return
    if msg.point_step <= 0:
        raise ValueError(f"point_step is {msg.point_step} for a cloud of {n} points")
    if msg.row_step < msg.width * msg.point_step:
        raise ValueError(
            f"row_step {msg.row_step} is smaller than width*point_step = "
            f"{msg.width}*{msg.point_step} = {msg.width * msg.point_step}"
        )
    need = msg.row_step * (msg.height - 1) + msg.width * msg.point_step
    have = len(msg.data)
    if have < need:
        if msg.row_step == msg.width * msg.point_step:
            raise ValueError(
                f"data has {have} bytes, width*height*point_step needs {need} "
                f"({msg.width}*{msg.height}*{msg.point_step})"
            )
        raise ValueError(
            f"data has {have} bytes, row_step*(height-1) + width*point_step needs {need}"
        )


def _buffer(msg: PointCloud2) -> memoryview | bytes:
    data = msg.data
    if isinstance(data, (array.array, bytes, bytearray, memoryview)):
        return memoryview(data).cast("B")
    return bytes(data)  # a plain list in a hand-built message literal


def cloud_to_structured(msg: PointCloud2) -> np.ndarray:
    """All fields of ``msg`` as a read-only structured array viewing the message buffer.

    Returns shape ``(height, width)`` for an organized cloud (``height > 1``) and ``(width,)``
    otherwise. Padding bytes stay part of each element (``itemsize == point_step``).
    """
    dtype = cloud_dtype(msg)
    _check_sizes(msg)
    shape = (msg.height, msg.width) if msg.height > 1 else (msg.width * msg.height,)
    if msg.width * msg.height == 0:
        return np.empty(shape, dtype=dtype)
    out = np.ndarray(
        shape=shape,
        dtype=dtype,
        buffer=_buffer(msg),
        strides=(msg.row_step, msg.point_step) if len(shape) == 2 else (msg.point_step,),
    )
    out.flags.writeable = False
    return out


def _require_fields(msg: PointCloud2, names: Sequence[str]) -> dict[str, PointField]:
    by_name = {f.name: f for f in msg.fields}
    for name in names:
        if name not in by_name:
            raise ValueError(f"cloud has no field {name!r}; fields are {field_names(msg)}")
    return by_name


def _xyz_is_viewable(msg: PointCloud2, fields: Mapping[str, PointField]) -> bool:
    x, y, z = fields["x"], fields["y"], fields["z"]
    little = np.little_endian and not msg.is_bigendian
    return (
        little
        and all(f.datatype == PointField.FLOAT32 and f.count == 1 for f in (x, y, z))
        and y.offset == x.offset + 4
        and z.offset == x.offset + 8
        and (msg.height <= 1 or msg.row_step == msg.width * msg.point_step)
        and x.offset % 4 == 0
        and msg.point_step % 4 == 0
    )


def cloud_to_xyz(
    msg: PointCloud2,
    *,
    remove_nonfinite: bool = False,
    organized: bool = False,
    copy: bool = False,
) -> np.ndarray:
    """The x, y, z coordinates of ``msg`` as float32.

    Returns ``(N, 3)`` with ``N = width * height`` (row-major for organized clouds), or
    ``(height, width, 3)`` when ``organized`` is true. When the fields are float32 at
    consecutive offsets (the usual driver layout, padding allowed) the result is a read-only
    zero-copy view of the message buffer unless ``copy`` is set; other layouts are converted.
    ``remove_nonfinite`` drops points with a NaN or infinite coordinate (always a copy, and
    incompatible with ``organized``, which must keep the grid).
    """
    if remove_nonfinite and organized:
        raise ValueError("remove_nonfinite would break the organized grid; pass one of them")
    fields = _require_fields(msg, ("x", "y", "z"))
    cloud_dtype(msg)  # validates every field, not only x, y, z
    _check_sizes(msg)
    n = msg.width * msg.height
    if n == 0:
        return np.empty((msg.height, msg.width, 3) if organized else (0, 3), dtype=np.float32)
    if _xyz_is_viewable(msg, fields):
        # Each point's 12 coordinate bytes as one opaque item: numpy gathers and copies those
        # about twice as fast as three strided float32 columns.
        packed = np.ndarray(
            shape=(n,),
            dtype=np.dtype("V12"),
            buffer=_buffer(msg),
            offset=fields["x"].offset,
            strides=(msg.point_step,),
        )
        xyz = np.ndarray(
            shape=(n, 3),
            dtype=np.float32,
            buffer=_buffer(msg),
            offset=fields["x"].offset,
            strides=(msg.point_step, 4),
        )
        if remove_nonfinite:
            return packed[_finite_rows(xyz)].view(np.float32).reshape(-1, 3)
        if copy:
            xyz = packed.copy().view(np.float32).reshape(n, 3)
        else:
            xyz.flags.writeable = False
    else:
        for name in ("x", "y", "z"):
            if fields[name].count != 1:
                raise ValueError(f"field {name!r} has count {fields[name].count}; expected 1")
        points = cloud_to_structured(msg).reshape(-1)
        xyz = np.empty((n, 3), dtype=np.float32)
        for i, name in enumerate(("x", "y", "z")):
            xyz[:, i] = points[name]
        if remove_nonfinite:
            return xyz[_finite_rows(xyz)]
    if organized:
        return xyz.reshape(msg.height, msg.width, 3)
    return xyz


def _finite_rows(xyz: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: rows of ``(N, 3)`` whose three values are finite (column-wise: 3x faster
    than ``np.isfinite(xyz).all(axis=1)``)."""
    return np.isfinite(xyz[:, 0]) & np.isfinite(xyz[:, 1]) & np.isfinite(xyz[:, 2])


def read_field(msg: PointCloud2, name: str) -> np.ndarray:
    """One field as a flat native-byte-order array, shape ``(N,)`` or ``(N, count)``."""
    _require_fields(msg, (name,))
    values = cloud_to_structured(msg).reshape(-1)[name]
    return values.astype(values.dtype.newbyteorder("="), copy=False)


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """PCL-style packed ``rgb`` (float32 or uint32 holding 0x00RRGGBB) -> ``(N, 3)`` uint8."""
    packed = np.ascontiguousarray(packed)
    if packed.dtype.itemsize != 4:
        raise ValueError(f"packed rgb must be 4 bytes per point, got dtype {packed.dtype}")
    bits = packed.view(np.uint32).reshape(-1)
    return np.stack([(bits >> 16) & 0xFF, (bits >> 8) & 0xFF, bits & 0xFF], axis=1).astype(np.uint8)


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """``(N, 3)`` uint8 colours -> PCL-style packed float32 ``rgb`` values."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f"rgb must have shape (N, 3), got {rgb.shape}")
    c = rgb.astype(np.uint32)
    return ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).view(np.float32)


def read_rgb(msg: PointCloud2, name: str = "rgb") -> np.ndarray:
    """The packed colour field of ``msg`` as ``(N, 3)`` uint8."""
    return unpack_rgb(read_field(msg, name))


def colour_field(msg: PointCloud2) -> str | None:
    """The name of ``msg``'s packed colour field (``rgb``, else ``rgba``), None if it has none."""
    names = field_names(msg)
    return next((n for n in ("rgb", "rgba") if n in names), None)


def read_packed_rgb(msg: PointCloud2, name: str = "rgb") -> np.ndarray:
    """The packed colour field of ``msg`` (4 bytes per point, ``0x00RRGGBB`` as PCL packs it)
    as ``(N,)`` uint32 bits, unpacked by nobody: a read-only view of the message buffer for
    the usual little-endian layout (no copy of a 368,640-point cloud), a copy otherwise.

    Raises:
        ValueError: no such field, or it is not 4 bytes of one element.
    """
    field = _require_fields(msg, (name,))[name]
    kind = DATATYPES.get(field.datatype)
    if kind is None or kind[1] != "4" or field.count != 1:
        raise ValueError(
            f"field {name!r} must hold one 4-byte packed colour per point, got datatype "
            f"{field.datatype} with count {field.count}"
        )
    cloud_dtype(msg)  # validates every field
    _check_sizes(msg)
    n = msg.width * msg.height
    if n == 0:
        return np.zeros(0, dtype=np.uint32)
    dense_rows = msg.height <= 1 or msg.row_step == msg.width * msg.point_step
    if np.little_endian and not msg.is_bigendian and dense_rows and field.offset % 4 == 0:
        out = np.ndarray(
            shape=(n,),
            dtype=np.uint32,
            buffer=_buffer(msg),
            offset=field.offset,
            strides=(msg.point_step,),
        )
        out.flags.writeable = False
        return out
    return np.ascontiguousarray(read_field(msg, name)).view(np.uint32).reshape(-1)


def create_cloud(
    points: np.ndarray,
    *,
    fields: Mapping[str, np.ndarray] | None = None,
    frame_id: str = "",
    stamp: Time | None = None,
    organized_shape: tuple[int, int] | None = None,
) -> PointCloud2:
    """Build a little-endian PointCloud2 with float32 x, y, z and optional extra fields.

    ``points`` is ``(N, 3)`` (any real dtype; stored as float32) or ``(H, W, 3)`` for an
    organized cloud. ``fields`` maps extra field names to ``(N,)`` or ``(N, count)`` arrays of
    any PointField-representable dtype (``bool`` is stored as uint8), e.g.
    ``{"affordance": scores.astype(np.float32), "mask": mask.astype(np.uint8)}``.
    The data buffer is written in one pass, with no padding between fields.
    """
    points = np.asarray(points)
    if points.ndim == 3 and points.shape[2] == 3 and organized_shape is None:
        organized_shape = (points.shape[0], points.shape[1])
        points = points.reshape(-1, 3)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3) or (H, W, 3), got {points.shape}")
    if not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"points must be numeric, got dtype {points.dtype}")
    n = points.shape[0]
    height, width = organized_shape if organized_shape is not None else (1, n)
    if height * width != n:
        raise ValueError(f"organized_shape {organized_shape} does not hold {n} points")

    names = ["x", "y", "z"]
    formats: list[np.dtype] = [np.dtype("<f4")] * 3
    extras: list[tuple[str, np.ndarray]] = []
    for name, values in (fields or {}).items():
        if name in names:
            raise ValueError(f"extra field {name!r} clashes with an existing field")
        values = np.asarray(values)
        if values.dtype == np.bool_:
            values = values.astype(np.uint8)
        if values.shape[0] != n or values.ndim > 2:
            raise ValueError(
                f"field {name!r} has shape {values.shape}; expected ({n},) or ({n}, count)"
            )
        base = values.dtype.newbyteorder("<")
        if base.str[1:] not in _NUMPY_TO_DATATYPE:
            raise ValueError(
                f"field {name!r} has dtype {values.dtype}, which PointField cannot represent; "
                f"use one of {sorted(_NUMPY_TO_DATATYPE)}"
            )
        fmt = base if values.ndim == 1 else np.dtype((base, (values.shape[1],)))
        names.append(name)
        formats.append(fmt)
        extras.append((name, values))
    dtype = np.dtype({"names": names, "formats": formats})

    xyz32 = np.ascontiguousarray(points, dtype="<f4")
    buf = array.array("B", [0]) * (n * dtype.itemsize)
    out = np.frombuffer(buf, dtype=dtype)
    if n:
        # x, y, z are the first 12 bytes of every point: write them as one opaque item each.
        xyz_bytes = xyz32.view("V12").reshape(n)
        np.ndarray(shape=(n,), dtype="V12", buffer=buf, strides=(dtype.itemsize,))[:] = xyz_bytes
        for name, values in extras:
            out[name] = values

    msg = PointCloud2()
    msg.header = Header(frame_id=frame_id, stamp=stamp if stamp is not None else Time())
    msg.height = height
    msg.width = width
    msg.is_bigendian = False
    msg.point_step = dtype.itemsize
    msg.row_step = dtype.itemsize * width
    msg.fields = [
        PointField(
            name=name,
            offset=dtype.fields[name][1],
            datatype=_NUMPY_TO_DATATYPE[dtype.fields[name][0].base.str[1:]],
            count=int(np.prod(dtype.fields[name][0].shape)) if dtype.fields[name][0].shape else 1,
        )
        for name in names
    ]
    # A float64 sum cannot overflow on float32 inputs, and NaN/inf propagate through it.
    msg.is_dense = bool(np.isfinite(xyz32.sum(dtype=np.float64))) if n else True
    msg.data = buf
    return msg
