"""Evaluate a VoxAfford checkpoint with the OpenAD protocol and the paper's metrics.

    python -m voxafford_core.evaluate [--checkpoint DIR] --data DIR --split open|closed|ood
        --view full|partial [--queries FILE|natural] [--out FILE] [--records FILE]
        [--renders DIR]

``--data`` is a data root with ``openad/`` (and, when present, ``affordancenet/``) files of held-out
shapes, e.g. ``python -m voxafford_core.data.generate --seed 1000 --val-fraction 1``; the OpenAD
evaluation split ``val`` is read. ``--split open`` asks with OpenAD's open-vocabulary names
(``grab``, ``accommodate``, ...), never seen in training; ``closed`` with the canonical names;
``ood`` with the canonical names too, but only about the out-of-distribution pairs
(:data:`~voxafford_core.data.affordances.OOD_PAIRS`, which ``TrainConfig.hold_out_ood`` keeps
out of training): its instances are exactly those pairs, its class level the clouds of their
categories.

Every cloud is set as the predictor's scene once and asked about all 18 affordances:

- class level (OpenAD): a point's label is the affordance with the highest score, or ``none``
  where no score exceeds the mask threshold (0.4); mIoU^c, Acc^c, mAcc^c over the data set with
  ``none`` excluded (:class:`voxafford_core.metrics.ClassMetrics`);
- instance level (3D-ADLLM): one instance per (cloud, affordance present), the ground truth being
  that affordance's own soft score >= 0.5 (AffordanceNet-format files; the OpenAD label where
  they are absent), the prediction ``score > 0.4``; mIoU^i, mAcc^i, mPrec^i, mRec^i, mAP50^i.

``--queries FILE``, in one of two forms:

- a query set, ``{"queries": [{"text", "category", "affordance", "family", ...}, ...]}`` (or the
  bare list), as the natural-language held-out set ``voxafford_core/data/heldout/
  natural_queries.json`` (``--queries natural``): each (cloud, affordance) instance is asked
  with one of the set's phrasings for its category and affordance, chosen by a generator seeded
  with ``(--seed, the cloud's place in the data set, the affordance)`` as the templates are; an
  affordance the category does not carry (asked for the class level only) takes a phrasing of
  that affordance that names neither an object nor a part. The metrics also come per family;
- a mapping from an affordance name (canonical or open-set) to the phrase, or list of phrases,
  to ask instead of the templated instruction; ``{object}`` in a phrase becomes the object's
  name. With several phrases the scores are averaged.

Beside the model, every table and the JSON give the all-positive baseline on the same
instances and clouds: every point of the object positive for each queried affordance
(:func:`voxafford_core.metrics.all_positive_masks`), and the model's margin over it.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from voxafford_core.data.affordances import (
    AFFORDANCES,
    CATEGORY_AFFORDANCES,
    OOD_PAIRS,
    OPENAD_CLASSES,
    OPENAD_OPEN_NAMES,
)
from voxafford_core.data.instructions import make_instruction, object_phrase, unname_object
from voxafford_core.data.readers import read_affordancenet, read_openad
from voxafford_core.metrics import (
    NONE_CLASS,
    ClassMetrics,
    InstanceMetrics,
    all_positive_masks,
    check_relative,
    relative_mask,
)

PRED_THRESHOLD = 0.4
"""3D-ADLLM's mask threshold on the sigmoid score."""

SPLIT_FILE = "val"
"""OpenAD ships train and val; val is its evaluation split."""

SPLITS = ("open", "closed", "ood")
"""Evaluation splits: the vocabulary asked with, and for ``ood`` the pairs asked about."""

#: Instructions whose tokens an evaluation keeps (a few KB each): every phrasing of a cell.
EVAL_TOKEN_CACHE = 8192
NATURAL_QUERIES = Path(__file__).parent / "data" / "heldout" / "natural_queries.json"
"""The natural-language held-out query set (``--queries natural``)."""


