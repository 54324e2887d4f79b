"""Each stage on synthetic data with a known answer."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from voxafford_core.geometry import compose
from voxafford_core.perception import CloudError, choose_target, stages, transfer_scores
from voxafford_core.perception.stages import (
    KeyIndex,
    VoxelGrid,
    as_points,
    connected_components,
    fit_table_plane,
    transform_crop,
)

LO = np.array([0.0, -0.5, -0.1], dtype=np.float32)
HI = np.array([1.0, 0.5, 0.5], dtype=np.float32)


def test_as_points_shapes_and_types() -> None:
    organised = np.zeros((4, 5, 3), dtype=np.float64)
    out = as_points(organised)
    assert out.shape == (20, 3) and out.dtype == np.float32
    view = np.zeros((7, 3), dtype=np.float32)
    assert as_points(view) is view  # no copy when already right
    assert as_points(np.zeros((0,))).shape == (0, 3)
    for bad, match in [
        (np.zeros((5, 4)), r"expected points of shape \(N, 3\)"),
        (np.array(["a", "b", "c"]), "real numbers"),
        (np.zeros((3, 3), dtype=bool), "real numbers"),
        (np.zeros((3, 3), dtype=complex), "real numbers"),
        (object(), "real numbers"),
    ]:
        with pytest.raises(CloudError, match=match):
            as_points(bad, "cloud")


def test_transform_crop_moves_points_and_drops_invalid() -> None:
    t = compose([0.5, 0.0, 0.2], [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])  # 90 deg about z
    pts = np.array(
        [
            [0.0, 0.0, 0.0],  # -> (0.5, 0, 0.2) inside
            [0.1, 0.2, 0.0],  # -> (0.3, 0.1, 0.2) inside
            [np.nan, 0.0, 0.0],
            [np.inf, 0.0, 0.0],
            [0.0, -np.inf, 0.0],
            [0.0, 0.0, 5.0],  # -> z = 5.2, outside
            [0.0, 0.6, 0.0],  # -> x = -0.1, outside
        ],
        dtype=np.float32,
    )
    out = transform_crop(pts, t, LO, HI)
    assert out.shape == (3, 2) and out.dtype == np.float32
    np.testing.assert_allclose(out.T, [[0.5, 0.0, 0.2], [0.3, 0.1, 0.2]], atol=1e-6)


def test_box_edges_are_inclusive() -> None:
    pts = np.array([LO, HI], dtype=np.float32)
    assert transform_crop(pts, np.eye(4), LO, HI).shape == (3, 2)


@pytest.mark.parametrize("dense", [True, False])
def test_voxel_downsample_matches_brute_force(dense: bool, monkeypatch) -> None:
    if not dense:
        monkeypatch.setattr(stages, "DENSE_GRID_MAX_CELLS", 0)
    grid = VoxelGrid.over_box(LO, HI, 0.01)
    assert grid.dense is dense
    index = KeyIndex(grid)
    rng = np.random.default_rng(0)
    pts = (LO + rng.random((5000, 3)) * (HI - LO) * 0.1).astype(np.float32)  # dense corner
    centroids, keys, counts, inverse = index.downsample(pts.T.copy())
    cells = np.floor((pts.astype(np.float64) - grid.origin) / 0.01).astype(np.int64)
    uniq, inv_ref, cnt_ref = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    assert len(centroids) == len(uniq) == len(keys) and counts.sum() == len(pts)
    # Same partition of the points, whatever the voxel order.
    for v in range(len(uniq)):
        members = inverse[inv_ref.ravel() == v]
        assert np.all(members == members[0])
        np.testing.assert_allclose(
            centroids[members[0]], pts[inv_ref.ravel() == v].mean(axis=0), atol=1e-6
        )
        assert counts[members[0]] == cnt_ref[v]
    if index.table is not None:
        assert (index.table == -1).all()  # the lookup table is left clean


@pytest.mark.parametrize("dense", [True, False])
def test_neighbours_lookup(dense: bool, monkeypatch) -> None:
    if not dense:
        monkeypatch.setattr(stages, "DENSE_GRID_MAX_CELLS", 0)
    grid = VoxelGrid.over_box(LO, HI, 0.01)
    index = KeyIndex(grid)
    cells = np.array([[5, 5, 5], [6, 5, 5], [5, 7, 5], [40, 40, 40]])
    pts = (grid.origin + (cells + 0.5) * 0.01).astype(np.float32)
    keys = grid.keys(pts.T.copy())
    offsets = grid.offset_keys(np.sqrt(3.0))
    assert len(offsets) == 26
    nbr = index.neighbours(keys, offsets)
    found = {(i, int(j)) for i, row in enumerate(nbr) for j in row if j >= 0}
    assert found == {(0, 1), (1, 0)}
    assert len(grid.offset_keys(2.0)) == 32


def _plane_cloud(
    rng: np.random.Generator,
    normal: np.ndarray,
    n: int = 20000,
    clutter_z: tuple[float, float] = (0.15, 0.4),
) -> np.ndarray:
    normal = normal / np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    ab = rng.uniform(-0.3, 0.3, (n, 2))
    plane = 0.1 * normal + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, 0.001, (n, 1)) * normal
    clutter = rng.uniform([-0.3, -0.3, clutter_z[0]], [0.3, 0.3, clutter_z[1]], (n // 4, 3))
    return np.concatenate([plane, clutter]).astype(np.float32)


def test_plane_fit_recovers_a_noisy_tilted_table() -> None:
    rng = np.random.default_rng(1)
    normal = np.array([0.1, -0.05, 1.0])
    pts = _plane_cloud(rng, normal)
    plane, inliers = fit_table_plane(
        pts,
        distance_threshold=0.005,
        iterations=100,
        sample_points=2000,
        max_tilt_deg=25,
        min_inliers=100,
        rng=np.random.default_rng(0),
    )
    assert plane is not None
    unit = normal / np.linalg.norm(normal)
    assert np.degrees(np.arccos(min(1.0, plane[:3] @ unit))) < 0.5
    assert abs(plane[3] + 0.1) < 0.001  # the plane passes through 0.1 * normal
    assert 19000 <= inliers <= 20500


def test_plane_fit_rejects_planes_beyond_the_tilt_limit() -> None:
    rng = np.random.default_rng(2)
    # A wall, 79 degrees from horizontal, with clutter on its +z side.
    pts = _plane_cloud(rng, np.array([1.0, 0.0, 0.2]), clutter_z=(0.5, 0.6))
    kw = dict(distance_threshold=0.005, iterations=100, sample_points=2000, min_inliers=1000)
    plane, _ = fit_table_plane(pts, max_tilt_deg=25, rng=np.random.default_rng(0), **kw)
    assert plane is None
    plane, _ = fit_table_plane(pts, max_tilt_deg=90, rng=np.random.default_rng(0), **kw)
    assert plane is not None and abs(plane[0]) > 0.95


def test_plane_with_most_points_below_is_not_a_table() -> None:
    rng = np.random.default_rng(4)
    pts = _plane_cloud(rng, np.array([0.0, 0.0, 1.0]), clutter_z=(-0.3, 0.05))  # a shelf top
    kw = dict(distance_threshold=0.005, iterations=100, sample_points=2000, min_inliers=1000)
    plane, inliers = fit_table_plane(pts, max_tilt_deg=25, rng=np.random.default_rng(0), **kw)
    assert plane is None and inliers > 19000


def test_plane_fit_needs_enough_points() -> None:
    pts = np.zeros((10, 3), dtype=np.float32)
    plane, count = fit_table_plane(
        pts,
        distance_threshold=0.01,
        iterations=10,
        sample_points=100,
        max_tilt_deg=25,
        min_inliers=200,
        rng=np.random.default_rng(0),
    )
    assert plane is None and count == 0


def _bfs_components(nbr: np.ndarray) -> np.ndarray:
    n = len(nbr)
    adj = [set() for _ in range(n)]
    for i, row in enumerate(nbr):
        for j in row:
            if j >= 0:
                adj[i].add(int(j))
                adj[int(j)].add(i)
    labels = np.full(n, -1)
    for s in range(n):
        if labels[s] >= 0:
            continue
        labels[s] = s
        queue = deque([s])
        while queue:
            i = queue.popleft()
            for j in adj[i]:
                if labels[j] < 0:
                    labels[j] = s
                    queue.append(j)
    return labels


@pytest.mark.parametrize("seed", range(5))
def test_connected_components_match_bfs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, k = 300, 3
    nbr = rng.integers(0, n, size=(n, k))
    nbr[rng.random((n, k)) < 0.6] = -1  # sparse: many components
    np.testing.assert_array_equal(connected_components(nbr), _bfs_components(nbr))


def test_connected_components_on_a_long_chain() -> None:
    n = 2000  # a path, listed from one end: the worst case for label propagation
    nbr = np.full((n, 1), -1)
    nbr[:-1, 0] = np.arange(1, n)
    np.testing.assert_array_equal(connected_components(nbr), np.zeros(n))
    assert len(connected_components(np.zeros((0, 4), dtype=np.int64))) == 0


def test_choose_target_modes() -> None:
    near_small = np.array([[0.52, 0.01, 0.05]] * 10)
    far_big = np.array([[0.8, 0.3, 0.05]] * 50)
    centre = (0.5, 0.0, 0.3)
    assert choose_target([far_big, near_small], centre) == 1
    assert choose_target([far_big, near_small], centre, mode="largest") == 0
    assert choose_target([far_big, near_small], centre, scorer=lambda c: -len(c)) == 1
    assert choose_target([far_big, near_small], centre, scorer=lambda c: len(c)) == 0
    # A NaN score loses; all-NaN falls back to the mode.
    assert (
        choose_target(
            [far_big, near_small], centre, scorer=lambda c: np.nan if len(c) == 50 else 0.0
        )
        == 1
    )
    assert choose_target([far_big, near_small], centre, scorer=lambda c: np.nan) == 1
    assert choose_target([far_big], centre, scorer=lambda c: 1 / 0) == 0  # one: not scored
    with pytest.raises(ValueError, match="no clusters"):
        choose_target([], centre)
    with pytest.raises(ValueError, match="unknown target selection"):
        choose_target([far_big, near_small], centre, mode="median")


def test_transfer_scores_nearest_neighbour() -> None:
    src = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    scores = np.array([0.1, 0.9])
    tgt = np.array([[0.1, 0.0, 0.0], [0.8, 0.1, 0.0], [0.45, 0.0, 0.0]])
    np.testing.assert_allclose(transfer_scores(src, scores, tgt), [0.1, 0.9, 0.1])
    with pytest.raises(ValueError, match="empty source"):
        transfer_scores(np.zeros((0, 3)), np.zeros(0), tgt)
    with pytest.raises(ValueError, match=r"\(S, 3\) and \(S,\)"):
        transfer_scores(src, scores[:1], tgt)
