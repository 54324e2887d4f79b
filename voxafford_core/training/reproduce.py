"""The shipped model from nothing, in one command: data, every stage, the evaluation tables.

    python -m voxafford_core.training.reproduce [--work runs/reproduce] [--ablations NAME ...]
        [--heads INPUT ...] [--ship]

(``make train``). Steps, each the command the README's "Training and evaluation" shows:

1. data: 440 training shapes (seed 1, two partial views each) and 110 held-out ones (seed 1000);
2. stage 0 (encoders) and stage 1 (part segmentation) of ``configs/small.yaml`` in ``WORK/s1``;
3. stage 1 continued at half the rate from there (``WORK/s1b``), then stage 2 there (the
   masks), then the presence head fitted on that frozen model
   (:mod:`voxafford_core.training.presence`): the model;
4. ``--ablations``: stage 2 again from the same stage 1 with one thing changed
   (:data:`ABLATIONS`: ``no_fusion``, ``lora``, ``negatives``, ``seed``), each in ``WORK/NAME``;
   ``--heads``: the presence head fitted again on the same stage 2, reading another input
   (``presence.affordance_input``), each in ``WORK/head_INPUT`` and evaluated on every cell
   (its masks are the model's; its class level is what differs);
5. the evaluation: open, closed and ood splits in full and partial view, the natural-language
   held-out set, the real meshes' handle queries; the stage-2 model without the presence
   head (``masks``) and each ablation on :data:`ABLATION_CELLS` and the real meshes.
   ``WORK/results.md`` and ``WORK/results.json`` gather them, each beside the all-positive
   baseline, with paired comparisons on the natural-language set: the model against its
   masks alone (what the presence head costs the instances), and the masks against each
   ablation (an ablation has no presence head, so like is compared with like).

Every step is skipped when its output exists and a stage interrupted part-way resumes from its
last saved state, so the command picks up where it stopped. ``WORK/timings.json`` keeps each
step's wall time, summed over interruptions. ``--ship`` copies the final checkpoint, unchanged,
to ``voxafford_core/checkpoints/small`` (the model every node and tool loads by default).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from voxafford_core import DEFAULT_CHECKPOINT
from voxafford_core.cpu import PRECISION_ENV
from voxafford_core.modeling.config import PRESENCE_INPUTS

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "small.yaml"
MODEL = Path("s1b") / "presence" / "model"  # the final checkpoint, inside WORK
MASKS = Path("s1b") / "stage2" / "model"  # the same without the presence head
#: Stage-2 variants at the same budget from the same stage 1: what each changes, as overrides.
ABLATIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "no_fusion": (
        "without the voxel-token fusion (t_hat = t)",
        ("use_fusion=false", "stage2.fit_fusion=false"),
    ),
    "lora": (
        "with the LLM's LoRA trained (at stage2.query_lr_scale x lr, as the query path)",
        ("stage2.frozen_groups=[aff_tokens,scene_projector]",),
    ),
    "negatives": (
        "with negative requests (every shape also asked for an affordance its category never "
        "carries, target all zero)",
        ("stage2.negative_fraction=1.0",),
    ),
    "seed": (
        "unchanged but for its seeds (data order, dropout, the new parts' start): how far "
        "training stage 2 again moves the figures, the yardstick for the other comparisons",
        ("seed=1", "model_seed=1"),
    ),
}
#: The cells each ablation is compared with the model on, instance by instance.
COMPARED = ("natural_full", "natural_partial")
#: The held-out cells an ablation is evaluated on (the model is evaluated on every cell): the
#: compared ones, and the open, closed and ood splits in full view.
ABLATION_CELLS = (*COMPARED, "open_full", "closed_full", "ood_full")


def ablation_model(name: str) -> Path:
    """Where ablation ``name``'s checkpoint is, inside WORK."""
    return Path(name) / "stage2" / "model"


def head_name(presence_input: str) -> str:
    """The name of the model with its presence head fitted again on ``presence_input``."""
    return f"head_{presence_input}"


def head_model(presence_input: str) -> Path:
    """Where that model is, inside WORK."""
    return Path(head_name(presence_input)) / "model"


SPLITS = ("open", "closed", "ood")
VIEWS = ("full", "partial")


@dataclass(frozen=True)
class Step:
    """One command of the recipe; done when ``output`` exists."""

    name: str
    output: Path
    argv: tuple[str, ...]


def _module(name: str, *args: str) -> tuple[str, ...]:
    return (sys.executable, "-m", name, *args)


