"""Evaluate a VoxAfford checkpoint with the OpenAD protocol and the paper's metrics.

    python -m voxafford_core.evaluate [--checkpoint DIR] --data DIR --split open|closed
        --view full|partial [--queries FILE] [--out FILE] [--records FILE] [--renders DIR]

``--data`` is a data root with ``openad/`` (and, when present, ``affordancenet/``) files of held-out
shapes, e.g. ``python -m voxafford_core.data.generate --seed 1000 --val-fraction 1``; the OpenAD
evaluation split ``val`` is read. ``--split open`` asks with OpenAD's open-vocabulary names
(``grab``, ``accommodate``, ...), never seen in training; ``closed`` with the canonical names.

Every cloud is set as the predictor's scene once and asked about all 18 affordances:

- class level (OpenAD): a point's label is the affordance with the highest score, or ``none``
  where no score exceeds the mask threshold (0.4); mIoU^c, Acc^c, mAcc^c over the data set with
  ``none`` excluded (:class:`voxafford_core.metrics.ClassMetrics`);
- instance level (3D-ADLLM): one instance per (cloud, affordance present), the ground truth being
  that affordance's own soft score >= 0.5 (AffordanceNet-format files; the OpenAD label where
  they are absent), the prediction ``score > 0.4``; mIoU^i, mAcc^i, mPrec^i, mRec^i, mAP50^i.

``--queries FILE``: JSON mapping an affordance name (canonical or open-set) to the phrase, or list
of phrases, to ask instead of the templated instruction; ``{object}`` in a phrase becomes the
object's name. With several phrases the scores are averaged.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from voxafford_core.data.affordances import AFFORDANCES, OPENAD_CLASSES, OPENAD_OPEN_NAMES
from voxafford_core.data.instructions import make_instruction, object_phrase, unname_object
from voxafford_core.data.readers import read_affordancenet, read_openad
from voxafford_core.metrics import NONE_CLASS, ClassMetrics, InstanceMetrics

PRED_THRESHOLD = 0.4
"""3D-ADLLM's mask threshold on the sigmoid score."""

SPLIT_FILE = "val"
"""OpenAD ships train and val; val is its evaluation split."""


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


def load_clouds(data_dir: str | Path, view: str, *, max_clouds: int = 0) -> list[EvalCloud]:
    """The evaluation clouds of ``view`` ('full' or 'partial') under ``data_dir``; with
    ``max_clouds``, an evenly spaced subset of that many."""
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
    if max_clouds and max_clouds < len(out):
        # Evenly spaced, so a subset still covers every category (files are sorted by category).
        keep = np.linspace(0, len(out) - 1, max_clouds).round().astype(int)
        out = [out[i] for i in keep]
    return out


def load_queries(path: str | Path | None) -> dict[str, list[str]]:
    """``--queries`` JSON as {canonical affordance: [phrases]}; open-set keys are translated."""
    if path is None:
        return {}
    data = json.loads(Path(path).read_text())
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


