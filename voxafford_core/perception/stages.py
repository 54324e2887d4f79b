"""The stages of the perception front end, as plain functions over numpy arrays.

Cheap, linear work comes first so that nothing costlier than ``O(N)`` ever sees the full
clouds: each cloud is transformed and cropped with one float32 matrix product and six
comparisons (NaN and inf fail every comparison, so invalid pixels need no pass of their own);
the survivors are voxel-downsampled by integer keys on a grid over the workspace box (a
scatter/gather through a reusable lookup table, no sort); RANSAC for the table plane runs on a
sample of the voxels and is refined by least squares; outlier removal and clustering look at
the few thousand voxels left above the table, through the same grid: a voxel's neighbours are
found by adding fixed key offsets, and clusters are the connected components of the
"centres closer than ``eps``" graph (single linkage, as DBSCAN with ``min_points = 1``),
found by min-label propagation with pointer jumping.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from voxafford_core.perception.errors import CloudError

# A grid with more cells than this uses sorted keys instead of a dense lookup table (the table
# is int32, so this bounds it to 64 MiB).
DENSE_GRID_MAX_CELLS = 1 << 24
# Empty cells around the box, so that neighbour offsets never wrap across a grid row.
_PAD = 6


def as_points(cloud: object, name: str = "cloud") -> np.ndarray:
    """Validate one cloud and return it as ``(N, 3)`` float32 (a view when it already is one).

    Accepts ``(N, 3)`` or organised ``(H, W, 3)`` arrays of any real dtype (an empty array of
    any shape with zero elements is an empty cloud). NaN and inf are kept: cropping drops them.

    Raises:
        CloudError: the cloud is not a numeric array of 3-vectors.
    """
    try:
        arr = np.asarray(cloud)
    except Exception as exc:  # arbitrary objects: report, do not crash
        raise CloudError(f"{name}: cannot be read as an array ({exc})") from None
    if arr.dtype.kind not in "fiu":
        raise CloudError(
            f"{name}: points must be real numbers, got dtype {arr.dtype}; pass an (N, 3) float32 "
            "array of x, y, z"
        )
    if arr.size == 0:
        return np.zeros((0, 3), dtype=np.float32)
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr.reshape(-1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CloudError(f"{name}: expected points of shape (N, 3) or (H, W, 3), got {arr.shape}")
    return arr if arr.dtype == np.float32 else arr.astype(np.float32)


def as_colours(colours: object, count: int, name: str = "colours") -> np.ndarray:
    """Validate one cloud's colours: ``(N, 3)`` (or organised ``(H, W, 3)``) 8-bit RGB, or
    ``(N,)`` (or ``(H, W)``) packed ``0x00RRGGBB`` as PointCloud2's ``rgb`` field holds them
    (float32 or uint32 bits), one per point of a cloud of ``count`` points. Returns ``(N, 3)``
    uint8 or ``(N,)`` uint32 (a view where it can be).

    Raises:
        CloudError: not one colour per point, or not colours.
    """
    try:
        arr = np.asarray(colours)
    except Exception as exc:  # arbitrary objects: report, do not crash
        raise CloudError(f"{name}: cannot be read as an array ({exc})") from None
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr.reshape(-1, 3)
    elif arr.ndim == 2 and arr.shape[1] != 3:
        arr = arr.reshape(-1)
    if arr.ndim == 1 and arr.dtype.itemsize == 4 and arr.dtype.kind in "fiu":
        packed = arr.view(np.uint32)
    elif arr.ndim == 2 and arr.shape[1] == 3 and arr.dtype.kind in "iu":
        packed = None
    else:
        raise CloudError(
            f"{name}: expected (N, 3) 8-bit RGB or (N,) packed rgb, got shape {arr.shape} of "
            f"dtype {arr.dtype}"
        )
    if len(arr) != count:
        raise CloudError(f"{name}: {len(arr)} colours for {count} points; give one per point")
    if packed is not None:
        return packed
    return arr if arr.dtype == np.uint8 else np.clip(arr, 0, 255).astype(np.uint8)


def _unpack(colours: np.ndarray) -> np.ndarray:
    """``(n,)`` packed uint32 -> ``(n, 3)`` uint8; ``(n, 3)`` uint8 as it is."""
    if colours.ndim == 2:
        return colours
    out = np.empty((len(colours), 3), dtype=np.uint8)
    out[:, 0] = colours >> 16
    out[:, 1] = colours >> 8
    out[:, 2] = colours
    return out


def _crop_mask(
    points: np.ndarray, transform: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rot = np.asarray(transform[:3, :3], dtype=np.float32)
    shift = np.asarray(transform[:3, 3], dtype=np.float32)
    # (3, 3) @ (3, N): one BLAS call, and each coordinate becomes a contiguous row. The shift
    # moves the box instead of every point; only the survivors are shifted.
    lo_r, hi_r = lo - shift, hi - shift
    with np.errstate(invalid="ignore", over="ignore"):
        q = rot @ points.T
        keep = q[0] >= lo_r[0]
        keep &= q[0] <= hi_r[0]
        keep &= q[1] >= lo_r[1]
        keep &= q[1] <= hi_r[1]
        keep &= q[2] >= lo_r[2]
        keep &= q[2] <= hi_r[2]
    return q, keep, shift


def transform_crop(
    points: np.ndarray, transform: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """Points ``(N, 3)`` in a camera frame -> ``(3, n)`` float32 base-frame points in the box.

    ``transform`` ``(4, 4)`` maps camera to base; ``lo``, ``hi`` ``(3,)`` are the box corners
    (inclusive). Non-finite points are dropped because they fail the comparisons.
    """
    q, keep, shift = _crop_mask(points, transform, lo, hi)
    return _shift_kept(q, keep, shift)


def transform_crop_coloured(
    points: np.ndarray,
    colours: np.ndarray,
    transform: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`transform_crop` with each point's colour (:func:`as_colours`' forms): the
    cropped points ``(3, n)`` and their colours ``(n, 3)`` uint8 (packed colours are unpacked
    after the crop, so only the survivors cost anything)."""
    q, keep, shift = _crop_mask(points, transform, lo, hi)
    return _shift_kept(q, keep, shift), _unpack(colours[keep])