def training_steps(
    work: Path, config: Path, *, ablations: Sequence[str] = (), heads: Sequence[str] = ()
) -> list[Step]:
    """Data generation and the training stages, in order."""
    train, evaluation = work / "data" / "train", work / "data" / "eval"
    s1, s1b = work / "s1", work / "s1b"

    # argparse takes the key=value overrides as one group, after every option.
    def train_cmd(stage: str, output: Path, *overrides: str) -> tuple[str, ...]:
        return _module(
            "voxafford_core.training.train",
            *("--config", str(config), "--stage", stage, "--output", str(output)),
            f"data_dir={train}",
            *overrides,
        )

    # The presence head, fitted on the frozen stage-2 model.
    def presence_cmd(output: Path, *overrides: str) -> tuple[str, ...]:
        return _module(
            "voxafford_core.training.presence",
            *("--config", str(config), "--checkpoint", str(work / MASKS)),
            *("--output", str(output), f"data_dir={train}"),
            *overrides,
        )

    steps = [
        Step(
            "data: training shapes",
            train / "manifest.json",
            _module(
                "voxafford_core.data.generate",
                *("--out", str(train), "--seed", "1", "--shapes-per-class", "20"),
                *("--val-fraction", "0", "--views-per-shape", "2"),
            ),
        ),
        Step(
            "data: held-out shapes",
            evaluation / "manifest.json",
            _module(
                "voxafford_core.data.generate",
                *("--out", str(evaluation), "--seed", "1000", "--shapes-per-class", "5"),
                *("--val-fraction", "1", "--views-per-shape", "1"),
            ),
        ),
        Step(
            "stage 0: encoders",
            s1 / "stage0" / "model",
            train_cmd("0", s1),
        ),
        Step(
            "stage 1: part segmentation",
            s1 / "stage1" / "model",
            train_cmd("1", s1),
        ),
        Step(
            "stage 1 continued at half the rate",
            s1b / "stage1" / "model",
            train_cmd(
                "1",
                s1b,
                f"init_from={s1 / 'stage1' / 'model'}",
                f"stage1.prompt_teacher={s1 / 'stage1' / 'part_prompts.safetensors'}",
                "stage1.lr=0.0005",
            ),
        ),
        Step(
            "stage 2: affordance instructions",
            work / MASKS,
            train_cmd("2", s1b),
        ),
        Step("stage 3: the presence head", work / MODEL, presence_cmd(work / MODEL.parent)),
    ]
    for presence_input in heads:
        steps.append(
            Step(
                f"{head_name(presence_input)}: the presence head again, on {presence_input}",
                work / head_model(presence_input),
                presence_cmd(
                    work / head_name(presence_input),
                    f"presence.affordance_input={presence_input}",
                ),
            )
        )
    for name in ablations:
        what, overrides = ABLATIONS[name]
        steps.append(
            Step(
                f"ablation {name}: stage 2 {what}",
                work / ablation_model(name),
                train_cmd(
                    "2",
                    work / name,
                    *overrides,
                    f"init_from={s1b / 'stage1' / 'model'}",
                    f"stage2.prompt_teacher={s1b / 'stage1' / 'part_prompts.safetensors'}",
                ),
            )
        )
    return steps


def evaluation_steps(
    work: Path, model: Path, name: str, only: Sequence[str] | None = None
) -> list[Step]:
    """The held-out cells of one checkpoint (all of them, or those named in ``only``, as
    ``natural_full``), each writing metrics and per-instance records, and the real meshes."""
    data, out = work / "data" / "eval", work / "results"
    steps = []
    cells = [(s, v, None) for s in SPLITS for v in VIEWS] + [
        ("closed", v, "natural") for v in VIEWS
    ]
    for split, view, queries in cells:
        key = f"{'natural' if queries else split}_{view}"
        if only is not None and key not in only:
            continue
        cell = f"{name}_{key}"
        argv = ["--checkpoint", str(model), "--data", str(data), "--split", split]
        argv += ["--view", view, "--out", str(out / f"{cell}.json")]
        argv += ["--records", str(out / f"{cell}.jsonl"), "--renders", str(out / "renders" / cell)]
        if queries:
            argv += ["--queries", queries]
        steps.append(
            Step(
                f"evaluate {cell}", out / f"{cell}.json", _module("voxafford_core.evaluate", *argv)
            )
        )
    real = out / f"{name}_real_handles.json"
    steps.append(
        Step(
            f"evaluate {name}: real meshes, handle queries",
            real,
            (
                sys.executable,
                str(REPO / "tools" / "label_real_meshes.py"),
                *("--predict", "--checkpoint", str(model), "--results", str(real)),
                *("--renders", str(out / "renders" / f"{name}_real")),
            ),
        )
    )
    return steps


