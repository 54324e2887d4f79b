"""Fit the presence head on a frozen stage-2 model.

    python -m voxafford_core.training.presence --config configs/small.yaml \\
        --checkpoint RUN/stage2/model --output RUN/presence data_dir=DATA [key=value ...]

The head (:class:`voxafford_core.modeling.presence.PresenceHead`) is two linear classifiers
and a table, fitted on stage 2's training data with the rest of the model frozen (its masks
are unchanged):

- the category classifier, on the point backbone's features of every training cloud (stage
  2's shapes and views), labelled with its category;
- the affordance classifier, on the affordance tokens T (or, with ``presence.affordance_input``,
  on the LLM's states they are projected from, on the request's sentence embedding, or on T
  and it side by side) of ``presence.instructions`` training
  instructions (:func:`train.text_fit_instructions`, stage 2's style; the same draw as the
  text fit when the counts agree, so its cached LLM states serve), labelled with the
  affordance each asks for, at the weight decay that carries best from the templates' words
  to the everyday grammar's and back (:func:`choose_affordance_decay`);
- the table: which affordances the training data gives each category (the held-out OOD pairs
  are not in it, as they are not in the data).

A fifth of the shapes and a fifth of the instructions are held out of the fits and measure
them. ``OUTPUT/model`` is the input checkpoint plus the head; ``OUTPUT/presence.json`` the
report.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from tqdm import tqdm

from voxafford_core.checkpoint import load_checkpoint, save_checkpoint
from voxafford_core.data.affordances import AFFORDANCES
from voxafford_core.modeling.presence import PresenceHead, request_features, request_width
from voxafford_core.predictor import AffordancePredictor
from voxafford_core.training.config import PresenceConfig, TrainConfig, load_config
from voxafford_core.training.train import _StageData, cached_token_states, text_fit_instructions

REPORT_NAME = "presence.json"


def fit_classifier(
    layer: torch.nn.Linear,
    features: torch.Tensor,
    labels: torch.Tensor,
    held: torch.Tensor,
    pc: PresenceConfig,
    *,
    weight_decay: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Fit ``layer`` (in place) as a softmax classifier of ``features (M, F)`` standardised by
    the statistics of the rows not ``held``, on those rows (AdamW at ``pc``'s rate and steps,
    ``weight_decay`` or ``pc.weight_decay``); returns the standardisation ``(mean, inv_std)``
    and the fit's and held-out rows' accuracy and loss."""
    if not bool(held.any()) or bool(held.all()):
        raise ValueError("a presence fit needs both fitted and held-out rows")
    x = features.float()
    mean = x[~held].mean(0)
    inv_std = 1.0 / (x[~held].std(0) + 1e-4)
    z = (x - mean) * inv_std
    decay = pc.weight_decay if weight_decay is None else weight_decay
    opt = torch.optim.AdamW(layer.parameters(), lr=pc.lr, weight_decay=decay)
    for _ in range(pc.steps):
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(layer(z[~held]), labels[~held])
        loss.backward()
        opt.step()
    report = {}
    with torch.no_grad():
        for part, rows in (("fit", ~held), ("held_out", held)):
            logits = layer(z[rows])
            report[f"{part}_accuracy"] = float((logits.argmax(1) == labels[rows]).float().mean())
            report[f"{part}_loss"] = float(torch.nn.functional.cross_entropy(logits, labels[rows]))
            report[f"{part}_rows"] = int(rows.sum())
    return mean, inv_std, report


def fit(cfg: TrainConfig, checkpoint: str | Path, output: str | Path, *, progress=True) -> Path:
    """Fit the presence head on ``checkpoint``'s frozen model over ``cfg``'s stage-2 training
    data; writes ``output/model`` and ``output/presence.json`` and returns the model path. The
    classifiers start from ``cfg.seed``; the caller's torch random state is left as it was."""
    with torch.random.fork_rng():
        torch.manual_seed(cfg.seed)
        return _fit(cfg, checkpoint, output, progress=progress)


