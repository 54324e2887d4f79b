"""The natural-language instruction grammar: its whole phrase inventory is free of OpenAD's
open-set names and of the held-out phrasings; its sampler stays inside that inventory."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest

from voxafford_core.data import grammar
from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES, OPENAD_OPEN_NAMES
from voxafford_core.data.grammar import (
    Template,
    contains_open_name,
    find_in_inventory,
    inventory,
    make_natural_instruction,
    normalize,
)
from voxafford_core.data.instructions import affordance_phrase, training_instruction

HELDOUT = Path(grammar.__file__).parent / "heldout" / "natural_queries.json"
PAIRS = [(c, a) for c, table in CATEGORY_AFFORDANCES.items() for a in table]


@pytest.fixture(scope="module")
def table() -> dict:
    return inventory()


@pytest.fixture(scope="module")
def heldout_texts() -> list[str]:
    return sorted({q["text"] for q in json.loads(HELDOUT.read_text())["queries"]})


def _unique_slot_strings(table: dict) -> set[str]:
    seen: dict[int, tuple[str, ...]] = {}
    for temps in table.values():
        for t in temps:
            for slot in t.slots:
                seen.setdefault(id(slot), slot)
    return {s for slot in seen.values() for s in slot}


def test_open_names_are_matched_as_whole_words_in_any_inflection() -> None:
    for text in ("push", "Pushing the door", "it pours", "pourable", "wrapped", "grabbed it",
                 "raising", "rests", "bearing", "heard", "thumbs", "sliced", "jabbing",
                 "unlocked", "clothes", "dragged", "demonstrates", "repositioned",
                 "accommodating", "take a seat", "taking a seat", "took a seat"):  # fmt: skip
        assert contains_open_name(text) is not None, text
        assert grammar.open_name_pattern().search(text) is not None, text
    for text in ("restaurant", "heart", "thumbtack", "pushy", "spout", "the seat", "grabby"):
        assert contains_open_name(text) is None, text
        assert grammar.open_name_pattern().search(text) is None, text


def _every_template_instruction() -> set[str]:
    from voxafford_core.data.instructions import (
        _PART_TEMPLATE_AFFORDANCES,
        TEMPLATES,
        TEMPLATES_WITH_PART,
        _part_phrase,
        object_phrase,
        unname_object,
    )

    texts = set()
    for category, affordance in PAIRS:
        fill = {"affordance": affordance_phrase(affordance), "object": object_phrase(category)}
        pair = {template.format(**fill, part=None) for template in TEMPLATES}
        part = _part_phrase(category, affordance)
        if part is not None and affordance in _PART_TEMPLATE_AFFORDANCES:
            pair |= {t.format(**fill, part=part) for t in TEMPLATES_WITH_PART}
        # Training also asks about "the object" in place of the category's name.
        texts |= pair | {unname_object(t, category) for t in pair}
    return texts


def test_no_template_instruction_uses_an_open_set_name_or_a_held_out_phrasing(
    heldout_texts,
) -> None:
    texts = _every_template_instruction()
    assert len(texts) > 1500
    assert sorted({contains_open_name(t) for t in texts} - {None}) == []
    # The phrases that once leaked, and their replacements.
    assert contains_open_name("pour from") and contains_open_name("wrap your hand around")
    assert [affordance_phrase(a) for a in ("pushable", "pourable", "wrap_grasp")] == [
        "shove", "tip the contents out of", "clasp",
    ]  # fmt: skip
    padded = {f" {normalize(t)} " for t in texts}
    inside = [h for h in heldout_texts if any(f" {normalize(h)} " in t for t in padded)]
    assert inside == []


def test_no_phrase_of_the_inventory_uses_an_open_set_name(table) -> None:
    strings = _unique_slot_strings(table)
    assert len(strings) > 5000
    hits = sorted({(contains_open_name(s), s) for s in strings if contains_open_name(s)})
    assert hits == []
    # The one open-set name of several words could only be formed across slots.
    multi = [n for n in OPENAD_OPEN_NAMES if " " in n]
    assert multi == ["take a seat"]
    forms = ["take a seat", "takes a seat", "taking a seat", "took a seat", "taken a seat"]
    assert find_in_inventory(forms, table) == {}


def test_no_training_phrase_contains_a_held_out_phrasing(table, heldout_texts) -> None:
    assert len(heldout_texts) >= 300
    assert find_in_inventory(heldout_texts, table) == {}


def test_the_grammar_is_large(table) -> None:
    sentences = sum(len(t) for temps in table.values() for t in temps)
    assert sentences > 10_000_000
    for (category, affordance), temps in table.items():
        assert {t.mood for t in temps} == {"imperative", "question", "indirect"}
        verb_phrases = max((t.slots[2] for t in temps if len(t.slots) == 5), key=len)
        assert len(verb_phrases) >= 60, (category, affordance)


def test_the_inventory_search_is_exact_on_a_small_grammar() -> None:
    # Brute force over every sentence of a small product against the slot-wise search.
    t = Template(
        "imperative",
        (
            ("", "please", "hey robot,"),
            ("show me how to",),
            ("pick up this mug", "lift it up", "hold the mug by its handle"),
            ("",),
            ("", "thanks", "for me now"),
        ),
    )
    sentences = [normalize(s) for s in t.sentences()]
    assert len(sentences) == len(t) == 27
    words = sorted({w for s in sentences for w in s.split()})
    candidates = {
        " ".join(s.split()[i:j]) for s in sentences for i in range(8) for j in range(i + 1, 12)
    }
    rng = np.random.default_rng(0)
    candidates |= {" ".join(rng.choice(words, size=int(rng.integers(1, 5)))) for _ in range(300)}
    candidates.discard("")
    found = find_in_inventory(sorted(candidates), {("mug", "grasp"): [t]})
    for c in candidates:
        brute = any(f" {c} " in f" {s} " for s in sentences)
        assert (c in found) == brute, c
    assert "robot show me how to pick" in found and "please hey robot" not in found


def test_samples_stay_inside_the_inventory(table) -> None:
    rng = np.random.default_rng(0)
    for category, affordance in PAIRS:
        texts = {
            make_natural_instruction(category, affordance, rng, typo_prob=0.0) for _ in range(4)
        }
        # Each sample is a sentence of its own pair's grammar.
        own = {(category, affordance): table[(category, affordance)]}
        assert set(find_in_inventory(sorted(texts), own)) == texts


def test_samples_with_noise_never_use_an_open_name_nor_a_held_out_phrasing(heldout_texts) -> None:
    held = [f" {normalize(h)} " for h in heldout_texts]
    rng = np.random.default_rng(1)
    texts = [make_natural_instruction(c, a, rng) for c, a in PAIRS for _ in range(30)]
    assert [t for t in texts if contains_open_name(t)] == []
    padded = [f" {normalize(t)} " for t in texts]
    assert [t for t in padded if any(h in t for h in held)] == []
    # Varied: casing, end punctuation, typos, unnamed objects and part names all occur.
    assert len(set(texts)) > 0.97 * len(texts)
    assert sum(t[0].islower() for t in texts) > 0.3 * len(texts)
    assert sum(t[0].isupper() for t in texts) > 0.3 * len(texts)
    assert sum(t.isupper() for t in texts) > 0.01 * len(texts)
    assert sum(not t.endswith((".", "?", "!")) for t in texts) > 0.2 * len(texts)
    assert sum(t.endswith("?") for t in texts) > 0.1 * len(texts)
    mug = [make_natural_instruction("mug", "grasp", rng) for _ in range(300)]
    assert sum("handle" in t.lower() for t in mug) > 30
    assert sum(not re.search(r"\bmug\b", t.lower()) for t in mug) > 60
    assert any(re.search(r"\b(it|this thing|the object)\b", t.lower()) for t in mug)


def test_sampling_is_deterministic_and_checked() -> None:
    a = [make_natural_instruction("knife", "cut", np.random.default_rng(7)) for _ in range(3)]
    assert len(set(a)) == 1
    b = training_instruction("knife", "cut", np.random.default_rng(7), "natural")
    assert b == a[0]
    assert training_instruction("knife", "cut", np.random.default_rng(7)) != b  # templates
    with pytest.raises(ValueError, match="style"):
        training_instruction("knife", "cut", np.random.default_rng(0), "shakespeare")
    with pytest.raises(ValueError, match="affordance"):
        make_natural_instruction("knife", "fly", np.random.default_rng(0))
    with pytest.raises(ValueError, match="category"):
        make_natural_instruction("robot", "cut", np.random.default_rng(0))
    with pytest.raises(ValueError, match="part_prob"):
        make_natural_instruction("knife", "cut", np.random.default_rng(0), part_prob=2.0)
    # Every template joins its slots as the sampler does.
    (t,) = [t for t in grammar.templates("door", "pull") if t.slots[1] == ("",)][:1]
    assert all("  " not in s for s in itertools.islice(t.sentences(), 200))


def test_no_training_phrase_contains_a_real_mesh_handle_query(table) -> None:
    """The real-mesh evaluation's handle queries, as each mesh is asked them, are held out of
    the grammar too."""
    from voxafford_core.data.real_meshes import load_definitions, load_handle_queries

    queries = load_handle_queries()
    asked = sorted(
        {
            phrase.replace("{object}", name)
            for d in load_definitions()
            if d.category in queries
            for name in {d.display_name, d.category}
            for phrase in queries[d.category]
        }
    )
    assert len(asked) >= 20
    assert find_in_inventory(asked, table) == {}


def test_no_training_phrase_contains_a_pick_benchmark_query(table) -> None:
    """The pick benchmark's everyday phrasings are not training phrases either."""
    spec = json.loads((Path(__file__).parents[3] / "bench" / "pick_queries.json").read_text())
    asked = sorted(
        {
            phrase
            for families in spec["objects"].values()
            for phrases in families.values()
            for phrase in phrases
            if "{object}" not in phrase
        }
    )
    assert len(asked) >= 50
    assert find_in_inventory(asked, table) == {}