def comparisons(ablations: Sequence[str]) -> list[tuple[str, str]]:
    """The paired comparisons ``(a, b)`` on :data:`COMPARED`, written to
    ``WORK/results/compare_B.json``: the model against its masks alone, then the masks against
    each ablation."""
    return [("model", "masks"), *(("masks", name) for name in ablations)]


def check_recipe(work: Path, config: Path) -> None:
    """Record ``config``'s training configuration in ``WORK/recipe.json`` on the first run, and
    refuse a later run with another one: finished steps of one recipe must not stand in for
    another's.

    Raises:
        SystemExit: ``work`` holds the outputs of another configuration.
    """
    from voxafford_core.config import to_dict
    from voxafford_core.training.config import load_config

    recipe = json.loads(json.dumps(to_dict(load_config(config))))  # tuples as JSON lists
    recipe.pop("data_dir", None)
    recipe.pop("output_dir", None)
    path = work / "recipe.json"
    if path.exists():
        before = json.loads(path.read_text())
        changed = sorted(k for k in set(before) | set(recipe) if before.get(k) != recipe.get(k))
        if changed:
            raise SystemExit(
                f"{work} holds a run of another configuration (differs in {changed}); give "
                "this one its own --work directory"
            )
        return
    work.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(recipe, indent=2) + "\n")


def run_steps(steps: Sequence[Step], timings_path: Path) -> None:
    """Run each step whose output is missing; add its wall time to ``timings_path``."""
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}
    for i, step in enumerate(steps, 1):
        if step.output.exists():
            print(f"[{i}/{len(steps)}] {step.name}: done ({step.output})", flush=True)
            continue
        print(f"[{i}/{len(steps)}] {step.name}: {' '.join(step.argv[1:])}", flush=True)
        start = time.monotonic()
        result = subprocess.run(step.argv, check=False)
        timings[step.name] = timings.get(step.name, 0.0) + time.monotonic() - start
        timings_path.parent.mkdir(parents=True, exist_ok=True)
        timings_path.write_text(json.dumps(timings, indent=2) + "\n")
        if result.returncode != 0 or not step.output.exists():
            raise SystemExit(
                f"step '{step.name}' failed (exit {result.returncode}); fix the cause and run "
                "the same command again: finished steps are kept and the stage resumes"
            )


def _row(label: str, metrics: dict) -> str:
    m, b = metrics["instance"]["mIoU"], metrics["all_positive"]["instance"]["mIoU"]
    present = metrics.get("class_present_only", {}).get("mIoU")
    masks = metrics.get("class_masks_only", {}).get("mIoU")
    return (
        f"| {label} | {m:.2f} | {b:.2f} | {m - b:+.2f} | {metrics['class']['mIoU']:.2f} | "
        f"{metrics['all_positive']['class']['mIoU']:.2f} | "
        f"{'-' if masks is None else f'{masks:.2f}'} | "
        f"{'-' if present is None else f'{present:.2f}'} |"
    )