@dataclass
class EvalCloud:
    """One evaluation cloud: ``points (N, 3)``, OpenAD ``labels (N,)`` over 19 classes and the
    per-affordance soft ground truth ``masks`` {affordance: (N,)} of the affordances present.

    ``position`` is its place among all clouds of its view in the data set; it seeds the
    templates of its queries, so that a ``max_clouds`` subset asks each cloud exactly what the
    whole set asks it (-1: its place in the list being evaluated)."""

    shape_id: str
    category: str
    view: str
    points: np.ndarray
    labels: np.ndarray
    masks: dict[str, np.ndarray] = field(default_factory=dict)
    position: int = -1


def _openad_dir(root: Path) -> Path:
    for cand in (root / "openad", root):
        if (cand / f"full_shape_{SPLIT_FILE}_data.pkl").is_file():
            return cand
    raise FileNotFoundError(
        f"no OpenAD files (full_shape_{SPLIT_FILE}_data.pkl) under {root} or {root / 'openad'}; "
        "generate held-out data with `python -m voxafford_core.data.generate --out DIR "
        "--seed 1000 --val-fraction 1`"
    )


def load_clouds(
    data_dir: str | Path,
    view: str,
    *,
    max_clouds: int = 0,
    categories: Collection[str] | None = None,
) -> list[EvalCloud]:
    """The evaluation clouds of ``view`` ('full' or 'partial') under ``data_dir``; with
    ``categories``, only theirs; with ``max_clouds``, an evenly spaced subset of that many
    (after the category filter). A cloud's ``position`` is its place among all clouds of the
    view, whatever the filter and the subset."""
    if view not in ("full", "partial"):
        raise ValueError(f"view must be 'full' or 'partial', got {view!r}")
    root = Path(data_dir)
    shapes = read_openad(_openad_dir(root), SPLIT_FILE, partial=view == "partial")
    soft: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    aff_dir = root / "affordancenet"
    name = "partial" if view == "partial" else "full_shape"
    if (aff_dir / f"{name}_{SPLIT_FILE}_data.pkl").is_file():
        for s in read_affordancenet(aff_dir, SPLIT_FILE, view if view == "partial" else "full"):
            soft.setdefault((s.shape_id, s.view), {})[s.affordance] = s.scores
    out = []
    for sh in shapes:
        masks = soft.get((sh.shape_id, sh.view))
        if masks is None:
            masks = {
                sh.classes[int(c)]: (sh.labels == c).astype(np.float32)
                for c in np.unique(sh.labels)
                if sh.classes[int(c)] != "none"
            }
        out.append(
            EvalCloud(
                sh.shape_id, sh.category, sh.view, sh.points, sh.labels, masks, position=len(out)
            )
        )
    if not out:
        raise ValueError(f"no {view} clouds found under {root}")
    if categories is not None:
        out = [c for c in out if c.category in set(categories)]
        if not out:
            raise ValueError(f"no {view} clouds of {sorted(categories)} under {root}")
    if max_clouds and max_clouds < len(out):
        # Evenly spaced, so a subset still covers every category (files are sorted by category).
        keep = np.linspace(0, len(out) - 1, max_clouds).round().astype(int)
        out = [out[i] for i in keep]
    return out


@dataclass(frozen=True)
class Query:
    """One phrasing of a query set: ``text`` asks for ``affordance`` (canonical) on a
    ``category`` object; ``family`` is its kind (imperative, question, indirect, ...);
    ``names_object`` / ``names_part``: whether it names the object / the part."""

    text: str
    category: str
    affordance: str
    family: str = ""
    names_object: bool = True
    names_part: bool = False