def query_texts(
    category: str,
    split: str,
    queries: dict[str, list[str]],
    seed: int,
    index: int,
    *,
    name_object: bool = True,
) -> list[list[str]]:
    """For each of the 18 affordances, the texts to ask about a ``category`` cloud; without
    ``name_object`` they ask about "the object" (:func:`unname_object`)."""
    vocabulary = {"open": "open", "closed": "closed"}.get(split)
    if vocabulary is None:
        raise ValueError(f"split must be 'open' or 'closed', got {split!r}")
    texts = []
    for a, aff in enumerate(AFFORDANCES):
        if aff in queries:
            texts.append([p.replace("{object}", object_phrase(category)) for p in queries[aff]])
        else:
            rng = np.random.default_rng([seed, index, a])
            texts.append(
                [make_instruction(category, aff, rng, vocabulary=vocabulary, allow_part=False)]
            )
    if not name_object:
        texts = [[unname_object(t, category) for t in group] for group in texts]
    return texts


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
    queries: dict[str, list[str]] | None = None,
    seed: int = 0,
    name_object: bool = True,
    progress: bool = True,
) -> tuple[dict[str, dict[str, float]], list[dict]]:
    """Metrics ``{"class": {...}, "instance": {...}}`` (percent) and per-instance records.

    ``predictor`` has ``set_scene(points)`` and ``query(list[str]) -> (Q, N)`` scores.
    A record: ``{"index", "split", "shape_id", "category", "view" ('full' or 'partial'), "view_id",
    "affordance", "iou", "scores" (N,)}``,
    for rendering and for comparing two models instance by instance (:func:`write_records`).
    """
    from tqdm import tqdm

    queries = queries or {}
    cls, inst = (
        ClassMetrics(num_classes=len(OPENAD_CLASSES)),
        InstanceMetrics(pred_threshold=PRED_THRESHOLD),
    )
    records = []
    for i, cloud in enumerate(tqdm(clouds, desc=f"eval {split}", disable=not progress)):
        index = cloud.position if cloud.position >= 0 else i
        texts = query_texts(cloud.category, split, queries, seed, index, name_object=name_object)
        flat = [t for group in texts for t in group]
        predictor.set_scene(cloud.points)
        raw = np.asarray(predictor.query(flat), dtype=np.float64)
        scores, k = np.empty((len(AFFORDANCES), raw.shape[1])), 0
        for a, group in enumerate(texts):
            scores[a] = raw[k : k + len(group)].mean(axis=0)
            k += len(group)
        cls.update(class_labels(scores), cloud.labels)
        for aff, gt in cloud.masks.items():
            pred = scores[AFFORDANCES.index(aff)]
            (iou,) = inst.update(pred, gt)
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
                    "scores": pred.astype(np.float32),
                }
            )
    return {"class": cls.compute(), "instance": inst.compute()}, records


RECORD_KEYS = ("split", "shape_id", "category", "view", "view_id", "affordance", "iou")
"""What ``--records`` keeps of a record: enough to pair two models' instances."""


def write_records(path: str | Path, records: Sequence[dict]) -> None:
    """The instances of :func:`evaluate` as JSON lines (``RECORD_KEYS``; no scores), the input of
    ``python -m voxafford_core.compare``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        for rec in records:
            f.write(json.dumps({k: rec[k] for k in RECORD_KEYS}) + "\n")


def format_tables(metrics: dict[str, dict[str, float]], title: str = "") -> str:
    """The paper's two tables (class level, instance level) as text."""
    c, i = metrics["class"], metrics["instance"]
    lines = [title] if title else []
    lines += [
        "| mIoU^c | Acc^c | mAcc^c |",
        "| ---: | ---: | ---: |",
        f"| {c['mIoU']:.2f} | {c['Acc']:.2f} | {c['mAcc']:.2f} |",
        "",
        "| mIoU^i | mAcc^i | mPrec^i | mRec^i | mAP50^i |",
        "| ---: | ---: | ---: | ---: | ---: |",
        "| " + " | ".join(f"{i[k]:.2f}" for k in ("mIoU", "mAcc", "mPrec", "mRec", "mAP50")) + " |",
    ]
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
        "--split", required=True, choices=["open", "closed"], help="open- or closed-set vocabulary"
    )
    parser.add_argument(
        "--view", required=True, choices=["full", "partial"], help="full shapes or partial views"
    )
    parser.add_argument(
        "--queries", default=None, help="JSON {affordance: phrase or [phrases]} to ask instead"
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
        "--samplings",
        type=int,
        default=1,
        help="average the scores of this many farthest-point samplings of each cloud "
        "(AffordancePredictor's samplings; K times the time)",
    )
    parser.add_argument(
        "--threads", type=int, default=0, help="torch CPU threads (0: torch's default)"
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    import torch

    from voxafford_core.predictor import AffordancePredictor
    from voxafford_core.visualize import render_instances

    args = _parse(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.samplings < 1:
        raise SystemExit(f"--samplings must be at least 1, got {args.samplings}")
    predictor = AffordancePredictor.from_checkpoint(args.checkpoint, samplings=args.samplings)
    clouds = load_clouds(args.data, args.view, max_clouds=args.max_clouds)
    metrics, records = evaluate(
        predictor,
        clouds,
        split=args.split,
        queries=load_queries(args.queries),
        seed=args.seed,
        name_object=not args.unnamed,
    )
    title = f"{args.split}-set, {args.view} view: {len(clouds)} clouds, {len(records)} instances"
    if args.unnamed:
        title += ", the object unnamed"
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
