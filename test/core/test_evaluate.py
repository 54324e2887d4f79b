"""OpenAD-protocol evaluation: metrics on hand-computed cases, queries, the CLI and renders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from voxafford_core.build import build_voxafford
from voxafford_core.checkpoint import save_checkpoint
from voxafford_core.data.affordances import AFFORDANCES, OPENAD_OPEN_NAMES
from voxafford_core.data.generate import GeneratorConfig, generate
from voxafford_core.evaluate import (
    EvalCloud,
    QuerySet,
    class_labels,
    evaluate,
    format_tables,
    load_clouds,
    load_queries,
    main,
    query_texts,
    write_records,
)

TAGGED = {a: f"<{a}>" for a in AFFORDANCES}


class FakePredictor:
    """Answers a tagged query ``<affordance>`` with a fixed score array per cloud."""

    def __init__(self, answers):
        self.answers = answers  # list (per cloud) of {affordance: (N,) scores}
        self.calls = 0

    def set_scene(self, points):
        self.current = self.answers[self.calls]
        self.n = len(points)
        self.calls += 1

    def query(self, texts):
        return np.stack([self.current.get(t.strip("<>"), np.zeros(self.n)) for t in texts])


def _queries():
    return {a: [t] for a, t in TAGGED.items()}


def test_class_labels_take_the_argmax_or_none():
    scores = np.zeros((18, 4))
    scores[0] = [0.9, 0.2, 0.1, 0.5]
    scores[1] = [0.0, 0.3, 0.8, 0.6]
    assert class_labels(scores).tolist() == [0, 18, 1, 1]
    assert class_labels(scores, threshold=0.55).tolist() == [0, 18, 1, 1]
    assert class_labels(scores, threshold=0.7).tolist() == [0, 18, 1, 18]


def _mug_cloud() -> EvalCloud:
    """Four points: two grasp, one contain, one none."""
    return EvalCloud(
        "s",
        "mug",
        "",
        np.zeros((4, 3), np.float32),
        np.array([0, 0, 1, 18]),
        {"grasp": np.array([1.0, 1.0, 0.0, 0.0]), "contain": np.array([0.0, 0.0, 1.0, 0.0])},
    )


def test_class_level_without_the_absent_affordances_answers():
    cloud = _mug_cloud()
    # "cut" is no mug's affordance, but the model answers it on the first two points.
    fake = FakePredictor(
        [
            {
                "grasp": np.array([0.9, 0.7, 0.1, 0.0]),
                "contain": np.array([0.0, 0.0, 0.8, 0.0]),
                "cut": np.array([0.95, 0.95, 0.0, 0.0]),
            }
        ]
    )
    metrics, _ = evaluate(fake, [cloud], split="open", queries=_queries(), progress=False)
    # As asked: [cut, cut, contain, none] -> grasp IoU 0, contain 1; cut 0/2 (a class of its
    # own with no true point); without cut's answers: [grasp, grasp, contain, none], all right.
    assert metrics["class"]["mIoU"] == pytest.approx(100 * 1.0 / 18, abs=1e-3)
    assert metrics["class_present_only"]["mIoU"] == pytest.approx(100 * 2.0 / 18, abs=1e-3)
    assert metrics["class_present_only"]["Acc"] == pytest.approx(100.0)
    assert "| absent affordances scored 0 | 11.11 |" in format_tables(metrics)


def test_metrics_of_a_hand_computed_case():
    cloud = _mug_cloud()
    fake = FakePredictor(
        [{"grasp": np.array([0.9, 0.2, 0.1, 0.0]), "contain": np.array([0.0, 0.0, 0.8, 0.6])}]
    )
    metrics, records = evaluate(fake, [cloud], split="open", queries=_queries(), progress=False)
    # Class level: predicted [grasp, none, contain, contain], truth [grasp, grasp, contain, none].
    # grasp IoU 1/2, acc 1/2; contain IoU 1/2, acc 1; the 16 absent classes count 0 (OpenAD).
    assert metrics["class"]["mIoU"] == pytest.approx(100 * 1.0 / 18, abs=1e-3)
    assert metrics["class"]["Acc"] == pytest.approx(100 * 2 / 3, abs=1e-3)
    assert metrics["class"]["mAcc"] == pytest.approx(100 * 1.5 / 18, abs=1e-3)
    # Instance: grasp tp1 fn1 (IoU .5, acc .75, prec 1, rec .5); contain tp1 fp1 (.5 .75 .5 1).
    assert metrics["instance"] == pytest.approx(
        {"mIoU": 50.0, "mAcc": 75.0, "mPrec": 75.0, "mRec": 75.0, "mAP50": 100.0}
    )
    assert sorted(r["affordance"] for r in records) == ["contain", "grasp"]
    assert [round(r["iou"], 3) for r in records] == [0.5, 0.5]
    table = format_tables(metrics, "t")
    assert "| model | 50.00 | 75.00 | 75.00 | 75.00 | 100.00 |" in table
    # All positive on the same instances: grasp IoU 2/4 (acc .5, prec .5, rec 1), contain 1/4.
    base = metrics["all_positive"]
    assert base["instance"] == pytest.approx(
        {"mIoU": 37.5, "mAcc": 37.5, "mPrec": 37.5, "mRec": 100.0, "mAP50": 50.0}
    )
    # Class level: grasp's IoU is its 2 of 4 points, contain's 1 of 4; no point is one class.
    assert base["class"] == pytest.approx(
        {"mIoU": 100 * 0.75 / 18, "Acc": 0.0, "mAcc": 100 * 2 / 18}, abs=1e-3
    )
    assert metrics["margin"]["instance"]["mIoU"] == pytest.approx(12.5)
    assert metrics["margin"]["class"]["Acc"] == pytest.approx(100 * 2 / 3, abs=1e-3)
    assert "| all-positive | 37.50 | 37.50 | 37.50 | 100.00 | 50.00 |" in table
    assert "| margin | +12.50 | +37.50 | +37.50 | -25.00 | +50.00 |" in table
    assert [r["all_positive_iou"] for r in records] == [0.5, 0.25]
    # Tables of a metrics file without the baseline still print.
    assert "| model | 50.00 |" in format_tables({k: metrics[k] for k in ("class", "instance")})


def test_a_relative_threshold_is_scored_beside_the_fixed_one(tmp_path):
    # grasp's best point scores 0.3: nothing passes 0.4, but min(0.4, 0.5 x 0.3) keeps its two
    # handle points; contain's best is 0.8, so its threshold stays 0.4.
    fake = FakePredictor(
        [{"grasp": np.array([0.3, 0.2, 0.1, 0.0]), "contain": np.array([0.0, 0.0, 0.8, 0.6])}]
    )
    metrics, records = evaluate(
        fake,
        [_mug_cloud()],
        split="open",
        queries=_queries(),
        progress=False,
        relative_threshold=0.5,
    )
    assert metrics["instance"]["mIoU"] == pytest.approx(25.0)  # grasp 0, contain 1/2
    assert metrics["instance_relative"]["mIoU"] == pytest.approx(75.0)  # grasp 1, contain 1/2
    assert metrics["instance_relative"]["relative"] == 0.5
    assert [(r["iou"], r["iou_relative"]) for r in records] == [(0.0, 1.0), (0.5, 0.5)]
    assert "| threshold min(0.4, 0.5 x best) | 75.00 |" in format_tables(metrics)
    write_records(tmp_path / "r.jsonl", records)  # compare can pair either IoU
    kept = [json.loads(line) for line in (tmp_path / "r.jsonl").read_text().splitlines()]
    assert [(r["iou"], r["iou_relative"]) for r in kept] == [(0.0, 1.0), (0.5, 0.5)]
    plain, records = evaluate(
        fake.__class__(fake.answers),
        [_mug_cloud()],
        split="open",
        queries=_queries(),
        progress=False,
    )
    assert "instance_relative" not in plain and "iou_relative" not in records[0]
    with pytest.raises(ValueError, match="relative must be in"):
        evaluate(fake, [_mug_cloud()], split="open", queries=_queries(), relative_threshold=2.0)


def test_several_phrases_are_averaged():
    cloud = EvalCloud(
        "s",
        "mug",
        "",
        np.zeros((2, 3), np.float32),
        np.array([0, 18]),
        {"grasp": np.array([1.0, 0.0])},
    )
    fake = FakePredictor([{"a": np.array([1.0, 0.0]), "b": np.array([0.0, 0.0])}])
    queries = {"grasp": ["<a>", "<b>"]}
    metrics, records = evaluate(fake, [cloud], split="closed", queries=queries, progress=False)
    # Mean score 0.5 > 0.4 on the first point: an exact mask.
    assert records[0]["scores"].tolist() == [0.5, 0.0]
    assert metrics["instance"]["mIoU"] == pytest.approx(100.0)


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    out = tmp_path_factory.mktemp("heldout")
    generate(
        GeneratorConfig(
            out=str(out),
            seed=1000,
            shapes_per_class=1,
            val_fraction=1.0,
            views_per_shape=1,
            dense_points=4096,
            categories=("mug", "knife", "door"),
            progress=False,
        )
    )
    return out


def test_an_oracle_scores_100_on_generated_data(heldout):
    for view in ("full", "partial"):
        clouds = load_clouds(heldout, view)
        assert len(clouds) == 3 and all(c.points.shape == (2048, 3) for c in clouds)
        answers = [{a: np.where(s >= 0.5, s, 0.0) for a, s in c.masks.items()} for c in clouds]
        metrics, records = evaluate(
            FakePredictor(answers), clouds, split="open", queries=_queries(), progress=False
        )
        assert metrics["instance"] == pytest.approx({k: 100.0 for k in metrics["instance"]})
        present = {int(x) for c in clouds for x in np.unique(c.labels)} - {18}
        assert metrics["class"]["Acc"] == pytest.approx(100.0)
        assert metrics["class"]["mIoU"] == pytest.approx(100.0 * len(present) / 18, abs=1e-3)
        assert len(records) == sum(len(c.masks) for c in clouds)


def test_a_subset_keeps_every_category_in_range(heldout):
    clouds = load_clouds(heldout, "full", max_clouds=2)
    assert [c.category for c in clouds] == ["mug", "door"]


class TextLog:
    """Scores nothing; remembers the texts each scene was asked."""

    def __init__(self):
        self.asked = []

    def set_scene(self, points):
        self.n = len(points)
        self.asked.append([])

    def query(self, texts):
        self.asked[-1] += texts
        return np.zeros((len(texts), self.n))


def test_a_subset_asks_each_cloud_what_the_whole_set_asks(heldout):
    whole, part = TextLog(), TextLog()
    clouds = load_clouds(heldout, "full")
    subset = load_clouds(heldout, "full", max_clouds=2)
    assert [c.position for c in clouds] == [0, 1, 2] and [c.position for c in subset] == [0, 2]
    evaluate(whole, clouds, split="open", progress=False)
    evaluate(part, subset, split="open", progress=False)
    assert part.asked == [whole.asked[0], whole.asked[2]]
    # Seeded by the place in the subset (1, not 2), the door would have been asked otherwise.
    by_list_place = [t for group in query_texts("door", "open", {}, 0, 1) for t in group]
    assert part.asked[1] != by_list_place


def test_open_set_queries_use_the_open_names_only():
    open_texts = query_texts("mug", "open", {}, seed=0, index=3)
    closed_texts = query_texts("mug", "closed", {}, seed=0, index=3)
    assert len(open_texts) == len(closed_texts) == 18
    for a, (o, c) in enumerate(zip(open_texts, closed_texts)):
        assert OPENAD_OPEN_NAMES[a] in o[0].lower()
        assert (
            "handle" not in o[0] and "handle" not in c[0]
        )  # no part names: they give the answer away
    assert query_texts("mug", "open", {}, seed=0, index=3) == open_texts
    assert query_texts("mug", "open", {"grasp": ["hold the {object}"]}, 0, 0)[0] == ["hold the mug"]
    with pytest.raises(ValueError, match="split"):
        query_texts("mug", "novel", {}, 0, 0)
    # Unnamed: the same templates, asking about "the object".
    unnamed = query_texts("mug", "open", {}, seed=0, index=3, name_object=False)
    for named, other in zip(open_texts, unnamed):
        assert "mug" in named[0].lower() and "mug" not in other[0].lower()
        assert other[0] == named[0].replace("mug", "object")


def test_queries_file(tmp_path):
    path = tmp_path / "q.json"
    path.write_text(json.dumps({"grab": "hold it", "pourable": ["tip it", "empty the {object}"]}))
    assert load_queries(path) == {
        "grasp": ["hold it"],
        "pourable": ["tip it", "empty the {object}"],
    }
    path.write_text(json.dumps({"fly": "up"}))
    with pytest.raises(ValueError, match="unknown affordance 'fly'"):
        load_queries(path)
    path.write_text(json.dumps({"grasp": []}))
    with pytest.raises(ValueError, match="non-empty"):
        load_queries(path)
    assert load_queries(None) == {}


def test_cli_writes_json_and_renders(heldout, tmp_path, capsys):
    ckpt = save_checkpoint(build_voxafford("tiny"), tmp_path / "ckpt")
    out = tmp_path / "res" / "metrics.json"
    metrics = main(
        [
            "--checkpoint",
            str(ckpt),
            "--data",
            str(heldout),
            "--split",
            "open",
            "--view",
            "full",
            "--out",
            str(out),
            "--num-renders",
            "2",
            "--samplings",
            "2",
            "--records",
            str(tmp_path / "res" / "records.jsonl"),
        ]
    )
    saved = json.loads(out.read_text())
    keys = {"class", "instance", "all_positive", "margin", "class_present_only"}
    assert saved.keys() == keys and saved == metrics
    # --records keeps every instance's IoU, and their mean is the table's mIoU^i.
    lines = [json.loads(x) for x in (tmp_path / "res" / "records.jsonl").read_text().splitlines()]
    assert len(lines) == sum(len(c.masks) for c in load_clouds(heldout, "full"))
    keys = {"split", "shape_id", "category", "view", "view_id", "affordance", "iou"}
    assert all(set(r) == keys for r in lines)
    assert {r["split"] for r in lines} == {"open"} and {r["view"] for r in lines} == {"full"}
    mean = 100.0 * np.mean([r["iou"] for r in lines])
    assert mean == pytest.approx(saved["instance"]["mIoU"])
    assert set(saved["class"]) == {"mIoU", "Acc", "mAcc"}
    assert set(saved["instance"]) == {"mIoU", "mAcc", "mPrec", "mRec", "mAP50"}
    assert all(0.0 <= v <= 100.0 for level in ("class", "instance") for v in saved[level].values())
    for level in ("class", "instance"):
        for k, v in saved["margin"][level].items():
            assert v == pytest.approx(saved[level][k] - saved["all_positive"][level][k])
    png = tmp_path / "res" / "renders_open_full.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "mIoU^i" in printed and json.loads(printed.strip().splitlines()[-1]) == saved


def test_cli_rejects_zero_samplings(heldout):
    with pytest.raises(SystemExit, match="samplings"):
        main(["--data", str(heldout), "--split", "open", "--view", "full", "--samplings", "0"])


def test_missing_data_says_how_to_make_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="generate"):
        load_clouds(tmp_path, "full")
    with pytest.raises(ValueError, match="view"):
        load_clouds(tmp_path, "side")


def _query_file(tmp_path, entries) -> str:
    path = tmp_path / "set.json"
    path.write_text(json.dumps({"queries": entries}))
    return str(path)


def test_a_query_set_asks_each_instance_one_of_its_phrasings(heldout, tmp_path) -> None:
    entries = [
        {"text": f"mug grasp {k}", "category": "mug", "affordance": "grasp", "family": "imperative"}
        for k in range(5)
    ] + [
        {"text": "hold the knife", "category": "knife", "affordance": "grab", "family": "question"},
        {"text": "where is the edge", "category": "knife", "affordance": "cut",
         "family": "question", "names_object": False, "names_part": True},
        {"text": "where do i sit", "category": "door", "affordance": "pushable",
         "family": "indirect", "names_object": False},
    ]  # fmt: skip
    qs = load_queries(_query_file(tmp_path, entries))
    assert isinstance(qs, QuerySet) and qs.queries[5].affordance == "grasp"  # open name mapped
    whole, part = TextLog(), TextLog()
    clouds = load_clouds(heldout, "full")
    metrics, records = evaluate(whole, clouds, split="closed", queries=qs, progress=False)
    evaluate(part, load_clouds(heldout, "full", max_clouds=2), split="closed", queries=qs,
             progress=False)  # fmt: skip
    assert part.asked == [whole.asked[0], whole.asked[2]]  # seeded by the place in the data set
    mug, knife, door = whole.asked
    assert len(mug) == 18 and mug[AFFORDANCES.index("grasp")].startswith("mug grasp ")
    assert knife[AFFORDANCES.index("grasp")] == "hold the knife"
    assert knife[AFFORDANCES.index("cut")] == "where is the edge"
    # Pairs the set lacks: a phrasing of that affordance that names nothing, else a template.
    assert door[AFFORDANCES.index("pushable")] == "where do i sit"
    assert mug[AFFORDANCES.index("pushable")] == "where do i sit"  # class level only
    assert "knife" in knife[AFFORDANCES.index("stab")].lower()  # a template names the object
    # Other clouds' seeds pick other mug phrasings.
    other = TextLog()
    seeds = set()
    for seed in range(8):
        evaluate(other, clouds[:1], split="closed", queries=qs, seed=seed, progress=False)
        seeds.add(other.asked[-1][AFFORDANCES.index("grasp")])
    assert len(seeds) > 1
    grasp = [r for r in records if (r["category"], r["affordance"]) == ("mug", "grasp")]
    assert grasp[0]["family"] == "imperative" and grasp[0]["query"].startswith("mug grasp")
    fams = metrics["by_family"]
    assert set(fams) >= {"imperative", "question"} and fams["question"]["instances"] == 2
    assert "unnamed" in fams and "| family | instances |" in format_tables(metrics)
    # Unnamed: only phrasings that leave the object unnamed.
    un = TextLog()
    evaluate(un, clouds, split="closed", queries=qs, name_object=False, progress=False)
    assert un.asked[1][AFFORDANCES.index("cut")] == "where is the edge"
    assert un.asked[1][AFFORDANCES.index("grasp")] != "hold the knife"


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"text": "x", "category": "robot", "affordance": "grasp"}, "unknown category"),
        ({"text": "x", "category": "knife", "affordance": "sittable"}, "does not carry"),
        ({"text": " ", "category": "knife", "affordance": "cut"}, "non-empty"),
        ({"category": "knife", "affordance": "cut"}, "text, category and affordance"),
    ],
)
def test_a_bad_query_set_says_what_is_wrong(tmp_path, entry, message) -> None:
    with pytest.raises(ValueError, match=message):
        load_queries(_query_file(tmp_path, [entry]))
    with pytest.raises(FileNotFoundError, match="natural"):
        load_queries(tmp_path / "missing.json")


def test_the_ood_split_asks_exactly_the_held_out_pairs(heldout) -> None:
    from voxafford_core.data.affordances import OOD_PAIRS

    clouds = load_clouds(heldout, "full", categories=("mug", "knife"))
    assert [c.category for c in clouds] == ["mug", "knife"]
    assert [c.position for c in clouds] == [0, 1]
    assert [c.position for c in load_clouds(heldout, "full", categories=("knife", "door"))] == [
        1,
        2,
    ]
    answers = [{a: np.where(s >= 0.5, s, 0.0) for a, s in c.masks.items()} for c in clouds]
    metrics, records = evaluate(
        FakePredictor(answers), clouds, split="ood", queries=_queries(), progress=False
    )
    assert {(r["category"], r["affordance"]) for r in records} == {
        p for p in OOD_PAIRS if p[0] in ("mug", "knife")
    }
    assert {r["split"] for r in records} == {"ood"}
    assert metrics["instance"]["mIoU"] == pytest.approx(100.0)
    assert metrics["all_positive"]["instance"]["mIoU"] < 60.0
    # The ood split asks with the closed-set vocabulary.
    assert query_texts("mug", "ood", {}, 0, 0) == query_texts("mug", "closed", {}, 0, 0)
    asked = TextLog()
    evaluate(asked, clouds, split="ood", pairs=[("mug", "grasp")], progress=False)
    assert asked.asked[0] == [g[0] for g in query_texts("mug", "closed", {}, 0, 0)]


def test_cli_ood_split_with_the_natural_set(heldout, tmp_path, capsys) -> None:
    ckpt = save_checkpoint(build_voxafford("tiny"), tmp_path / "ckpt")
    out = tmp_path / "ood.json"
    records = tmp_path / "ood.jsonl"
    metrics = main(
        ["--checkpoint", str(ckpt), "--data", str(heldout), "--split", "ood", "--view",
         "partial", "--queries", "natural", "--out", str(out), "--records", str(records),
         "--num-renders", "1"]
    )  # fmt: skip
    saved = json.loads(out.read_text())
    assert saved == metrics and set(saved) == {
        "class", "instance", "all_positive", "margin", "class_present_only", "by_family"
    }  # fmt: skip
    lines = [json.loads(x) for x in records.read_text().splitlines()]
    assert {(r["category"], r["affordance"]) for r in lines} == {
        ("mug", "wrap_grasp"),
        ("knife", "stab"),
    }
    printed = capsys.readouterr().out
    assert "ood-set, partial view: 2 clouds" in printed and "natural_queries" in printed
    assert "| all-positive |" in printed and "| margin |" in printed