@dataclass(frozen=True)
class QuerySet:
    """Phrasings per (category, affordance); see ``--queries`` in the module docstring."""

    queries: tuple[Query, ...]
    name: str = ""

    def __post_init__(self) -> None:
        pairs: dict[tuple[str, str], list[Query]] = {}
        generic: dict[str, list[Query]] = {}
        for q in self.queries:
            pairs.setdefault((q.category, q.affordance), []).append(q)
            if not q.names_object and not q.names_part:
                generic.setdefault(q.affordance, []).append(q)
        object.__setattr__(self, "_pairs", pairs)
        object.__setattr__(self, "_generic", generic)

    def choices(self, category: str, affordance: str, *, name_object: bool = True) -> list[Query]:
        """The phrasings that may ask for ``affordance`` on a ``category`` cloud: the pair's
        own, else those of the affordance that name neither object nor part; without
        ``name_object``, only phrasings that leave the object unnamed."""
        own = self._pairs.get((category, affordance), [])  # type: ignore[attr-defined]
        if not name_object:
            own = [q for q in own if not q.names_object]
        return own or self._generic.get(affordance, [])  # type: ignore[attr-defined]


def _parse_query_set(data: list, path: Path) -> QuerySet:
    open_to_closed = dict(zip(OPENAD_OPEN_NAMES, OPENAD_CLASSES))
    out = []
    for n, entry in enumerate(data):
        where = f"{path}: query {n}"
        if not isinstance(entry, dict) or not {"text", "category", "affordance"} <= set(entry):
            raise ValueError(f"{where} must be an object with text, category and affordance")
        text, category = entry["text"], entry["category"]
        affordance = open_to_closed.get(entry["affordance"], entry["affordance"])
        if not isinstance(text, str) or not text.strip():
            raise ValueError(f"{where}: text must be a non-empty string, got {text!r}")
        if category not in CATEGORY_AFFORDANCES:
            raise ValueError(
                f"{where}: unknown category {category!r}; use one of {list(CATEGORY_AFFORDANCES)}"
            )
        if affordance not in CATEGORY_AFFORDANCES[category]:
            raise ValueError(
                f"{where}: a {category} does not carry {entry['affordance']!r}; its "
                f"affordances are {list(CATEGORY_AFFORDANCES[category])}"
            )
        out.append(
            Query(
                text,
                category,
                affordance,
                str(entry.get("family", "")),
                bool(entry.get("names_object", True)),
                bool(entry.get("names_part", False)),
            )
        )
    if not out:
        raise ValueError(f"{path} holds no queries")
    return QuerySet(tuple(out), name=path.stem)


def load_queries(path: str | Path | None) -> dict[str, list[str]] | QuerySet:
    """``--queries`` JSON: a :class:`QuerySet` (``{"queries": [...]}`` or a list), or the
    phrase mapping as {canonical affordance: [phrases]} (open-set keys are translated).
    ``"natural"`` is the natural-language held-out set (:data:`NATURAL_QUERIES`)."""
    if path is None:
        return {}
    path = NATURAL_QUERIES if str(path) == "natural" else Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"query file {path} does not exist (or use --queries natural)")
    data = json.loads(path.read_text())
    if isinstance(data, dict) and isinstance(data.get("queries"), list):
        return _parse_query_set(data["queries"], path)
    if isinstance(data, list):
        return _parse_query_set(data, path)
    if not isinstance(data, dict):
        raise ValueError(f"{path} must map affordance names to a phrase or a list of phrases")
    open_to_closed = dict(zip(OPENAD_OPEN_NAMES, OPENAD_CLASSES))
    out: dict[str, list[str]] = {}
    for key, value in data.items():
        name = open_to_closed.get(key, key)
        if name not in AFFORDANCES:
            raise ValueError(
                f"{path}: unknown affordance {key!r}; use one of {list(AFFORDANCES)} "
                f"or {list(OPENAD_OPEN_NAMES[:-1])}"
            )
        phrases = [value] if isinstance(value, str) else list(value)
        if not phrases or not all(isinstance(p, str) and p.strip() for p in phrases):
            raise ValueError(f"{path}: {key!r} must map to a non-empty phrase or list of phrases")
        out[name] = phrases
    return out