def test_the_fresh_affordance_words_are_in_no_training_phrase_nor_held_out_set(
    table, heldout_texts
) -> None:
    """bench/presence_inputs.py chooses the presence head's input by how it carries to these
    words, so no training instruction, OpenAD open-set name or held-out phrasing may use them."""
    spec = json.loads(
        (Path(__file__).parents[3] / "bench" / "fresh_affordance_words.json").read_text()
    )
    assert set(spec["words"]) == set(AFFORDANCES)
    words = sorted({w for ws in spec["words"].values() for w in ws})
    assert len(words) >= 25
    assert find_in_inventory(words, table) == {}
    assert [w for w in words if contains_open_name(w)] == []
    pattern = re.compile(r"\b(" + "|".join(re.escape(w) for w in words) + r")\b")
    assert [t for t in heldout_texts if pattern.search(normalize(t))] == []


def test_mixed_style_draws_templates_and_natural_requests_at_even_odds() -> None:
    from voxafford_core.data.instructions import TEMPLATES

    stems = [t.split("{")[0] for t in TEMPLATES]
    texts = [
        training_instruction("mug", "grasp", np.random.default_rng([3, i]), "mixed")
        for i in range(400)
    ]
    templated = sum(any(t.lower().startswith(s.lower()) for s in stems if s) for t in texts)
    assert 0.3 * len(texts) < templated < 0.7 * len(texts), templated
    again = training_instruction("mug", "grasp", np.random.default_rng([3, 5]), "mixed")
    assert again == texts[5]
