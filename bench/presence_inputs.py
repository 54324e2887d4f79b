"""What the presence head's affordance classifier should read: tokens, LLM states, a sentence?

The shipped head's P(affordance | request) is a linear classifier on the request's projected
affordance tokens T (:class:`voxafford_core.modeling.presence.PresenceHead`). This fits the
same classifier (:func:`voxafford_core.training.presence.fit_classifier`, the recipe's rate,
steps and weight decays) on five inputs: T, the mean of the LLM's own ``<AFF_j>`` states,
the three states side by side, the request's all-MiniLM-L6-v2 sentence embedding
(:mod:`voxafford_core.modeling.sentence_encoder`), and T and that embedding side by side. Each
is judged two ways:

- the recipe's criterion: fitted on training instructions in the templates' words, measured on
  as many in everyday words, and the other way round (``transfer``);
- on words neither the training grammar nor any held-out set uses (:data:`FRESH_WORDS`, one
  or two per affordance, checked against the grammar with
  :func:`~voxafford_core.data.grammar.find_in_inventory`), three instructions per (category,
  affordance) pair in the evaluation's sentence frames (``fresh``: top-1 right): what an input
  is chosen by, at the weight decay its own transfer picks;
- on the same fresh words, how well the presence a head gives (the category known) tells the
  pairs the training data carries from instructions for an affordance the category never
  carries, one per such pair (``separation``: the share of (carried, absent) pairs ranked
  right, 0.5 by chance): what the class-level mIoU^c needs of a head, which top-1 does not say;
- reported only, never used to choose: OpenAD's open-set names, three instructions per pair
  (``open p``: the right affordance's mean probability; ``top-1``; ``own``: top-1 among the
  object's own affordances).

    make bench-presence_inputs [BENCH_ARGS="--checkpoint DIR --data DIR"]

Needs the training data of ``make train`` (``runs/reproduce/data/train``, or ``--data`` where
``python -m voxafford_core.data.generate`` wrote it with the seed and counts ``make train``
uses). About 3 min on 2 cores with the LLM states cached in ``$VOXAFFORD_CACHE/token_states``
(``~/.cache/voxafford`` unless set). Prints a table, then as its last line one JSON
object ``{input: {decay: {"transfer", "fresh_top1", "fresh_separation", "open_p", "open_top1",
"open_own"}}}``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from voxafford_core.checkpoint import load_checkpoint
from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES
from voxafford_core.data.instructions import (
    TEMPLATES,
    as_instruction,
    make_instruction,
    object_phrase,
)
from voxafford_core.modeling.sentence_encoder import sentence_encoder
from voxafford_core.predictor import DEFAULT_CHECKPOINT
from voxafford_core.training.config import load_config
from voxafford_core.training.presence import fit_classifier
from voxafford_core.training.train import _StageData, cached_token_states, text_fit_instructions

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "small.yaml"

#: Verb phrases per affordance that no training instruction, OpenAD open-set name or held-out
#: phrasing contains (``fresh_affordance_words.json``; ``test/core/data/test_grammar.py`` keeps
#: it so).
FRESH_WORDS: dict[str, tuple[str, ...]] = {
    k: tuple(v)
    for k, v in json.loads((Path(__file__).with_name("fresh_affordance_words.json")).read_text())[
        "words"
    ].items()
}


def fresh_instruction(category: str, affordance: str, rng: np.random.Generator) -> str:
    """An instruction for the pair in one of the evaluation's sentence frames, with a word of
    :data:`FRESH_WORDS` for the affordance."""
    words = FRESH_WORDS[affordance]
    frame = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
    word = words[int(rng.integers(len(words)))]
    return as_instruction(frame.format(affordance=word, object=object_phrase(category), part=None))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument(
        "--data",
        default="runs/reproduce/data/train",
        help="the training data (default: where make train writes it)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=7, help="seed of the open-set instructions")
    args = parser.parse_args(argv)
    if not Path(args.data).is_dir():
        raise SystemExit(
            f"no training data in {args.data}: run `make train` or `python -m "
            f"voxafford_core.data.generate --out {args.data}` first, or give --data"
        )
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)  # the classifiers' initial weights
    cfg = load_config(CONFIG, [f"data_dir={args.data}"])
    pc = cfg.presence
    model = load_checkpoint(args.checkpoint).eval()
    data = _StageData(cfg, 2, model.config.num_points)
    samples = data.dataset.samples
    points = data.draw([0], torch.Generator().manual_seed(cfg.seed))[0]

    def inputs(texts: list[str]) -> dict[str, torch.Tensor]:
        states = cached_token_states(model, points, texts, progress=False).float()  # (Q, K, H)
        with torch.no_grad():
            dtype = model.decoder.mask_token.weight.dtype
            tokens = model.token_projection(states.to(dtype)).float()
        sentences = sentence_encoder()(texts)
        return {
            "tokens T": tokens.reshape(len(texts), -1),
            "LLM states, mean": states.mean(dim=1),
            "LLM states, side by side": states.reshape(len(texts), -1),
            "sentence": sentences,
            "tokens T + sentence": torch.cat([tokens.reshape(len(texts), -1), sentences], 1),
        }

    grammars = []
    for k, style in enumerate(("templates", "natural")):
        items = text_fit_instructions(
            samples, pc.transfer_instructions, seed=cfg.seed + 1 + k, style=style
        )
        labels = torch.tensor([AFFORDANCES.index(a) for _, _, a in items])
        grammars.append((inputs([t for t, _, _ in items]), labels))
    rng = np.random.default_rng(args.seed)
    open_items = [
        (as_instruction(make_instruction(c, a, rng, vocabulary="open")), c, a)
        for c, affordances in CATEGORY_AFFORDANCES.items()
        for a in affordances
        for _ in range(3)
    ]
    fresh_items = [
        (fresh_instruction(c, a, rng), c, a)
        for c, affordances in CATEGORY_AFFORDANCES.items()
        for a in affordances
        for _ in range(3)
    ]
    # The same fresh words asked of categories that never carry the affordance, one per pair.
    absent_items = [
        (fresh_instruction(c, a, rng), c, a)
        for c, affordances in CATEGORY_AFFORDANCES.items()
        for a in AFFORDANCES
        if a not in affordances
    ]
    carried = torch.zeros(len(CATEGORY_AFFORDANCES), len(AFFORDANCES))
    row_of = {c: i for i, c in enumerate(CATEGORY_AFFORDANCES)}
    for s in samples:  # what the training data gives each category, as the head's table
        carried[row_of[s.category], AFFORDANCES.index(s.affordance)] = 1.0
    fresh_x = inputs([t for t, _, _ in fresh_items])
    fresh_y = torch.tensor([AFFORDANCES.index(a) for _, _, a in fresh_items])
    absent_x = inputs([t for t, _, _ in absent_items])
    present_rows = torch.tensor([row_of[c] for _, c, _ in fresh_items])
    in_table = carried[present_rows, fresh_y] > 0
    absent_rows = torch.tensor([row_of[c] for _, c, _ in absent_items])
    open_x = inputs([t for t, _, _ in open_items])
    open_y = torch.tensor([AFFORDANCES.index(a) for _, _, a in open_items])
    own = [[AFFORDANCES.index(a) for a in CATEGORY_AFFORDANCES[c]] for _, c, _ in open_items]

    print(
        f"{pc.transfer_instructions} training instructions per grammar, {len(fresh_items)} with "
        f"fresh words, {len(open_items)} with open-set names (reported only)"
    )
    print(
        f"{'input':26s} {'decay':>7s} {'transfer':>9s} {'fresh':>6s} {'separ.':>6s} "
        f"{'open p':>7s} {'top-1':>6s} {'own':>6s}"
    )
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in open_x:
        x = torch.cat([grammars[0][0][name], grammars[1][0][name]])
        y = torch.cat([grammars[0][1], grammars[1][1]])
        everyday = torch.arange(len(y)) >= len(grammars[0][1])
        for decay in pc.affordance_weight_decays:
            carry = []
            for held in (everyday, ~everyday):
                layer = torch.nn.Linear(x.shape[1], len(AFFORDANCES))
                _, _, report = fit_classifier(layer, x, y, held, pc, weight_decay=decay)
                carry.append(report["held_out_accuracy"])
            layer = torch.nn.Linear(x.shape[1], len(AFFORDANCES))
            fifth = torch.arange(len(y)) % 5 == 0
            mean, inv_std, _ = fit_classifier(layer, x, y, fifth, pc, weight_decay=decay)
            with torch.no_grad():
                p = torch.softmax(layer((open_x[name] - mean) * inv_std), dim=-1)
                fresh_logits = layer((fresh_x[name] - mean) * inv_std)
                fresh = fresh_logits.argmax(dim=1)
                # The presence a head gives each request on its named category (the category
                # known): carried affordances should score above absent ones.
                present_p = (torch.softmax(fresh_logits, -1) * carried[present_rows]).sum(1)
                present_p = present_p[in_table]  # the ood pairs are not in the table
                absent_logits = layer((absent_x[name] - mean) * inv_std)
                absent_p = (torch.softmax(absent_logits, -1) * carried[absent_rows]).sum(1)
                separation = float(
                    (present_p[:, None] > absent_p[None, :]).float().mean()
                    + 0.5 * (present_p[:, None] == absent_p[None, :]).float().mean()
                )
            fresh_top1 = float((fresh == fresh_y).float().mean())
            right = float(p[torch.arange(len(open_y)), open_y].mean())
            top1 = float((p.argmax(dim=1) == open_y).float().mean())
            own_right = float(
                np.mean(
                    [idx[int(p[i, idx].argmax())] == int(open_y[i]) for i, idx in enumerate(own)]
                )
            )
            row = {
                "transfer": round(float(np.mean(carry)), 3),
                "fresh_top1": round(fresh_top1, 3),
                "fresh_separation": round(separation, 3),
                "open_p": round(right, 3),
                "open_top1": round(top1, 3),
                "open_own": round(own_right, 3),
            }
            out.setdefault(name, {})[str(decay)] = row
            print(
                f"{name:26s} {decay:>7g} {row['transfer']:9.3f} {row['fresh_top1']:6.3f} "
                f"{row['fresh_separation']:6.3f} {row['open_p']:7.3f} "
                f"{row['open_top1']:6.3f} {row['open_own']:6.3f}",
                flush=True,
            )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