def _vocabulary(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return "open" if split == "open" else "closed"


def _ask(
    category: str,
    split: str,
    queries: dict[str, list[str]] | QuerySet,
    seed: int,
    index: int,
    name_object: bool,
) -> tuple[list[list[str]], list[Query | None]]:
    """The texts of each of the 18 affordances, and the query-set entry each was taken from."""
    vocabulary = _vocabulary(split)
    texts: list[list[str]] = []
    picked: list[Query | None] = []
    for a, aff in enumerate(AFFORDANCES):
        rng = np.random.default_rng([seed, index, a])
        if isinstance(queries, QuerySet):
            options = queries.choices(category, aff, name_object=name_object)
            if options:
                q = options[int(rng.integers(len(options)))]
                texts.append([q.text])
                picked.append(q)
                continue
        elif aff in queries:
            group = [p.replace("{object}", object_phrase(category)) for p in queries[aff]]
            if not name_object:
                group = [unname_object(t, category) for t in group]
            texts.append(group)
            picked.append(None)
            continue
        text = make_instruction(category, aff, rng, vocabulary=vocabulary, allow_part=False)
        texts.append([text if name_object else unname_object(text, category)])
        picked.append(None)
    return texts, picked


def query_texts(
    category: str,
    split: str,
    queries: dict[str, list[str]] | QuerySet,
    seed: int,
    index: int,
    *,
    name_object: bool = True,
) -> list[list[str]]:
    """For each of the 18 affordances, the texts to ask about a ``category`` cloud; without
    ``name_object`` they ask about "the object" (:func:`unname_object`), or, from a
    :class:`QuerySet`, take only phrasings that leave the object unnamed."""
    return _ask(category, split, queries, seed, index, name_object)[0]


def class_labels(scores: np.ndarray, threshold: float = PRED_THRESHOLD) -> np.ndarray:
    """Per-point OpenAD labels ``(N,)`` from affordance scores ``(18, N)``: the argmax, or
    ``none`` (18) where no score exceeds ``threshold``."""
    label = np.argmax(scores, axis=0)
    label[scores.max(axis=0) <= threshold] = NONE_CLASS
    return label.astype(np.int64)


def evaluate(
    predictor,
    clouds: Sequence[EvalCloud],
    *,
    split: str,
    queries: dict[str, list[str]] | QuerySet | None = None,
    seed: int = 0,
    name_object: bool = True,
    progress: bool = True,
    pairs: Collection[tuple[str, str]] | None = None,
    relative_threshold: float = 0.0,
) -> tuple[dict, list[dict]]:
    """Metrics and per-instance records.

    Metrics (percent): ``{"class": {...}, "instance": {...}, "all_positive": {"class",
    "instance"}, "margin": {"class", "instance"}, "class_present_only": {...}}``, the margin
    being the model minus the all-positive baseline on the same clouds and instances, and
    ``class_present_only`` the class level with the scores of the affordances a cloud does not
    carry set to 0 (a diagnostic: what the answers to absent affordances cost). With a
    predictor that has a presence head (``has_presence``; ``query(..., return_presence=True)``),
    the class level labels each point with the affordance of the highest mask score times the
    presence probability, and ``"class_masks_only"`` holds the class level of the mask scores
    alone; the instance level always scores the masks. With a :class:`QuerySet` also
    ``"by_family"``: ``{family: {"instances", "mIoU", "all_positive_mIoU"}}`` (instance level;
    ``"unnamed"`` gathers the phrasings that do not name the object). With
    ``relative_threshold`` > 0 also ``"instance_relative"``: the instance level of the same
    scores with each mask's threshold ``min(0.4, relative_threshold * its best score)``
    (:func:`voxafford_core.metrics.relative_mask`), and each record's ``"iou_relative"``.

    ``predictor`` has ``set_scene(points)`` and ``query(list[str]) -> (Q, N)`` scores.
    ``pairs``: only these (category, affordance) instances (``split="ood"``: :data:`OOD_PAIRS`).
    A record: ``{"index", "split", "shape_id", "category", "view" ('full' or 'partial'),
    "view_id", "affordance", "iou", "all_positive_iou", "query", "family", "scores" (N,)}``,
    for rendering and for comparing two models instance by instance (:func:`write_records`).
    """
    from tqdm import tqdm

    _vocabulary(split)
    if pairs is None and split == "ood":
        pairs = OOD_PAIRS
    wanted = None if pairs is None else {tuple(p) for p in pairs}
    queries = queries or {}
    cls, inst = (
        ClassMetrics(num_classes=len(OPENAD_CLASSES)),
        InstanceMetrics(pred_threshold=PRED_THRESHOLD),
    )
    base_cls, base_inst = ClassMetrics(num_classes=len(OPENAD_CLASSES)), InstanceMetrics()
    relative_inst = InstanceMetrics()
    check_relative(relative_threshold)
    present_cls = ClassMetrics(num_classes=len(OPENAD_CLASSES))
    masks_cls = ClassMetrics(num_classes=len(OPENAD_CLASSES))
    has_presence = getattr(predictor, "has_presence", False)
    records = []
    for i, cloud in enumerate(tqdm(clouds, desc=f"eval {split}", disable=not progress)):
        index = cloud.position if cloud.position >= 0 else i
        texts, picked = _ask(cloud.category, split, queries, seed, index, name_object)
        flat = [t for group in texts for t in group]
        predictor.set_scene(cloud.points)
        if has_presence:
            raw, raw_presence = predictor.query(flat, return_presence=True)
        else:
            raw = predictor.query(flat)
        raw = np.asarray(raw, dtype=np.float64)
        scores, presence, k = np.empty((len(AFFORDANCES), raw.shape[1])), None, 0
        if has_presence:
            presence = np.empty(len(AFFORDANCES))
        for a, group in enumerate(texts):
            scores[a] = raw[k : k + len(group)].mean(axis=0)
            if has_presence:
                presence[a] = float(np.mean(raw_presence[k : k + len(group)]))
            k += len(group)
        if not has_presence:
            cls.update(class_labels(scores), cloud.labels)
        else:
            # Each point takes the affordance of the highest mask score times the probability
            # that the object affords it at all; the masks alone are scored beside.
            cls.update(class_labels(scores * presence[:, None]), cloud.labels)
            masks_cls.update(class_labels(scores), cloud.labels)
        present = np.isin(np.arange(len(AFFORDANCES)), [AFFORDANCES.index(a) for a in cloud.masks])
        present_cls.update(class_labels(np.where(present[:, None], scores, 0.0)), cloud.labels)
        everything = all_positive_masks(raw.shape[1])
        base_cls.update_masks(everything, cloud.labels)
        for aff, gt in cloud.masks.items():
            if wanted is not None and (cloud.category, aff) not in wanted:
                continue
            a = AFFORDANCES.index(aff)
            pred = scores[a]
            (iou,) = inst.update(pred, gt)
            (base_iou,) = base_inst.update(everything[a], gt)
            q = picked[a]
            extra = {}
            if relative_threshold > 0:
                mask = relative_mask(pred, PRED_THRESHOLD, relative_threshold)
                (extra["iou_relative"],) = relative_inst.update(mask, gt)
            records.append(
                {
                    "index": i,
                    "split": split,
                    "shape_id": cloud.shape_id,
                    "category": cloud.category,
                    "view": "partial" if cloud.view else "full",
                    "view_id": cloud.view,  # which partial view ('' for a full shape)
                    "affordance": aff,
                    "iou": iou,
                    "all_positive_iou": base_iou,
                    "query": " | ".join(texts[a]),
                    "family": q.family if q is not None else "",
                    "names_object": q.names_object if q is not None else name_object,
                    "scores": pred.astype(np.float32),
                    **extra,
                }
            )
    model = {"class": cls.compute(), "instance": inst.compute()}
    base = {"class": base_cls.compute(), "instance": base_inst.compute()}
    metrics: dict = {
        **model,
        "all_positive": base,
        "margin": {
            level: {k: model[level][k] - base[level][k] for k in model[level]} for level in model
        },
        "class_present_only": present_cls.compute(),
    }
    if has_presence:
        metrics["class_masks_only"] = masks_cls.compute()
    if relative_threshold > 0:
        metrics["instance_relative"] = {**relative_inst.compute(), "relative": relative_threshold}
    if isinstance(queries, QuerySet):
        metrics["by_family"] = _by_family(records)
    return metrics, records


def _by_family(records: Sequence[dict]) -> dict[str, dict[str, float]]:
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(r["family"] or "other", []).append(r)
        if not r["names_object"]:
            groups.setdefault("unnamed", []).append(r)
    return {
        name: {
            "instances": len(rs),
            "mIoU": 100.0 * float(np.mean([r["iou"] for r in rs])),
            "all_positive_mIoU": 100.0 * float(np.mean([r["all_positive_iou"] for r in rs])),
        }
        for name, rs in sorted(groups.items())
    }


RECORD_KEYS = ("split", "shape_id", "category", "view", "view_id", "affordance", "iou")
"""What ``--records`` keeps of a record: enough to pair two models' instances."""
OPTIONAL_RECORD_KEYS = ("iou_relative",)
"""What ``--records`` also keeps where a record has it (``--relative-threshold``)."""


def write_records(path: str | Path, records: Sequence[dict]) -> None:
    """The instances of :func:`evaluate` as JSON lines (``RECORD_KEYS``; no scores), the input of
    ``python -m voxafford_core.compare``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        for rec in records:
            row = {k: rec[k] for k in RECORD_KEYS}
            row.update({k: rec[k] for k in OPTIONAL_RECORD_KEYS if k in rec})
            f.write(json.dumps(row) + "\n")


def format_tables(metrics: dict, title: str = "") -> str:
    """The paper's two tables (class level, instance level) as text: the model, and where
    ``metrics`` has them the all-positive baseline and the model's margin over it."""
    rows = [("model", metrics)]
    if "all_positive" in metrics:
        rows += [("all-positive", metrics["all_positive"]), ("margin", metrics["margin"])]

    def row(name: str, level: dict, keys: tuple[str, ...]) -> str:
        sign = "+" if name == "margin" else ""
        return f"| {name} | " + " | ".join(f"{level[k]:{sign}.2f}" for k in keys) + " |"

    ckeys, ikeys = ("mIoU", "Acc", "mAcc"), ("mIoU", "mAcc", "mPrec", "mRec", "mAP50")
    lines = [title] if title else []
    lines += ["| | mIoU^c | Acc^c | mAcc^c |", "| --- | ---: | ---: | ---: |"]
    lines += [row(name, m["class"], ckeys) for name, m in rows]
    if "class_masks_only" in metrics:
        lines.append(row("masks alone, without presence", metrics["class_masks_only"], ckeys))
    if "class_present_only" in metrics:
        lines.append(row("absent affordances scored 0", metrics["class_present_only"], ckeys))
    lines += ["", "| | mIoU^i | mAcc^i | mPrec^i | mRec^i | mAP50^i |"]
    lines += ["| --- | ---: | ---: | ---: | ---: | ---: |"]
    lines += [row(name, m["instance"], ikeys) for name, m in rows]
    if "instance_relative" in metrics:
        r = metrics["instance_relative"]
        lines.append(row(f"threshold min(0.4, {r['relative']:g} x best)", r, ikeys))
    if "by_family" in metrics:
        lines += ["", "| family | instances | mIoU^i | all-positive | margin |"]
        lines += ["| --- | ---: | ---: | ---: | ---: |"]
        for fam, f in metrics["by_family"].items():
            margin = f["mIoU"] - f["all_positive_mIoU"]
            lines.append(
                f"| {fam} | {f['instances']} | {f['mIoU']:.2f} | "
                f"{f['all_positive_mIoU']:.2f} | {margin:+.2f} |"
            )
    return "\n".join(lines)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m voxafford_core.evaluate", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--checkpoint", default=None, help="checkpoint directory (default: the shipped small model)"
    )
    parser.add_argument(
        "--data", required=True, help="data root with openad/ (and affordancenet/) held-out files"
    )
    parser.add_argument(
        "--split",
        required=True,
        choices=list(SPLITS),
        help="open- or closed-set vocabulary, or ood: the out-of-distribution pairs (OOD_PAIRS) "
        "asked with the closed-set vocabulary",
    )
    parser.add_argument(
        "--view", required=True, choices=["full", "partial"], help="full shapes or partial views"
    )
    parser.add_argument(
        "--queries",
        default=None,
        help="a query set JSON ({'queries': [{text, category, affordance, family}, ...]}; "
        "'natural': the natural-language held-out set), or JSON {affordance: phrase or "
        "[phrases]}, asked instead of the templates",
    )
    parser.add_argument("--out", default=None, help="write the metrics JSON here")
    parser.add_argument(
        "--records",
        default=None,
        help="write every instance's IoU here (JSON lines), to compare two models instance by "
        "instance with python -m voxafford_core.compare",
    )
    parser.add_argument(
        "--renders", default=None, help="PNG directory (default: beside --out, or ./eval_renders)"
    )
    parser.add_argument(
        "--num-renders", type=int, default=6, help="instances drawn in the PNG grid"
    )
    parser.add_argument(
        "--max-clouds",
        type=int,
        default=0,
        help="evaluate an evenly spaced subset of this many clouds (0: all)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the instruction templates")
    parser.add_argument(
        "--unnamed",
        action="store_true",
        help="ask about 'the object' instead of naming its category, so that the category "
        "must come from the geometry (unname_object)",
    )
    parser.add_argument(
        "--no-category-hint",
        action="store_true",
        help="ask a query that names no object as it is, without telling the model the "
        "category its presence head sees (AffordancePredictor's category_hint)",
    )
    parser.add_argument(
        "--samplings",
        type=int,
        default=1,
        help="average the scores of this many farthest-point samplings of each cloud "
        "(AffordancePredictor's samplings; K times the time)",
    )
    parser.add_argument(
        "--threads", type=int, default=0, help="torch CPU threads (0: torch's default)"
    )
    parser.add_argument(
        "--relative-threshold",
        type=float,
        default=0.0,
        metavar="R",
        help="also score each mask with the threshold min(0.4, R x its best score) "
        "(instance_relative in the JSON; 0: not)",
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    import torch

    from voxafford_core.predictor import AffordancePredictor
    from voxafford_core.visualize import render_instances

    args = _parse(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if not 0.0 <= args.relative_threshold <= 1.0:
        raise SystemExit(f"--relative-threshold must be in [0, 1], got {args.relative_threshold}")
    if args.samplings < 1:
        raise SystemExit(f"--samplings must be at least 1, got {args.samplings}")
    # The tokens of an instruction do not depend on the cloud (with the LLM reading the
    # instruction only): a phrasing asked of many clouds goes through the LLM once.
    predictor = AffordancePredictor.from_checkpoint(
        args.checkpoint,
        samplings=args.samplings,
        token_cache_size=EVAL_TOKEN_CACHE,
        category_hint=not args.no_category_hint,
    )
    queries = load_queries(args.queries)
    categories = sorted({c for c, _ in OOD_PAIRS}) if args.split == "ood" else None
    clouds = load_clouds(args.data, args.view, max_clouds=args.max_clouds, categories=categories)
    metrics, records = evaluate(
        predictor,
        clouds,
        split=args.split,
        queries=queries,
        seed=args.seed,
        name_object=not args.unnamed,
        relative_threshold=args.relative_threshold,
    )
    title = f"{args.split}-set, {args.view} view: {len(clouds)} clouds, {len(records)} instances"
    if isinstance(queries, QuerySet):
        title += f", queries from {queries.name} ({len(queries.queries)} phrasings)"
    if args.unnamed:
        title += ", the object unnamed"
    if args.no_category_hint:
        title += ", no category hint"
    title += f", LLM in {predictor.llm_precision}"
    print(format_tables(metrics, title))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(metrics, indent=2) + "\n")
    if args.records:
        write_records(args.records, records)
    render_dir = (
        Path(args.renders)
        if args.renders
        else (Path(args.out).parent if args.out else Path("eval_renders"))
    )
    png = render_dir / f"renders_{args.split}_{args.view}.png"
    render_instances(clouds, records, png, num=args.num_renders, split=args.split)
    print(f"renders: {png}")
    print(json.dumps(metrics))
    return metrics


if __name__ == "__main__":
    main()
