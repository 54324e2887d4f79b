"""Label the real meshes' affordance regions into held-out evaluation data.

    python tools/label_real_meshes.py [--regions DIR] [--out DIR] [--seed N] [--renders DIR]
    python tools/label_real_meshes.py --check
    python tools/label_real_meshes.py --predict [--checkpoint DIR] [--renders docs/renders/real]

Reads every region definition (``voxafford_core/data/heldout/real/regions/*.yaml``), samples
and labels its mesh (:func:`voxafford_core.data.real_meshes.label_mesh`) and writes the OpenAD /
3D AffordanceNet ``val`` files under ``--out`` (default: the committed
``voxafford_core/data/heldout/real/``), so that
``python -m voxafford_core.evaluate --data voxafford_core/data/heldout/real`` evaluates on them.
``--renders DIR`` also draws each mesh's labelled regions (one PNG per mesh). ``--check``
regenerates into a temporary directory and exits non-zero when the committed data differ.

``--predict`` asks a checkpoint (default: the shipped model) the handle-type queries of
``handle_queries.json`` on every committed mesh with a handle, prints each mesh's IoU beside the
all-positive baseline, writes them to ``--results`` and renders each mesh's predicted masks
(ground truth, score and mask, one row per phrase) into ``--renders``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import json

import numpy as np

from voxafford_core.data.real_meshes import (
    REAL_DATA_DIR,
    REGIONS_DIR,
    compare_datasets,
    evaluate_handles,
    label_mesh,
    load_definitions,
    load_handle_queries,
    load_labelled,
    render_handle_predictions,
    render_labels,
    write_dataset,
)


def predict(args: argparse.Namespace) -> int:
    """Handle-query IoUs of a checkpoint on the committed meshes, and their renders."""
    from voxafford_core.predictor import AffordancePredictor

    predictor = AffordancePredictor.from_checkpoint(args.checkpoint)
    meshes = load_labelled(args.out)
    relative = args.relative_threshold
    records = evaluate_handles(predictor, meshes, load_handle_queries(), relative)
    by_name = {m.definition.name: m for m in meshes}
    rel = f" | IoU, threshold min(0.4, {relative:g} x best)" if relative > 0 else ""
    print(
        "| mesh | category | handle IoU (mean of phrases) | all-positive IoU | presence head: "
        f"seen as, mean presence{rel} |"
    )
    print("| --- | --- | ---: | ---: | ---" + (" | ---:" if relative > 0 else "") + " |")
    for r in records:
        seen = f"{r['seen_as']}, {np.mean(r['presence']):.2f}" if "presence" in r else "no head"
        tail = f" | {r['mean_iou_relative']:.3f}" if relative > 0 else ""
        print(
            f"| {r['name']} | {r['category']} | {r['mean_iou']:.3f} | "
            f"{r['all_positive_iou']:.3f} | {seen}{tail} |"
        )
        if args.renders:
            render_handle_predictions(
                by_name[r["name"]], r, Path(args.renders) / f"{r['name']}.png"
            )
    mean = float(np.mean([r["mean_iou"] for r in records]))
    base = float(np.mean([r["all_positive_iou"] for r in records]))
    print(f"mean over {len(records)} meshes: {mean:.3f} (all-positive {base:.3f})")
    mean_relative = None
    if relative > 0:
        mean_relative = float(np.mean([r["mean_iou_relative"] for r in records]))
        print(f"with the threshold min(0.4, {relative:g} x best): {mean_relative:.3f}")
    if args.results:
        summary = {
            "checkpoint": args.checkpoint or "shipped",
            "threshold": 0.4,
            "mean_iou": mean,
            "all_positive_iou": base,
            **({} if mean_relative is None else {"mean_iou_relative": mean_relative}),
            "relative_threshold": relative,
            "meshes": [{k: v for k, v in r.items() if k != "scores"} for r in records],
        }
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--regions", default=str(REGIONS_DIR), help="region definitions (YAML)")
    parser.add_argument("--out", default=str(REAL_DATA_DIR), help="output data root")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed")
    parser.add_argument("--renders", default=None, help="write one label PNG per mesh here")
    parser.add_argument(
        "--check", action="store_true", help="regenerate and compare with the data in --out"
    )
    parser.add_argument(
        "--predict", action="store_true", help="measure a checkpoint's handle-query IoU"
    )
    parser.add_argument("--checkpoint", default=None, help="checkpoint (default: the shipped)")
    parser.add_argument("--results", default=None, help="--predict: write the IoUs (JSON) here")
    parser.add_argument(
        "--relative-threshold",
        type=float,
        default=0.0,
        metavar="R",
        help="--predict: also the IoU of each mask with the threshold min(0.4, R x the query's "
        "best score) (0: not)",
    )
    args = parser.parse_args(argv)
    if not 0.0 <= args.relative_threshold <= 1.0:
        parser.error(f"--relative-threshold must be in [0, 1], got {args.relative_threshold}")
    if args.predict:
        return predict(args)
    definitions = load_definitions(args.regions)
    meshes = []
    for d in definitions:
        m = label_mesh(d, seed=args.seed)
        meshes.append(m)
        fractions = ", ".join(
            f"{a} {100 * float((m.scores[a] >= 0.5).mean()):.0f}%" for a in d.affordances
        )
        print(f"{d.name:20s} {d.category:8s} {fractions}")
        if args.renders:
            render_labels(m, Path(args.renders) / f"{d.name}.png")
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            write_dataset(meshes, tmp)
            problems = compare_datasets(tmp, args.out)
        for p in problems:
            print(p)
        print("identical" if not problems else f"{len(problems)} difference(s)")
        return 1 if problems else 0
    write_dataset(meshes, args.out)
    print(f"wrote {len(meshes)} meshes to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