def _fit(cfg: TrainConfig, checkpoint, output, *, progress: bool) -> Path:
    pc = cfg.presence
    start = time.monotonic()
    model = load_checkpoint(checkpoint).eval()
    model.presence = None  # a head the checkpoint may have is fitted again
    data = _StageData(cfg, 2, model.config.num_points)
    samples = data.dataset.samples
    categories = tuple(sorted({s.category for s in samples}))
    d = model.config.decoder.dim
    head = PresenceHead(
        categories=categories,
        affordances=len(AFFORDANCES),
        point_dim=d,
        token_dim=request_width(
            pc.affordance_input,
            num_tokens=model.config.num_aff_tokens,
            dim=d,
            hidden=model.language_model.hidden_size,
        ),
    )
    for s in samples:
        head.carried[categories.index(s.category), AFFORDANCES.index(s.affordance)] = 1.0

    # The categories, from every training cloud's point features.
    # float32 on every CPU, so that the head fitted does not depend on the machine.
    predictor = AffordancePredictor(model, llm_precision="float32")
    shape_rows, shape_labels, shape_ids = [], [], {}
    shape_of = []
    for members in tqdm(
        data.groups, desc="[presence] point features of the training clouds", disable=not progress
    ):
        first = int(members[0])
        predictor.set_scene(data.fetch(first)[0])
        shape_rows.append(predictor.presence_inputs([])[0])
        shape_labels.append(categories.index(samples[first].category))
        shape_of.append(shape_ids.setdefault(samples[first].shape_id, len(shape_ids)))
    shape_features = torch.cat(shape_rows)
    held_shapes = torch.tensor(shape_of) % 5 == 0
    head.shape_mean, head.shape_inv_std, category_report = fit_classifier(
        head.category, shape_features, torch.tensor(shape_labels), held_shapes, pc
    )

    # The affordances, from training instructions' tokens (text only: the LLM reads no scene).
    pts = data.draw([0], torch.Generator().manual_seed(cfg.seed))[0]

    def token_features_of(items) -> tuple[torch.Tensor, torch.Tensor]:
        texts = [t for t, _, _ in items]
        states = tokens = None
        if pc.affordance_input != "sentence":  # the sentence embedding alone needs no LLM
            states = cached_token_states(model, pts, texts, progress=progress)
            states = states.to(model.decoder.mask_token.weight.dtype)
            with torch.no_grad():
                tokens = model.token_projection(states)
        labels = torch.tensor([AFFORDANCES.index(a) for _, _, a in items])
        return request_features(pc.affordance_input, texts, tokens, states).float(), labels

    decay, transfer = choose_affordance_decay(cfg, samples, token_features_of)
    items = text_fit_instructions(
        samples,
        pc.instructions,
        seed=cfg.seed,
        style=cfg.instructions,
        told_fraction=cfg.stage2.told_fraction,
    )
    token_features, labels = token_features_of(items)
    held_texts = torch.arange(len(items)) % 5 == 0
    head.token_mean, head.token_inv_std, affordance_report = fit_classifier(
        head.affordance, token_features, labels, held_texts, pc, weight_decay=decay
    )
    affordance_report.update(weight_decay=decay, transfer_accuracy=transfer)

    model.presence = head.eval()
    model.config.presence_categories = categories
    model.config.presence_input = pc.affordance_input
    output = Path(output)
    path = save_checkpoint(model.eval(), output / "model")
    report = {
        "checkpoint": str(checkpoint),
        "categories": list(categories),
        "carried_pairs": int(head.carried.sum()),
        "category": category_report,
        "affordance": affordance_report,
        "wall_s": round(time.monotonic() - start, 1),
    }
    (output / REPORT_NAME).write_text(json.dumps(report, indent=2) + "\n")
    return path


def choose_affordance_decay(cfg: TrainConfig, samples, token_features_of):
    """The affordance classifier's weight decay among ``cfg.presence.affordance_weight_decays``
    (``token_features_of(items) -> (features, labels)``): the one whose classifier carries
    best between the generator's two grammars, fitted on
    ``pc.transfer_instructions`` instructions in the templates' words and measured on as many
    in everyday words, and the other way round (a stand-in, within the training data, for
    words no training instruction uses). Returns it and the mean transfer accuracy of each
    candidate (``{}`` with a single candidate, which is taken as it is)."""
    pc = cfg.presence
    candidates = tuple(pc.affordance_weight_decays)
    if len(candidates) == 1:
        return candidates[0], {}
    features, labels = [], []
    for k, style in enumerate(("templates", "natural")):
        count, seed = pc.transfer_instructions, cfg.seed + 1 + k
        items = text_fit_instructions(samples, count, seed=seed, style=style)
        f, y = token_features_of(items)
        features.append(f)
        labels.append(y)
    x, y = torch.cat(features), torch.cat(labels)
    second = torch.arange(len(y)) >= len(labels[0])  # the everyday-words rows
    transfer = {}
    for decay in candidates:
        accuracies = []
        for held in (second, ~second):  # fit on one grammar, measure on the other
            layer = torch.nn.Linear(x.shape[1], len(AFFORDANCES))
            _, _, report = fit_classifier(layer, x, y, held, pc, weight_decay=decay)
            accuracies.append(report["held_out_accuracy"])
        transfer[str(decay)] = sum(accuracies) / len(accuracies)
    best = max(candidates, key=lambda d: transfer[str(d)])
    return best, transfer


def _parse(argv: Sequence[str] | None):
    parser = argparse.ArgumentParser(
        prog="python -m voxafford_core.training.presence", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--config", help="the training config (configs/small.yaml)")
    parser.add_argument("--checkpoint", required=True, help="the stage-2 checkpoint directory")
    parser.add_argument("--output", required=True, help="directory for model/ and presence.json")
    parser.add_argument(
        "overrides", nargs="*", help="key=value overrides, dotted for nested: presence.steps=500"
    )
    args = parser.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    if not cfg.data_dir:
        parser.error("data_dir is not set; put it in the config or pass data_dir=DIR")
    if not (Path(args.checkpoint) / "config.json").is_file():
        parser.error(f"--checkpoint {args.checkpoint}: no checkpoint there (no config.json)")
    return cfg, args


def main(argv: Sequence[str] | None = None) -> None:
    cfg, args = _parse(argv)
    path = fit(cfg, args.checkpoint, args.output)
    report = json.loads((Path(args.output) / REPORT_NAME).read_text())
    c, a = report["category"], report["affordance"]
    print(
        f"[presence] categories of {c['fit_rows'] + c['held_out_rows']} clouds: held-out "
        f"accuracy {c['held_out_accuracy']:.3f}; affordances of "
        f"{a['fit_rows'] + a['held_out_rows']} instructions: held-out accuracy "
        f"{a['held_out_accuracy']:.3f}; {report['carried_pairs']} (category, affordance) pairs"
    )
    print(json.dumps({"checkpoint": str(path)}))


if __name__ == "__main__":
    main()