def _shift_kept(q: np.ndarray, keep: np.ndarray, shift: np.ndarray) -> np.ndarray:
    # Row by row: numpy's 2-D boolean indexing along axis 1 is several times slower. (Rounding
    # may leave a point a hair outside the box; the voxel grid's padding absorbs that.)
    n = int(np.count_nonzero(keep))
    out = np.empty((3, n), dtype=np.float32)
    for axis in range(3):
        np.add(q[axis][keep], shift[axis], out=out[axis])
    return out


@dataclass(frozen=True)
class VoxelGrid:
    """An integer grid over the workspace box, padded by a few empty cells on every side.

    A cell's key is ``(ix * ny + iy) * nz + iz``; the padding lets neighbour keys be formed by
    adding constant offsets.
    """

    origin: np.ndarray  # (3,) float32, corner of cell (0, 0, 0)
    voxel_size: float
    dims: tuple[int, int, int]

    @classmethod
    def over_box(cls, lo: Sequence[float], hi: Sequence[float], voxel_size: float) -> VoxelGrid:
        lo_arr = np.asarray(lo, dtype=np.float64)
        span = np.asarray(hi, dtype=np.float64) - lo_arr
        dims = tuple(math.ceil(s / voxel_size) + 1 + 2 * _PAD for s in span)
        origin = (lo_arr - _PAD * voxel_size).astype(np.float32)
        return cls(origin, float(voxel_size), dims)  # type: ignore[arg-type]

    @property
    def cells(self) -> int:
        return self.dims[0] * self.dims[1] * self.dims[2]

    @property
    def dense(self) -> bool:
        return self.cells <= DENSE_GRID_MAX_CELLS

    def keys(self, points_3n: np.ndarray) -> np.ndarray:
        """Cell keys ``(n,)`` of in-box points ``(3, n)`` (int32 on a dense grid, else int64)."""
        dtype = np.int32 if self.cells < 2**31 else np.int64
        inv = np.float32(1.0 / self.voxel_size)
        # Points are inside the box, so the shifted coordinates are positive: truncation floors.
        ix = ((points_3n[0] - self.origin[0]) * inv).astype(dtype)
        iy = ((points_3n[1] - self.origin[1]) * inv).astype(dtype)
        iz = ((points_3n[2] - self.origin[2]) * inv).astype(dtype)
        ix *= self.dims[1]
        ix += iy
        ix *= self.dims[2]
        ix += iz
        return ix

    def offset_keys(self, radius_cells: float) -> np.ndarray:
        """Key offsets of every other cell whose centre is within ``radius_cells`` cell edges."""
        r = math.floor(radius_cells + 1e-9)
        if r > _PAD:
            raise ValueError(f"neighbour radius {radius_cells} exceeds the grid padding {_PAD}")
        rng = np.arange(-r, r + 1)
        dx, dy, dz = (a.ravel() for a in np.meshgrid(rng, rng, rng, indexing="ij"))
        d2 = dx * dx + dy * dy + dz * dz
        keep = (d2 > 0) & (d2 <= radius_cells * radius_cells + 1e-9)
        return (dx[keep] * self.dims[1] + dy[keep]) * self.dims[2] + dz[keep]


