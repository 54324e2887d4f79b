"""The natural-language held-out query set: its coverage, its form, and that it stays held out
(no training phrase contains one of its phrasings: test_grammar)."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import pytest

from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES
from voxafford_core.evaluate import NATURAL_QUERIES, QuerySet, load_queries

FAMILIES = {"imperative", "question", "indirect"}


@pytest.fixture(scope="module")
def entries() -> list[dict]:
    return json.loads(Path(NATURAL_QUERIES).read_text())["queries"]


def test_the_set_covers_every_pair_with_several_phrasings(entries) -> None:
    assert len(entries) >= 300
    pairs = Counter((e["category"], e["affordance"]) for e in entries)
    expected = {(c, a) for c, table in CATEGORY_AFFORDANCES.items() for a in table}
    assert set(pairs) == expected
    assert min(pairs.values()) >= 4
    assert {e["affordance"] for e in entries} == set(AFFORDANCES)
    assert {e["family"] for e in entries} == FAMILIES
    assert min(Counter(e["family"] for e in entries).values()) >= 60
    # Every affordance can be asked of any cloud with a phrasing that names no object or part.
    generic = {e["affordance"] for e in entries if not e["names_object"] and not e["names_part"]}
    assert generic == set(AFFORDANCES)


def test_the_set_is_written_as_people_type(entries) -> None:
    texts = [e["text"] for e in entries]
    assert len({(e["category"], e["text"].lower()) for e in entries}) == len(entries)
    assert sum(t[0].islower() for t in texts) > 0.8 * len(texts)
    assert sum(not t.endswith((".", "?", "!")) for t in texts) > 0.7 * len(texts)
    assert sum(not e["names_object"] for e in entries) >= 60
    assert sum(e["names_part"] for e in entries) >= 60
    typos = {"teh", "hanlde", "botle", "opne", "knfie", "wher", "pul", "chiar", "sissors"}
    assert sum(bool(typos & set(re.findall(r"[a-z]+", t.lower()))) for t in texts) >= 8
    for e in entries:
        assert e["text"] == " ".join(e["text"].split()), e["text"]


def test_the_set_loads_as_a_query_set(entries) -> None:
    qs = load_queries("natural")
    assert isinstance(qs, QuerySet) and len(qs.queries) == len(entries)
    assert qs.name == "natural_queries"
    assert {q.text for q in qs.choices("mug", "grasp")} == {
        e["text"] for e in entries if (e["category"], e["affordance"]) == ("mug", "grasp")
    }
    # A knife is never asked where to sit with a phrasing about a chair.
    assert all(not q.names_object for q in qs.choices("knife", "sittable"))
