"""Affordance vocabularies, category regions and soft scores; instruction templates."""

from __future__ import annotations

import re

import numpy as np
import pytest

from voxafford_core.data.affordances import (
    AFFORDANCES,
    CATEGORY_AFFORDANCES,
    OPENAD_CLASSES,
    OPENAD_OPEN_NAMES,
    affordance_scores,
    hard_labels,
    open_name,
    soft_region_scores,
)
from voxafford_core.data.instructions import (
    TEMPLATES,
    affordance_phrase,
    as_instruction,
    make_answer,
    make_instruction,
    names_an_object,
    object_phrase,
    told_instruction,
    unname_object,
    with_category,
)
from voxafford_core.data.shapes import CATEGORIES, make_shape


def test_vocabularies_match_the_data_sets() -> None:
    assert len(AFFORDANCES) == 18 and AFFORDANCES[10] == "displaY"
    assert AFFORDANCES[:3] == ("grasp", "contain", "lift") and AFFORDANCES[-1] == "stab"
    assert OPENAD_CLASSES == (*AFFORDANCES, "none")
    assert len(OPENAD_OPEN_NAMES) == 19
    assert open_name("grasp") == "grab" and open_name("sittable") == "take a seat"
    assert open_name("stab") == "jab" and open_name("none") == "none"
    with pytest.raises(ValueError, match="unknown affordance"):
        open_name("display")


def test_mug_regions_follow_affordancenet() -> None:
    mug = CATEGORY_AFFORDANCES["mug"]
    assert mug["grasp"] == ("handle",) and mug["contain"] == ("inner",)
    assert mug["pourable"] == ("rim",) and mug["wrap_grasp"] == ("body",)
    assert {"lift", "move"} <= set(mug)


def test_soft_scores_on_a_line() -> None:
    x = np.linspace(0.0, 1.0, 101)
    points = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    inside = x < 0.5
    s = soft_region_scores(points, inside, band=0.2)
    assert s.dtype == np.float32
    np.testing.assert_array_equal(s >= 0.5, inside)  # binarised at 0.5 is exactly the region
    assert np.all(s[x <= 0.38] == 1.0) and np.all(s[x >= 0.62] == 0.0)  # core and far outside
    assert np.all(np.diff(s) <= 1e-7)  # falls monotonically across the band
    assert 0.0 < s[55] < 0.5 < s[45] < 1.0
    assert np.all(soft_region_scores(points, np.ones(101, bool), band=0.2) == 1.0)
    assert np.all(soft_region_scores(points, np.zeros(101, bool), band=0.2) == 0.0)
    with pytest.raises(ValueError, match="band"):
        soft_region_scores(points, inside, band=0.0)


def test_normals_ignore_the_far_side_of_a_thin_wall() -> None:
    # Two parallel sheets 0.01 apart: the upper one (normal +z) is the region.
    g = np.linspace(-1, 1, 21)
    xx, yy = np.meshgrid(g, g)
    sheet = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1)
    points = np.concatenate([sheet + np.array([0, 0, 0.01]), sheet])
    normals = np.concatenate(
        [np.tile([0, 0, 1.0], (len(sheet), 1)), np.tile([0, 0, -1.0], (len(sheet), 1))]
    )
    inside = np.arange(len(points)) < len(sheet)
    naive = soft_region_scores(points, inside, band=0.2)
    aware = soft_region_scores(points, inside, band=0.2, normals=normals)
    assert naive[inside].max() < 0.6  # every point looks like a boundary point
    assert np.all(aware[inside] == 1.0) and np.all(aware[~inside] == 0.0)


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_category_has_its_affordances(category: str) -> None:
    rng = np.random.default_rng(0)
    mesh = make_shape(category, rng)
    points, parts, normals = mesh.sample_points(3000, rng, with_normals=True)
    points = (points - points.mean(0)) / np.linalg.norm(points - points.mean(0), axis=1).max()
    scores = affordance_scores(category, points, parts, normals=normals)
    assert set(scores) == set(AFFORDANCES)
    table = CATEGORY_AFFORDANCES[category]
    assert table
    for aff in AFFORDANCES:
        if aff in table:
            expected = np.isin(parts, [mesh.part_id(p) for p in table[aff]])
            np.testing.assert_array_equal(scores[aff] >= 0.5, expected)
            assert expected.any()
        else:
            assert np.all(scores[aff] == 0.0)
    labels = hard_labels(scores)
    assert labels.dtype == np.int64 and labels.min() >= 0 and labels.max() <= 18