def summarise(
    work: Path, names: Sequence[str], pairs: Sequence[tuple[str, str]] | None = None
) -> dict:
    """``WORK/results.md`` and ``WORK/results.json`` from the evaluation outputs of ``names``
    (the first evaluated on every cell) and the comparisons ``pairs`` ``(a, b)``, read from
    ``compare_B.json`` (default: the first name against each other one)."""
    out = work / "results"
    summary: dict = {}
    lines = []
    for name in names:
        lines += [
            f"### {name}",
            "",
            "| held-out set | mIoU^i | all-positive | margin | mIoU^c | all-positive mIoU^c "
            "| mIoU^c, masks alone | mIoU^c, absent affordances scored 0 |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        cells = [(f"{s}_{v}", f"{s}-set, {v} view") for s in SPLITS for v in VIEWS]
        cells += [(f"natural_{v}", f"natural-language queries, {v} view") for v in VIEWS]
        summary[name] = {}
        for key, label in cells:
            path = out / f"{name}_{key}.json"
            if name != names[0] and not path.exists():
                continue  # an ablation is evaluated on ABLATION_CELLS only
            metrics = json.loads(path.read_text())
            summary[name][key] = {
                "mIoU_i": metrics["instance"]["mIoU"],
                "all_positive_mIoU_i": metrics["all_positive"]["instance"]["mIoU"],
                "mIoU_c": metrics["class"]["mIoU"],
                "all_positive_mIoU_c": metrics["all_positive"]["class"]["mIoU"],
            }
            if "class_present_only" in metrics:
                summary[name][key]["mIoU_c_absent_scored_0"] = metrics["class_present_only"]["mIoU"]
            if "class_masks_only" in metrics:
                summary[name][key]["mIoU_c_masks_alone"] = metrics["class_masks_only"]["mIoU"]
            lines.append(_row(label, metrics))
        real = json.loads((out / f"{name}_real_handles.json").read_text())
        summary[name]["real_handles"] = {
            "mean_iou": real["mean_iou"],
            "all_positive_iou": real["all_positive_iou"],
            "meshes": len(real["meshes"]),
        }
        lines += [
            "",
            f"Real meshes, handle queries in everyday words: mean IoU {real['mean_iou']:.3f} "
            f"over {len(real['meshes'])} meshes (all-positive {real['all_positive_iou']:.3f}).",
            "",
        ]
    if pairs is None:
        pairs = [(names[0], name) for name in names[1:]]
    for first, name in pairs:
        comparison = out / f"compare_{name}.json"
        if not comparison.exists():
            continue
        rows = json.loads(comparison.read_text())
        summary.setdefault("compare", {})[name] = rows
        lines += [
            f"### {first} against {name}, natural-language queries (paired over clouds)",
            "",
            f"| cells | instances | {first} | {name} | difference | 95 % interval |",
            "| --- | ---: | ---: | ---: | ---: | --- |",
        ]
        lines += [
            f"| {r['group']} | {r['instances']} | {r['a']:.2f} | {r['b']:.2f} | "
            f"{r['diff']:+.2f} | [{r['low']:+.2f}, {r['high']:+.2f}] |"
            for r in rows
        ]
        lines.append("")
    timings_path = work / "timings.json"
    if timings_path.exists():
        timings = json.loads(timings_path.read_text())
        summary["wall_time_s"] = timings
        total = sum(timings.values())
        lines += ["### wall time", "", "| step | minutes |", "| --- | ---: |"]
        lines += [f"| {k} | {v / 60:.1f} |" for k, v in timings.items()]
        lines += [f"| all | {total / 60:.1f} |", ""]
    (work / "results.md").write_text("\n".join(lines) + "\n")
    (work / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m voxafford_core.training.reproduce", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--work", default="runs/reproduce", help="directory of every output")
    parser.add_argument("--config", default=str(CONFIG), help="training config (YAML)")
    parser.add_argument(
        "--ablations",
        nargs="+",
        default=[],
        choices=sorted(ABLATIONS),
        help="also train these stage-2 variants and compare each with the model: "
        + "; ".join(f"{k}: {v[0]}" for k, v in ABLATIONS.items()),
    )
    parser.add_argument(
        "--heads",
        nargs="+",
        default=[],
        choices=PRESENCE_INPUTS,
        help="also fit the presence head again on the same stage 2 reading each of these "
        "inputs (presence.affordance_input) and evaluate each on every cell: the masks are the "
        "model's, the class level is the head's",
    )
    parser.add_argument(
        "--ship",
        action="store_true",
        help=f"copy the final checkpoint to {DEFAULT_CHECKPOINT} (the default model)",
    )
    args = parser.parse_args(argv)
    # The LLM in float32 in every step, whatever the CPU offers: the model and its tables are
    # then the same on every machine (bench/model.py measures what bf16 changes).
    os.environ[PRECISION_ENV] = "float32"
    work = Path(args.work).resolve()
    timings = work / "timings.json"
    check_recipe(work, Path(args.config))
    run_steps(
        training_steps(work, Path(args.config), ablations=args.ablations, heads=args.heads),
        timings,
    )
    heads = [head_name(h) for h in args.heads]
    names = ["model", "masks", *args.ablations, *heads]
    steps = evaluation_steps(work, work / MODEL, "model")
    steps += evaluation_steps(work, work / MASKS, "masks", ABLATION_CELLS)
    for presence_input in args.heads:
        steps += evaluation_steps(
            work, work / head_model(presence_input), head_name(presence_input)
        )
    for name in args.ablations:
        steps += evaluation_steps(work, work / ablation_model(name), name, ABLATION_CELLS)
    run_steps(steps, timings)
    records = work / "results"
    for a, b in comparisons(args.ablations):
        if (records / f"compare_{b}.json").exists():
            continue
        subprocess.run(
            (
                *_module("voxafford_core.compare", "--a"),
                *(str(records / f"{a}_{c}.jsonl") for c in COMPARED),
                "--b",
                *(str(records / f"{b}_{c}.jsonl") for c in COMPARED),
                *("--names", a, b, "--out", str(records / f"compare_{b}.json")),
            ),
            check=True,
        )
    summarise(work, names, comparisons(args.ablations))
    print((work / "results.md").read_text())
    if args.ship:
        shutil.copytree(work / MODEL, DEFAULT_CHECKPOINT, dirs_exist_ok=True)
        print(f"shipped: {work / MODEL} -> {DEFAULT_CHECKPOINT}")


if __name__ == "__main__":
    main()
