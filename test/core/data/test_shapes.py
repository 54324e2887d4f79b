"""Parametric part-labelled meshes: valid, closed, outward, real-sized, deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from voxafford_core.data.shapes import CATEGORIES, PART_NAMES, PartMesh, make_shape

REQUIRED = ("mug", "cup", "bowl", "bottle", "knife", "scissors", "pan", "ladle", "fruit", "vase",
            "bag", "laptop", "door", "faucet", "chair", "table")  # fmt: skip


def _components(mesh: PartMesh) -> list[np.ndarray]:
    """Face index arrays of the connected components (union-find over shared vertices)."""
    parent = np.arange(len(mesh.vertices))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b, c in mesh.faces:
        for u, v in ((a, b), (b, c)):
            ru, rv = find(u), find(v)
            if ru != rv:
                parent[ru] = rv
    roots = np.array([find(int(f[0])) for f in mesh.faces])
    return [np.nonzero(roots == r)[0] for r in np.unique(roots)]


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    t = v[f]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6)


def test_required_categories_are_available() -> None:
    assert set(REQUIRED) <= set(CATEGORIES)
    assert len(CATEGORIES) >= 20


@pytest.mark.parametrize("category", CATEGORIES)
def test_mesh_is_valid_closed_and_outward(category: str) -> None:
    mesh = make_shape(category, np.random.default_rng(7))
    assert mesh.category == category
    assert mesh.vertices.dtype == np.float64 and mesh.vertices.shape[1] == 3
    assert mesh.faces.dtype == np.int64 and mesh.face_parts.dtype == np.int64
    assert mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices)
    assert mesh.part_names == PART_NAMES[category]
    # Every part is present and every face has a valid part.
    assert set(np.unique(mesh.face_parts)) == set(range(len(mesh.part_names)))
    # Resting on z = 0 and centred in x/y.
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    assert lo[2] == pytest.approx(0.0, abs=1e-12)
    assert (lo[:2] + hi[:2]) == pytest.approx([0.0, 0.0], abs=1e-12)
    assert np.all(mesh.face_areas() > 0)
    for comp in _components(mesh):
        f = mesh.faces[comp]
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        directed = set(map(tuple, edges))
        # Closed and consistently oriented: each directed edge once, its reverse present.
        assert len(directed) == len(edges)
        assert all((b, a) in directed for a, b in directed)
        assert _signed_volume(mesh.vertices, f) > 0  # outward (counter-clockwise) faces
    assert mesh.collision_pieces
    for piece in mesh.collision_pieces:
        assert piece.ndim == 2 and piece.shape[1] == 3 and len(piece) >= 4
        assert np.all(piece.min(0) >= lo - 0.01) and np.all(piece.max(0) <= hi + 0.01)


def test_deterministic_per_seed() -> None:
    a = make_shape("mug", np.random.default_rng(3))
    b = make_shape("mug", np.random.default_rng(3))
    c = make_shape("mug", np.random.default_rng(4))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)


def test_unknown_category_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown shape category 'teapot'"):
        make_shape("teapot", np.random.default_rng(0))


def _part_extent(mesh: PartMesh, part: str) -> np.ndarray:
    v = mesh.vertices[mesh.faces[mesh.face_parts == mesh.part_id(part)].reshape(-1)]
    return v.max(0) - v.min(0)


@pytest.mark.parametrize("seed", range(5))
def test_real_world_sizes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mug = make_shape("mug", rng)
    height = mug.vertices[:, 2].max()
    assert 0.08 <= height <= 0.115
    body = _part_extent(mug, "body")
    assert 0.06 <= body[1] <= 0.1  # diameter (y: the handle sticks out along x)
    handle = _part_extent(mug, "handle")
    assert 0.015 <= handle[1] <= 0.026  # the bar's width
    assert np.ptp(mug.vertices[:, 0]) > body[1] + 0.02  # the handle sticks out
    fruit = make_shape("fruit", rng)
    assert 0.055 <= _part_extent(fruit, "body")[:2].max() <= 0.1
    pan = make_shape("pan", rng)
    assert _part_extent(pan, "handle")[0] >= 0.14  # a long handle
    ladle = make_shape("ladle", rng)
    assert np.ptp(ladle.vertices[:, 0]) > 0.2 and _part_extent(ladle, "rim").max() < 0.11


def test_vessel_is_open_with_inner_wall() -> None:
    cup = make_shape("cup", np.random.default_rng(0))
    normals, areas = cup.face_normals(), cup.face_areas()
    centroids = cup.vertices[cup.faces].mean(1)
    radial = centroids[:, :2] / np.linalg.norm(centroids[:, :2], axis=1, keepdims=True)
    dot = np.einsum("ij,ij->i", normals[:, :2], radial)
    body = cup.face_parts == cup.part_id("body")
    inner_wall = (cup.face_parts == cup.part_id("inner")) & (np.abs(normals[:, 2]) < 0.5)
    # Outer wall normals point away from the axis, inner wall normals towards it.
    assert np.average(dot[body], weights=areas[body]) > 0.9
    assert np.average(dot[inner_wall], weights=areas[inner_wall]) < -0.9
    # The cavity is open at the top: inward-facing wall (inner, then rim) reaches the lip.
    top = cup.vertices[:, 2].max()
    assert centroids[dot < -0.5, 2].max() > 0.95 * top
    assert centroids[cup.face_parts == cup.part_id("inner"), 2].max() > 0.75 * top


@pytest.mark.parametrize("category", ["mug", "cup", "pan", "ladle", "bowl"])
def test_collision_pieces_leave_the_cavity_free(category: str) -> None:
    mesh = make_shape(category, np.random.default_rng(1))
    inner = mesh.vertices[mesh.faces[mesh.face_parts == mesh.part_id("inner")].reshape(-1)]
    centre = inner.mean(0)  # a point inside the cavity, above the inner bottom
    centre[2] = 0.5 * (inner[:, 2].min() + inner[:, 2].max())
    for piece in mesh.collision_pieces:
        inside_box = np.all(piece.min(0) <= centre) and np.all(centre <= piece.max(0))
        assert not inside_box


def test_mug_handle_hole_is_free_of_collision_pieces() -> None:
    mug = make_shape("mug", np.random.default_rng(2))
    handle = mug.vertices[mug.faces[mug.face_parts == mug.part_id("handle")].reshape(-1)]
    body = mug.vertices[mug.faces[mug.face_parts == mug.part_id("body")].reshape(-1)]
    # A point between the wall and the handle's outermost bar, at mid handle height.
    hole = np.array([(body[:, 0].max() + handle[:, 0].max()) / 2 - 0.004, 0.0, 0.0])
    hole[2] = (handle[:, 2].min() + handle[:, 2].max()) / 2
    for piece in mug.collision_pieces:
        assert not (np.all(piece.min(0) < hole) and np.all(hole < piece.max(0)))


def test_sample_points_is_area_weighted() -> None:
    mesh = make_shape("mug", np.random.default_rng(0))
    points, parts = mesh.sample_points(40000, np.random.default_rng(1))
    assert points.shape == (40000, 3) and parts.shape == (40000,) and parts.dtype == np.int64
    areas = mesh.face_areas()
    for pid in range(len(mesh.part_names)):
        expected = areas[mesh.face_parts == pid].sum() / areas.sum()
        assert np.mean(parts == pid) == pytest.approx(expected, abs=0.01)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    assert np.all(points >= lo - 1e-9) and np.all(points <= hi + 1e-9)
    _, _, n = mesh.sample_points(10, np.random.default_rng(1), with_normals=True)
    assert n.shape == (10, 3) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    with pytest.raises(ValueError, match="n >= 1"):
        mesh.sample_points(0, np.random.default_rng(0))