def test_hard_labels_pick_the_strongest_and_none() -> None:
    scores = {a: np.zeros(3, np.float32) for a in AFFORDANCES}
    scores["grasp"][:] = [0.9, 0.6, 0.1]
    scores["contain"][:] = [0.7, 0.8, 0.2]
    np.testing.assert_array_equal(hard_labels(scores), [0, 1, 18])


def test_instructions() -> None:
    assert len(TEMPLATES) >= 30
    rng = np.random.default_rng(0)
    texts = {make_instruction("mug", "grasp", rng) for _ in range(200)}
    assert len(texts) > 25
    assert all("mug" in t.lower() and "grasp" in t.lower() for t in texts)
    assert any("the mug's handle" in t for t in texts)
    open_texts = [make_instruction("chair", "sittable", rng, vocabulary="open") for _ in range(50)]
    assert all("take a seat" in t.lower() and "sit on" not in t.lower() for t in open_texts)
    assert affordance_phrase("pourable") == "tip the contents out of"
    assert make_answer("mug", "grasp").endswith("[SEG].") and "handle" in make_answer(
        "mug", "grasp"
    )
    with pytest.raises(ValueError, match="vocabulary"):
        affordance_phrase("grasp", "klingon")


def test_queries_are_put_in_the_training_form() -> None:
    assert as_instruction("grasp the mug by its handle") == "Grasp the mug by its handle."
    assert as_instruction("  where can I  pour\tfrom it?  ") == "Where can I pour from it?"
    assert as_instruction("Lift it!") == "Lift it!"
    assert as_instruction("   ") == ""
    # Every training instruction is already in that form.
    rng = np.random.default_rng(1)
    for category in ("mug", "pan", "knife", "chair"):
        for affordance in CATEGORY_AFFORDANCES[category]:
            for vocabulary in ("closed", "open"):
                text = make_instruction(category, affordance, rng, vocabulary=vocabulary)
                assert as_instruction(text) == text


def test_an_unnamed_query_asks_about_the_object() -> None:
    assert unname_object("Where would you grasp this mug?", "mug") == (
        "Where would you grasp this object?"
    )
    assert unname_object("Grasp the headphones by its headband.", "earphone") == (
        "Grasp the object by its headband."
    )
    # The whole word, once; a text without the name stays as it is.
    assert unname_object("Pour from the mugs' mug.", "mug") == "Pour from the mugs' object."
    assert unname_object("Open it.", "door") == "Open it."
    rng = np.random.default_rng(4)
    for category in CATEGORIES:
        for affordance in CATEGORY_AFFORDANCES.get(category, {}):
            text = unname_object(make_instruction(category, affordance, rng), category)
            assert not re.search(rf"\b{object_phrase(category)}\b", text.lower()), text
            assert "object" in text


def test_a_query_that_names_no_object_is_told_the_category() -> None:
    # Named: any of the grammar's names of any category, in any case, singular or plural.
    for text in ("grasp the mug", "hand me the Skillet", "open the bottles", "wear the headphones"):
        assert names_an_object(text), text
    # Not named: pronouns, "the object", and the tabletop's "on the table".
    for text in (
        "grasp it by the handle",
        "where do I hold this?",
        "pick up the thing on the table",
    ):
        assert not names_an_object(text), text
    assert names_an_object("wipe the table")
    assert with_category("grasp it by the handle", "mug") == (
        "grasp it by the handle (the object is a mug)."
    )
    assert with_category(" where do I hold this? ", "earphone") == (
        "where do I hold this (the object is a pair of headphones)."
    )
    assert with_category("open it", "trashcan") == "open it (the object is a trash can)."
    assert with_category("lift it", "anvil").endswith("(the object is an anvil).")
    with pytest.raises(ValueError, match="category"):
        with_category("lift it", "  ")
    # What the model reads: told, or not, and in the training instructions' form either way.
    assert told_instruction("grasp it by the handle", "mug") == (
        "Grasp it by the handle (the object is a mug)."
    )
    assert told_instruction("where do I hold this? ", None) == "Where do I hold this?"
    assert told_instruction("lift it", "") == "Lift it."
    # Every templated instruction names its object; unnamed, none does.
    rng = np.random.default_rng(5)
    for category in CATEGORIES:
        for affordance in CATEGORY_AFFORDANCES.get(category, {}):
            for vocabulary in ("closed", "open"):
                text = make_instruction(category, affordance, rng, vocabulary=vocabulary)
                assert names_an_object(text), text
                assert not names_an_object(unname_object(text, category)), text
