"""Object categories from a cluster's size, and the words that name them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from voxafford_core.data.shapes import CATEGORIES, make_shape
from voxafford_core.perception.categories import (
    CATEGORY_DIPS,
    CATEGORY_SIZES,
    CATEGORY_WORDS,
    DIP_ALLOWANCE,
    QUERY_WORDS,
    ObjectSize,
    consistent_categories,
    find_category,
    footprint,
    measure,
    size_mismatch,
)


def test_every_category_has_a_size_range() -> None:
    assert set(CATEGORY_SIZES) == set(CATEGORIES) == set(CATEGORY_DIPS)
    assert all(0.0 <= lo <= hi <= 1.0 for lo, hi in CATEGORY_DIPS.values())
    for name, ranges in CATEGORY_SIZES.items():
        assert len(ranges) == 3, name
        assert all(0 < lo <= hi for lo, hi in ranges), name
        assert ranges[1][0] >= ranges[2][0] and ranges[1][1] >= ranges[2][1], name


def test_fresh_generator_shapes_fall_in_their_range() -> None:
    # Other shapes than the ones the tables were measured on: the ranges are the generator's.
    # Sizes from the vertices (the extremes), the dip from surface points (its middle).
    rng, surface = np.random.default_rng(12345), np.random.default_rng(0)
    for category in CATEGORIES:
        for _ in range(4):
            shape = make_shape(category, rng)
            sides = dataclasses.replace(measure(np.asarray(shape.vertices)), dip=None)
            assert size_mismatch(sides, category, allowances=False) < 0.03, (category, sides)
            dip = measure(shape.sample_points(4000, surface)[0]).dip
            size = dataclasses.replace(sides, dip=dip)
            assert size_mismatch(size, category, allowances=False) < 0.03, (category, size)
            assert category in consistent_categories(size), (category, size)


def _open_cup(rng: np.random.Generator, n: int = 4000) -> np.ndarray:
    """An open cylinder 7 cm wide and 9 cm tall with its inside bottom 5 mm up."""
    angle = rng.uniform(0, 2 * np.pi, n)
    wall = np.stack([0.035 * np.cos(angle), 0.035 * np.sin(angle), rng.uniform(0, 0.09, n)], 1)
    radius = 0.035 * np.sqrt(rng.random(n // 4))
    angle = rng.uniform(0, 2 * np.pi, n // 4)
    bottom = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.full(n // 4, 0.005)], 1)
    return np.concatenate([wall, bottom])


def _ball(rng: np.random.Generator, n: int = 4000, radius: float = 0.036) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * radius + [0.0, 0.0, radius]


def test_the_top_tells_an_open_cup_from_a_fruit_of_its_size() -> None:
    rng = np.random.default_rng(0)
    cup, ball = measure(_open_cup(rng)), measure(_ball(rng))
    assert cup.dip is not None and cup.dip > 0.9  # the middle is the inside bottom
    assert ball.dip is not None and ball.dip < 0.05  # the middle is the top
    # Footprint and height alone fit both categories ...
    for size in (cup, ball):
        sides = dataclasses.replace(size, dip=None)
        assert {"cup", "fruit"} <= set(consistent_categories(sides)), size
    # ... the dip tells them apart.
    assert "cup" in consistent_categories(cup) and "fruit" not in consistent_categories(cup)
    assert "fruit" in consistent_categories(ball) and "cup" not in consistent_categories(ball)
    # A cup whose inside the cameras cannot see is still open in the middle.
    wall_only = measure(_open_cup(rng)[:4000])
    assert wall_only.dip == 1.0 and "fruit" not in consistent_categories(wall_only)
    assert size_mismatch(dataclasses.replace(cup, dip=0.5), "cup") == pytest.approx(
        CATEGORY_DIPS["cup"][0] - DIP_ALLOWANCE - 0.5
    )


def test_measure_a_rotated_box_on_a_tilted_table() -> None:
    rng = np.random.default_rng(0)
    box = rng.uniform([-0.06, -0.02, 0.0], [0.06, 0.02, 0.1], size=(4000, 3))
    box[:8] = [[x, y, z] for x in (-0.06, 0.06) for y in (-0.02, 0.02) for z in (0.0, 0.1)]
    yaw = np.deg2rad(37.0)
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    tilt = np.deg2rad(8.0)
    rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    offset = np.array([0.5, 0.1, 0.7])
    pts = box @ rz.T @ rx.T + offset
    normal = rx @ [0.0, 0.0, 1.0]
    plane = np.array([*normal, -normal @ offset])
    size = measure(pts, plane)
    np.testing.assert_allclose(size.as_tuple(), (0.1, 0.12, 0.04), atol=0.002)
    # Voxel centroids sit half a voxel inside the surface: the sides grow by one voxel.
    grown = measure(pts, plane, voxel_size=0.005)
    np.testing.assert_allclose(grown.as_tuple(), (0.1025, 0.125, 0.045), atol=0.002)
    with pytest.raises(ValueError, match="non-empty"):
        measure(np.zeros((0, 3)))


def test_footprint_is_the_smallest_rectangle() -> None:
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float) * 0.1
    major, minor = footprint(square - 0.05)
    assert major == pytest.approx(0.1) and minor == pytest.approx(0.1)
    assert footprint(np.zeros((0, 2))) == (0.0, 0.0)


@pytest.mark.parametrize(
    ("size", "yes", "no"),
    [
        (ObjectSize(0.10, 0.12, 0.09), {"mug"}, {"bottle", "knife", "bowl", "pan", "cup"}),
        (ObjectSize(0.23, 0.075, 0.074), {"bottle"}, {"mug", "cup", "fruit", "bowl"}),
        (ObjectSize(0.016, 0.25, 0.03), {"knife"}, {"mug", "scissors", "keyboard"}),
        (ObjectSize(0.07, 0.16, 0.155), {"bowl"}, {"mug", "pan", "cup"}),
        (ObjectSize(0.03, 0.02, 0.018), set(), set(CATEGORIES)),  # a fragment
    ],
)
def test_sizes_separate_categories(size: ObjectSize, yes: set, no: set) -> None:
    found = set(consistent_categories(size))
    assert yes <= found and not (no & found), found
    if yes:
        assert consistent_categories(size)[0] in yes  # the closest range first


def test_size_mismatch_is_a_log_factor() -> None:
    lo = CATEGORY_SIZES["mug"][0][0]
    size = ObjectSize(lo / 2, 0.11, 0.08)  # half the shortest mug, and nothing else off
    assert size_mismatch(size, "mug", allowances=False) == pytest.approx(np.log(2), rel=1e-6)
    assert 0 < size_mismatch(size, "mug") < np.log(2)  # the allowance takes part of it
    with pytest.raises(ValueError, match="unknown category 'teapot'"):
        size_mismatch(size, "teapot")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("mug", ("mug", "mug")),
        ("Coffee Mugs", ("mug", "mug")),
        ("KNIVES", ("knife", "knife")),
        ("a glass", ("glass", "cup")),
        ("trash can", ("trashcan", "trashcan")),
        ("the red apple", ("apple", "fruit")),
        ("teapot", None),
        ("🙂", None),
        ("mug\x00", ("mug", "mug")),
        ("", None),
    ],
)
def test_find_category(text: str, expected: tuple[str, str] | None) -> None:
    assert find_category(text) == expected


def test_query_words_leave_out_what_things_stand_on() -> None:
    assert find_category("put the mug on the table", QUERY_WORDS) == ("mug", "mug")
    assert find_category("open the door", QUERY_WORDS) is None
    assert find_category("open the door") == ("door", "door")
    assert set(QUERY_WORDS.values()) < set(CATEGORY_WORDS.values())


def _visible_points(mesh, cameras: list[np.ndarray], n: int, rng: np.random.Generator):
    """Surface points of faces turned towards any camera and above the table cut."""
    tri = mesh.vertices[mesh.faces]
    centre = tri.mean(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    seen = np.zeros(len(tri), dtype=bool)
    for cam in cameras:
        seen |= ((cam - centre) * normal).sum(axis=1) > 0
    seen &= centre[:, 2] > 0.008
    weight = np.linalg.norm(normal, axis=1) * seen
    face = rng.choice(len(tri), n, p=weight / weight.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


@pytest.mark.parametrize("category", ["mug", "cup", "fruit", "ladle", "pan"])
def test_simulated_objects_seen_by_one_or_three_cameras(category: str) -> None:
    from sim.objects import make_object_mesh

    rng = np.random.default_rng(3)
    cameras = [np.array([0.85 * np.cos(a), 0.85 * np.sin(a), 0.55]) for a in (0.15, 2.2, -2.0)]
    table = np.array([0.0, 0.0, 1.0, 0.0])
    for _ in range(6):
        mesh = make_object_mesh(category, rng)
        yaw = rng.uniform(0, 2 * np.pi)
        rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        mesh.vertices = mesh.vertices @ rz.T
        for seen_by in (cameras, cameras[:1]):
            size = measure(_visible_points(mesh, seen_by, 3000, rng), table)
            assert category in consistent_categories(size), (category, len(seen_by), size)
