"""The out-of-distribution split: its pairs stay out of stage 2's training items when asked,
and the natural instruction style reaches stage 2 through the training config."""

from __future__ import annotations

from pathlib import Path

import pytest

from voxafford_core.data.affordances import CATEGORY_AFFORDANCES, OOD_PAIRS
from voxafford_core.data.datasets import AffordanceDataset
from voxafford_core.data.generate import GeneratorConfig, generate
from voxafford_core.data.grammar import contains_open_name
from voxafford_core.data.instructions import as_instruction
from voxafford_core.training.config import TrainConfig, load_config
from voxafford_core.training.data import stage2_dataset, stage2_hold_out


@pytest.fixture(scope="module")
def train_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ood_train")
    generate(
        GeneratorConfig(
            out=str(out),
            seed=5,
            shapes_per_class=1,
            val_fraction=0.0,
            views_per_shape=1,
            dense_points=4096,
            categories=("mug", "knife", "bottle"),
            progress=False,
        )
    )
    return out


def test_each_ood_pair_keeps_its_category_and_affordance_elsewhere() -> None:
    assert len(OOD_PAIRS) >= 5 and len(set(OOD_PAIRS)) == len(OOD_PAIRS)
    kept = {(c, a) for c, t in CATEGORY_AFFORDANCES.items() for a in t} - set(OOD_PAIRS)
    for category, affordance in OOD_PAIRS:
        assert affordance in CATEGORY_AFFORDANCES[category]
        assert any(c == category for c, _ in kept) and any(a == affordance for _, a in kept)
    assert ("mug", "wrap_grasp") in OOD_PAIRS and ("knife", "stab") in OOD_PAIRS


def test_stage2_leaves_the_ood_pairs_out_when_asked(train_data) -> None:
    every = stage2_dataset(train_data)
    held = stage2_dataset(train_data, hold_out=stage2_hold_out(True))
    pairs = {(s.category, s.affordance) for s in every.samples}
    ood_here = {p for p in OOD_PAIRS if p[0] in ("mug", "knife", "bottle")}
    assert ood_here == {("mug", "wrap_grasp"), ("knife", "stab"), ("bottle", "openable")}
    assert ood_here <= pairs  # the data has them ...
    left = {(s.category, s.affordance) for s in held.samples}
    assert left == pairs - ood_here  # ... and the held-out items are all that is missing
    assert len(held) == len(
        [s for s in every.samples if (s.category, s.affordance) not in ood_here]
    )
    assert stage2_hold_out(False) == () and stage2_hold_out(True) == OOD_PAIRS
    assert {s.category for s in held.samples} == {"mug", "knife", "bottle"}


def test_stage2_instructions_in_either_style(train_data) -> None:
    templates = stage2_dataset(train_data)
    plain = AffordanceDataset(templates.samples, templates.config)
    # The default style is the templates, item for item.
    assert [templates[i]["instruction"] for i in range(len(templates))] == [
        plain[i]["instruction"] for i in range(len(plain))
    ]
    natural = stage2_dataset(train_data, instructions="natural", seed=3)
    texts = [natural[i]["instruction"] for i in range(len(natural))]
    assert texts == [natural[i]["instruction"] for i in range(len(natural))]  # fixed per item
    assert texts != [templates[i]["instruction"] for i in range(len(templates))]
    assert all(contains_open_name(t) is None for t in texts)
    assert all(as_instruction(t) == t for t in texts)  # the predictor's form of a query
    assert len(set(texts)) > 0.9 * len(texts)
    assert [natural[i]["target"].sum() for i in range(3)] == [
        templates[i]["target"].sum() for i in range(3)
    ]
    with pytest.raises(ValueError, match="instructions"):
        stage2_dataset(train_data, instructions="poetry")


def test_train_config_options(tmp_path) -> None:
    cfg = TrainConfig()
    assert cfg.instructions == "templates" and cfg.hold_out_ood is False
    cfg = load_config(
        None, ["instructions=natural", "hold_out_ood=true", "stage2.unnamed_fraction=0"]
    )
    assert cfg.instructions == "natural" and cfg.hold_out_ood is True
    with pytest.raises(ValueError, match="instructions"):
        load_config(None, ["instructions=poetry"])
    with pytest.raises(ValueError, match="unnamed_fraction"):
        load_config(None, ["instructions=natural", "stage2.unnamed_fraction=0.5"])