class KeyIndex:
    """Finds voxels by key: a dense int32 lookup table, or ``searchsorted`` on sorted keys.

    The table is allocated once (per pipeline) and left all ``-1`` after every use, so reusing
    it costs only the cells touched.
    """

    def __init__(self, grid: VoxelGrid) -> None:
        self.grid = grid
        self.table = np.full(grid.cells, -1, dtype=np.int32) if grid.dense else None

    def downsample(
        self, points_3n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Voxel centroids of ``(3, n)`` in-box points.

        Returns:
            centroids ``(M, 3)`` float32, keys ``(M,)``, counts ``(M,)`` int64 (points per
            voxel) and inverse ``(n,)`` int32/int64 (voxel index of every input point).
        """
        n = points_3n.shape[1]
        if n == 0:
            return (
                np.zeros((0, 3), np.float32),
                np.zeros(0, np.int64),
                np.zeros(0, np.int64),
                np.zeros(0, np.int32),
            )
        keys = self.grid.keys(points_3n)
        if self.table is not None:
            table = self.table
            order = np.arange(n, dtype=np.int32)
            # Scatter positions: one of the points of each voxel wins; it represents the voxel.
            table[keys] = order
            rep = np.flatnonzero(table[keys] == order)
            voxel_keys = keys[rep]
            table[voxel_keys] = np.arange(len(rep), dtype=np.int32)
            inverse = table[keys]
            table[voxel_keys] = -1
        else:
            voxel_keys, inverse = np.unique(keys, return_inverse=True)
        m = len(voxel_keys)
        counts = np.bincount(inverse, minlength=m)
        centroids = np.empty((m, 3), dtype=np.float32)
        for axis in range(3):
            centroids[:, axis] = np.bincount(inverse, weights=points_3n[axis], minlength=m) / counts
        return centroids, voxel_keys, counts, inverse

    def neighbours(self, keys: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """``(n, K)`` index into ``keys`` of each voxel's neighbour at each offset, or ``-1``."""
        n = len(keys)
        out = np.full((n, len(offsets)), -1, dtype=np.int64)
        if n == 0:
            return out
        if self.table is not None:
            self.table[keys] = np.arange(n, dtype=np.int32)
            try:
                for j, off in enumerate(offsets):
                    out[:, j] = self.table[keys + off]
            finally:
                self.table[keys] = -1
            return out
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        for j, off in enumerate(offsets):
            query = keys + off
            pos = np.minimum(np.searchsorted(sorted_keys, query), n - 1)
            found = sorted_keys[pos] == query
            out[found, j] = order[pos[found]]
        return out


def fit_table_plane(
    points: np.ndarray,
    *,
    distance_threshold: float,
    iterations: int,
    sample_points: int,
    max_tilt_deg: float,
    min_inliers: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray | None, int]:
    """RANSAC for the dominant, roughly horizontal plane of ``points`` ``(M, 3)``.

    Hypotheses (three random sample points each) are scored on a random sample of at most
    ``sample_points`` points, all at once; the best is refined by a least-squares fit (the
    smallest principal axis) of its inliers among all points, twice.

    Returns:
        ``(plane, inliers)``: ``plane`` ``(4,)`` float64 ``(a, b, c, d)`` with unit normal
        pointing to ``+z`` (``a x + b y + c z + d`` is the height above the plane), or None when
        no plane within ``max_tilt_deg`` of horizontal has ``min_inliers`` inliers, or when the
        best one has more points below it than above it (then it is not a table).
    """
    m = len(points)
    if m < max(3, min_inliers):
        return None, 0
    # Rows of coordinates (3, M): the fits below are matrix products, which numpy does far
    # faster than reductions along a (M, 3) array.
    cols = np.ascontiguousarray(points.T, dtype=np.float64)
    sample = cols[:, rng.integers(0, m, size=min(sample_points, m))]
    tri = sample.T[rng.integers(0, sample.shape[1], size=(iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals[ok] /= norms[ok, None]
    normals[normals[:, 2] < 0] *= -1
    min_cos = math.cos(math.radians(max_tilt_deg)) - 1e-9
    ok &= normals[:, 2] >= min_cos
    if not ok.any():
        return None, 0
    normals = normals[ok]
    offsets = -np.einsum("ij,ij->i", normals, tri[ok, 0])
    dist = normals.astype(np.float32) @ sample.astype(np.float32)
    dist += offsets.astype(np.float32)[:, None]
    scores = np.count_nonzero(np.abs(dist) <= distance_threshold, axis=1)
    best = int(np.argmax(scores))
    normal, offset = normals[best], float(offsets[best])
    for _ in range(2):
        weight = (np.abs(normal @ cols + offset) <= distance_threshold).astype(np.float64)
        count = float(weight.sum())
        if count < 3:
            return None, int(count)
        centre = (cols @ weight) / count
        scatter = (cols * weight) @ cols.T / count - np.outer(centre, centre)
        _, vecs = np.linalg.eigh(scatter)
        refined = vecs[:, 0]
        if refined[2] < 0:
            refined = -refined
        if refined[2] < min_cos:  # refinement tilted past the limit: keep the hypothesis
            break
        normal, offset = refined, -float(refined @ centre)
    height = normal @ cols + offset
    count = int(np.count_nonzero(np.abs(height) <= distance_threshold))
    if count < min_inliers:
        return None, count
    # The table is the lowest large surface: a plane with more points below it than above it is
    # the top of something (a box, a shelf), not the table.
    if np.count_nonzero(height < -distance_threshold) > np.count_nonzero(
        height > distance_threshold
    ):
        return None, count
    return np.array([*normal, offset]), count


#: Brightness, as a fraction of the table's, outside which a point is not table whatever its
#: chromaticity: far darker than a shadow (a black pan or bowl, whose chromaticity is noise)
#: or far brighter than a highlight. Shadows and highlights on the table stay inside.
TABLE_BRIGHTNESS_RANGE: tuple[float, float] = (0.45, 1.8)


def voxel_colours(
    inverse: np.ndarray,
    colours: np.ndarray,
    coloured: np.ndarray | None,
    voxels: int,
    counts: np.ndarray | None = None,
) -> np.ndarray:
    """Each voxel's mean colour ``(M, 3)`` float32 (8-bit RGB; NaN for a voxel with no
    coloured point) from the points' ``colours (n, 3)`` uint8, their voxels ``inverse (n,)``
    and which have a colour ``coloured (n,)`` (None: all, and then ``counts``, the points per
    voxel that :meth:`KeyIndex.downsample` gives, saves counting them again)."""
    where = inverse if coloured is None else inverse[coloured]
    rgb = colours if coloured is None else colours[coloured]
    if coloured is not None or counts is None:
        counts = np.bincount(where, minlength=voxels)
    counts = counts.astype(np.float64)
    out = np.empty((voxels, 3), dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(3):
            out[:, k] = np.bincount(where, weights=rgb[:, k], minlength=voxels) / counts
    return out


def off_table_colour(
    height: np.ndarray,
    colours: np.ndarray,
    *,
    band: tuple[float, float],
    inlier_distance: float,
    min_distance: float,
    max_reference: int = 4096,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Voxels on the table plane that are not of the table's colour: what lies flat on the
    table (a knife, a spoon, a cloth), thinner than the depth noise.

    Colours are compared by chromaticity, ``(R, G) / (R + G + B)``, which a shadow or a
    highlight leaves alone: the table's colour is the per-channel median of the plane's inlier
    voxels (``|height| <= inlier_distance``; at most ``max_reference`` of them, evenly spaced).
    A voxel in the ``band`` of heights is kept when
    its mean colour's chromaticity is farther than ``min_distance`` from the table's, or its
    brightness is outside :data:`TABLE_BRIGHTNESS_RANGE` of the table's. A voxel is judged by
    the mean of its points, so one that an object's edge only touches stays table.

    Args:
        height: ``(M,)`` each voxel's height above the table plane, metres.
        colours: ``(M, 3)`` each voxel's mean colour (:func:`voxel_colours`; NaN: none).
        band: ``(low, high)`` heights of the voxels looked at.

    Returns:
        ``(voxels, table_colour)``: the kept voxels' indices, sorted; the table's colour
        ``(3,)`` float32, 8-bit RGB (None when no coloured voxel lies on the plane).
    """
    known = ~np.isnan(colours[:, 0])
    look = np.flatnonzero(known & (height >= band[0]) & (height <= band[1]))
    empty = np.zeros(0, dtype=np.int64)
    reference = look[np.abs(height[look]) <= inlier_distance]
    if len(reference) == 0:
        return empty, None
    if len(reference) > max_reference:
        reference = reference[:: -(-len(reference) // max_reference)]
    table = np.median(colours[reference], axis=0).astype(np.float32)
    rgb = colours[look]
    brightness = rgb.sum(axis=1)
    table_brightness = max(float(table.sum()), 1.0)
    chroma = rgb[:, :2] / np.maximum(brightness, 1.0)[:, None]
    diff = chroma - table[:2] / table_brightness
    ratio = brightness / table_brightness
    low, high = TABLE_BRIGHTNESS_RANGE
    off = np.einsum("ij,ij->i", diff, diff) > np.float32(min_distance) ** 2
    off |= (ratio < low) | (ratio > high)
    return look[off], table


def connected_components(neighbours: np.ndarray) -> np.ndarray:
    """Component labels ``(n,)`` of a graph given as a neighbour table ``(n, K)`` (``-1`` none).

    Every label is the smallest vertex index of its component. Edges may be listed from one
    end or both. Hook-and-compress (Shiloach-Vishkin style): every edge between two trees hooks
    the larger root under the smaller, then pointer jumping flattens the trees; edges inside one
    tree are dropped for good, so few rounds over a shrinking edge list suffice.
    """
    n = len(neighbours)
    labels = np.arange(n, dtype=np.int64)
    if n == 0 or neighbours.shape[1] == 0:
        return labels
    flat = neighbours.ravel()
    edges = np.flatnonzero(flat >= 0)
    src, dst = edges // neighbours.shape[1], flat[edges]
    while len(src):
        a, b = labels[src], labels[dst]
        apart = a != b
        if not apart.any():
            break
        src, dst, a, b = src[apart], dst[apart], a[apart], b[apart]
        # Roots only point to smaller indices, so no cycle can form.
        np.minimum.at(labels, np.maximum(a, b), np.minimum(a, b))
        while True:
            jumped = labels[labels]
            if np.array_equal(jumped, labels):
                break
            labels = jumped
    return labels


def choose_target(
    clusters: Sequence[np.ndarray],
    workspace_centre: Sequence[float],
    scorer: Callable[[np.ndarray], float] | None = None,
    mode: str = "nearest",
) -> int:
    """Index of the target among ``clusters`` (each ``(K_j, 3)``).

    With a ``scorer`` (cluster points -> score, higher is better: the model's confidence that the
    cluster is the object the request names) and more than one cluster, the best-scored cluster
    wins (NaN scores lose). Otherwise ``mode`` decides: ``"nearest"``, the cluster whose centroid
    is nearest ``workspace_centre`` in x and y (height does not bias it to tall objects), or
    ``"largest"``, the one with most points.

    Raises:
        ValueError: no clusters, or an unknown mode.
    """
    if len(clusters) == 0:
        raise ValueError("no clusters to choose a target from")
    if scorer is not None and len(clusters) > 1:
        scores = np.array([float(scorer(c)) for c in clusters], dtype=np.float64)
        scores[np.isnan(scores)] = -np.inf
        if np.isfinite(scores).any() or (scores == np.inf).any():
            return int(np.argmax(scores))
    if len(clusters) == 1:
        return 0
    if mode == "largest":
        return int(np.argmax([len(c) for c in clusters]))
    if mode != "nearest":
        raise ValueError(f"unknown target selection mode {mode!r}; use 'nearest' or 'largest'")
    centre = np.asarray(workspace_centre, dtype=np.float64)[:2]
    dists = [
        np.linalg.norm(np.asarray(c, np.float64)[:, :2].mean(axis=0) - centre) for c in clusters
    ]
    return int(np.argmin(dists))


def transfer_scores(
    source_points: np.ndarray, source_scores: np.ndarray, target_points: np.ndarray
) -> np.ndarray:
    """Give every target point ``(T, 3)`` the score ``(S,)`` of its nearest source point ``(S, 3)``.

    For a model that scores a resampled copy of the object: map its scores back onto
    ``PerceptionResult.object_points`` (or any other points of the object).
    """
    src = np.asarray(source_points, dtype=np.float32)
    scores = np.asarray(source_scores)
    tgt = np.asarray(target_points, dtype=np.float32)
    if src.ndim != 2 or src.shape[1] != 3 or len(scores) != len(src):
        raise ValueError(
            f"source points {src.shape} and scores {scores.shape} must be (S, 3) and (S,)"
        )
    if tgt.ndim != 2 or tgt.shape[1] != 3:
        raise ValueError(f"target points must be (T, 3), got {tgt.shape}")
    if len(src) == 0:
        raise ValueError("cannot transfer scores from an empty source cloud")
    out = np.empty(len(tgt), dtype=scores.dtype)
    src_sq = (src * src).sum(axis=1)
    chunk = max(1, 4_000_000 // max(len(src), 1))
    for start in range(0, len(tgt), chunk):
        part = tgt[start : start + chunk]
        # |t - s|^2 up to the constant |t|^2 per row, which does not change the argmin.
        d = src_sq[None, :] - 2.0 * part @ src.T
        out[start : start + chunk] = scores[np.argmin(d, axis=1)]
    return out
