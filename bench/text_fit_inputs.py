"""What the token projection should read: the LLM's states alone, or a sentence embedding too?

Before stage 2 the recipe fits the token projection (the MLP from the LLM's ``<AFF_j>`` states
to the affordance tokens T) on 8000 training instructions, text only, so that each
instruction's prompt ``mean_j T_j`` starts at the stage-1 prompt of the parts its affordance
lives on (``stage2.text_fit_instructions``;
:func:`voxafford_core.training.fits.fit_token_projection`).
Which parts an unseen word points at is most of what the masks miss on open-set names
(docs/results.md, "Training findings"), and the presence head's affordance classifier reads
unseen words better from the request's all-MiniLM-L6-v2 sentence embedding than from T
(``make bench-presence_inputs``). This fits the same objective (relative squared error of the
prompt to its target, AdamW, cosine schedule, the recipe's steps and batch) on the same
instructions and targets with three inputs:

- ``llm``: the recipe's projection of the LLM's states;
- ``llm + sentence``: the same, plus a linear map of the standardised sentence embedding
  added to every token (T_j = MLP(h_j) + W e);
- ``sentence``: an MLP of the sentence embedding alone, the same for every token.

Each is judged by the share of instructions whose prompt (after the stage-1 LayerNorm) is
nearest its own target among its category's targets, the recipe's text-fit accuracy, and the
mean squared distance to it:

- ``grammar``: other draws of the training grammar (the templates' and the everyday words);
- ``fresh``: words neither the training grammar nor any held-out set uses
  (``bench/fresh_affordance_words.json``), three instructions per (category, affordance) pair:
  what an input is chosen by;
- reported only, never used to choose: OpenAD's open-set names, three per pair.

    make bench-text_fit_inputs [BENCH_ARGS="--part-prompts FILE --data DIR"]

Needs the training data and a stage-1 part-prompt file of ``make train``
(``runs/reproduce/data/train``, ``runs/reproduce/s1b/stage1/part_prompts.safetensors``). About
5 min on 2 cores with the 8000 instructions' LLM states cached in
``$VOXAFFORD_CACHE/token_states``. Prints a table, then as its last line one JSON object
``{input: {set: {"nearest", "distance"}}}``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from presence_inputs import CONFIG, fresh_instruction
from torch import nn
from torch.nn import functional as F

from voxafford_core.checkpoint import load_checkpoint
from voxafford_core.data.affordances import CATEGORY_AFFORDANCES
from voxafford_core.data.instructions import as_instruction, make_instruction
from voxafford_core.modeling.common import MLP
from voxafford_core.modeling.sentence_encoder import SENTENCE_DIM, sentence_encoder
from voxafford_core.modeling.voxafford import TokenProjection
from voxafford_core.predictor import DEFAULT_CHECKPOINT
from voxafford_core.training import fits
from voxafford_core.training.config import load_config
from voxafford_core.training.train import (
    PART_PROMPTS_FILE,
    _StageData,
    cached_token_states,
    load_part_prompts,
    text_fit_instructions,
    text_fit_targets,
)

INPUTS = ("llm", "llm + sentence", "sentence")


class Projection(nn.Module):
    """T ``(Q, K, D)`` from the LLM's states ``(Q, K, H)`` and/or a sentence embedding
    ``(Q, S)``, as ``kind`` (:data:`INPUTS`) says."""

    def __init__(self, kind: str, hidden: int, dim: int, k: int) -> None:
        super().__init__()
        self.kind, self.k = kind, k
        self.llm = TokenProjection(hidden=hidden, dim=dim) if kind != "sentence" else None
        if kind == "llm + sentence":
            self.sentence = nn.Linear(SENTENCE_DIM, dim)
            nn.init.zeros_(self.sentence.weight)  # starts as the recipe's projection
            nn.init.zeros_(self.sentence.bias)
        elif kind == "sentence":
            self.sentence = MLP(in_dim=SENTENCE_DIM, hidden_dim=hidden, out_dim=dim)
        self.register_buffer("s_mean", torch.zeros(SENTENCE_DIM))
        self.register_buffer("s_inv_std", torch.ones(SENTENCE_DIM))

    def calibrate(self, states: torch.Tensor, sentences: torch.Tensor) -> None:
        if self.llm is not None:
            self.llm.calibrate(states)
        self.s_mean.copy_(sentences.mean(0))
        self.s_inv_std.copy_(1.0 / (sentences.std(0) + 1e-6))

    def forward(self, states: torch.Tensor, sentences: torch.Tensor) -> torch.Tensor:
        e = (sentences - self.s_mean) * self.s_inv_std
        if self.kind == "sentence":
            return self.sentence(e)[:, None].expand(-1, self.k, -1)
        tokens = self.llm(states)
        if self.kind == "llm + sentence":
            tokens = tokens + self.sentence(e)[:, None]
        return tokens


@torch.no_grad()
def judge(projection, states, sentences, target_index, targets, group_of, norm) -> dict:
    """The share of instructions whose normalised prompt is nearest their own target among
    their category's (the recipe's text-fit accuracy), and the mean squared distance to it."""
    prompts = F.layer_norm(projection(states, sentences).mean(dim=1), (targets.shape[1],), *norm)
    table = F.layer_norm(targets, (targets.shape[1],), *norm)
    nearest = fits.nearest_own_target(prompts, target_index, table, group_of).float().mean()
    own = (prompts - table[target_index]).pow(2).mean()
    return {"nearest": round(float(nearest), 3), "distance": round(float(own), 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT), help="its LLM is read")
    parser.add_argument(
        "--data",
        default="runs/reproduce/data/train",
        help="the training data (default: where make train writes it)",
    )
    parser.add_argument(
        "--part-prompts",
        default=f"runs/reproduce/s1b/stage1/{PART_PROMPTS_FILE}",
        help="stage 1's part prompts, the targets (default: make train's continued stage 1)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=7, help="seed of the fresh and open-set sets")
    args = parser.parse_args(argv)
    for path, what in ((args.data, "training data"), (args.part_prompts, "part prompts")):
        if not Path(path).exists():
            raise SystemExit(f"no {what} at {path}: run `make train` first, or give its path")
    torch.set_num_threads(args.threads)
    cfg = load_config(CONFIG, [f"data_dir={args.data}"])
    sc = cfg.stage2
    model = load_checkpoint(args.checkpoint).eval()
    data = _StageData(cfg, 2, model.config.num_points)
    samples = data.dataset.samples
    points = data.draw([0], torch.Generator().manual_seed(cfg.seed))[0]
    part_prompts = load_part_prompts(args.part_prompts)
    norm = (part_prompts.norm_weight.float(), part_prompts.norm_bias.float())

    def features(items):
        items, index, targets, group_of = text_fit_targets(items, part_prompts)
        texts = [t for t, _, _ in items]
        states = cached_token_states(model, points, texts, progress=False).float()
        return states, sentence_encoder()(texts).float(), index, targets.float(), group_of

    train_items = text_fit_instructions(
        samples,
        sc.text_fit_instructions,
        seed=cfg.seed,
        style=cfg.instructions,
        told_fraction=sc.told_fraction,
    )
    train = features(train_items)
    rng = np.random.default_rng(args.seed)
    pairs = [(c, a) for c, affs in CATEGORY_AFFORDANCES.items() for a in affs]
    sets = {
        "grammar": features(
            text_fit_instructions(samples, 2000, seed=cfg.seed + 11, style=cfg.instructions)
        ),
        "fresh": features(
            [(fresh_instruction(c, a, rng), c, a) for c, a in pairs for _ in range(3)]
        ),
        "open (reported only)": features(
            [
                (as_instruction(make_instruction(c, a, rng, vocabulary="open")), c, a)
                for c, a in pairs
                for _ in range(3)
            ]
        ),
    }
    print(
        f"{len(train[0])} training instructions ({len(train[3])} targets, "
        f"{sc.text_fit_steps} steps); "
        + ", ".join(f"{name} {len(s[0])}" for name, s in sets.items())
    )
    print(f"{'input':16s} " + " ".join(f"{name:>28s}" for name in ("training", *sets)))
    out: dict[str, dict[str, dict[str, float]]] = {}
    hidden, k = train[0].shape[2], train[0].shape[1]
    dim = train[3].shape[1]
    states, sentences, index, targets = train[:4]
    for kind in INPUTS:
        torch.manual_seed(cfg.model_seed)
        projection = Projection(kind, hidden, dim, k)
        projection.calibrate(states, sentences)
        fits.train_prompt_projection(
            lambda rows, p=projection: p(states[rows], sentences[rows]).mean(dim=1),
            list(projection.parameters()),
            index,
            targets,
            steps=sc.text_fit_steps,
            seed=cfg.seed,
        )
        row = {"training": judge(projection, *train, norm)}
        for name, s in sets.items():  # each set's own targets, over the pairs it asks
            row[name] = judge(projection, *s, norm)
        out[kind] = row
        cells = [f"{v['nearest']:.3f} nearest, {v['distance']:.3f} dist" for v in row.values()]
        print(f"{kind:16s} " + " ".join(f"{c:>28s}" for c in cells), flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
