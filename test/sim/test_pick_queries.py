"""The pick benchmark's everyday phrasings (bench/pick_queries.json): complete, and none of them
a training template or a held-out evaluation query."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

from voxafford_core.data.affordances import AFFORDANCES
from voxafford_core.data.instructions import (
    TEMPLATES,
    TEMPLATES_WITH_PART,
    affordance_phrase,
    object_phrase,
)

ROOT = Path(__file__).resolve().parents[2]
QUERIES = json.loads((ROOT / "bench" / "pick_queries.json").read_text())
HANDLED = {"mug", "ladle", "pan", "knife", "_handle"}


def normal(text: str) -> str:
    return " ".join(re.sub(r"[^a-z0-9' ]+", " ", text.lower()).split())


def all_phrasings() -> list[tuple[str, str, str]]:
    return [
        (name, family, q)
        for name, families in QUERIES["objects"].items()
        for family, qs in families.items()
        for q in qs
    ]


def test_every_object_has_every_family():
    assert QUERIES["families"] == ["imperative", "polite", "question", "indirect"]
    for name, families in QUERIES["objects"].items():
        assert list(families) == QUERIES["families"], name
        for family, qs in families.items():
            assert len(qs) >= 4 and len(set(qs)) == len(qs), (name, family)
    phrasings = [q for _, _, q in all_phrasings()]
    assert len(set(phrasings)) == len(phrasings)


def test_each_phrasing_names_its_object_and_handles_by_the_handle():
    for name, family, q in all_phrasings():
        named = "{object}" if name.startswith("_") else name
        synonyms = {"pan": ("pan", "skillet")}.get(name, (named,))
        assert any(s in q for s in synonyms), (name, q)
        if name in HANDLED:
            assert "handle" in q, (name, q)
        else:
            assert "handle" not in q, (name, q)
        if family == "question":
            assert q.endswith("?"), q


def test_no_phrasing_is_a_training_template():
    rendered = set()
    objects = [n for n in QUERIES["objects"] if not n.startswith("_")]
    phrases = {affordance_phrase(a, v) for a in AFFORDANCES for v in ("closed", "open")}
    for template, obj, aff in itertools.product(TEMPLATES, objects, phrases):
        rendered.add(normal(template.format(object=object_phrase(obj), affordance=aff)))
    # The templates that name the part are only ever filled with the closed-set phrases.
    closed = {affordance_phrase(a, "closed") for a in AFFORDANCES}
    for template, obj, aff, part in itertools.product(
        TEMPLATES_WITH_PART, objects, closed, ("handle", "body")
    ):
        rendered.add(normal(template.format(object=obj, affordance=aff, part=part)))
    clash = [q for _, _, q in all_phrasings() if normal(q) in rendered]
    assert not clash


def test_no_phrasing_is_a_held_out_evaluation_query():
    path = ROOT / "voxafford_core" / "data" / "heldout" / "natural_queries.json"
    if not path.is_file():
        return
    held_out = {normal(q) for q in re.findall(r'"([^"]{8,})"', path.read_text())}
    clash = [q for _, _, q in all_phrasings() if normal(q) in held_out]
    assert not clash
