"""How well do SmolLM2's affordance-token states carry open-set names, layer by layer?

A linear probe, no trained weights needed: the ``small`` preset's LLM (all 30 layers, LoRA at
its zero start) reads templated instructions; at every layer the mean of the K affordance-token
states is standardised and a ridge regression onto the affordance (one-hot) is fitted on
closed-set instructions (training vocabulary, part names allowed). It is then asked to name the
affordance of held-out instructions, among the affordances the object has, once with the
closed-set words and once with OpenAD's open-set names (``grab``, ``accommodate``, ...).
Closed-set accuracy is near 1 at every layer; the open-set accuracy says how far the states of
unseen words land near their training synonyms, which the prompt head relies on.

    PYTHONPATH=. python bench/open_vocab_probe.py [--per-affordance 24] [--ridge 0.1]

Prints a table per layer, then as the last line one JSON object
``{"layers": L, "open_accuracy": [...], "closed_accuracy": [...]}``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from voxafford_core.build import build_voxafford
from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES
from voxafford_core.data.instructions import make_instruction
from voxafford_core.training.fits import ridge_regression


@torch.no_grad()
def token_states(lm, texts: list[str], batch: int = 32) -> torch.Tensor:
    """Mean affordance-token state of each text at every layer: ``(layers, len(texts), H)``."""
    out = []
    pre_ids = torch.tensor(lm.encode(lm.config.preamble)).unsqueeze(0)
    for s in range(0, len(texts), batch):
        chunk = texts[s : s + batch]
        suffix = lm.suffix_batch(chunk, truncate_after_aff=True)
        pre = lm.embed(pre_ids).expand(len(chunk), -1, -1)
        embeds = torch.cat([pre, lm.embed(suffix.ids)], dim=1)
        mask = torch.cat([torch.ones(pre.shape[:2], dtype=torch.long), suffix.mask], dim=1)
        hidden = lm.backbone(inputs_embeds=embeds, attention_mask=mask, output_hidden_states=True)
        layers = torch.stack(hidden.hidden_states[1:])[:, :, pre.shape[1] :]  # (L, B, T, H)
        pos = suffix.aff_positions  # (B, K)
        rows = torch.arange(len(chunk)).unsqueeze(1)
        out.append(layers[:, rows, pos].mean(dim=2).float())  # (L, B, H)
    return torch.cat(out, dim=1)


def probe_accuracy(
    train_x: torch.Tensor,
    train_y: np.ndarray,
    test_x: torch.Tensor,
    test_items: list[tuple[str, str]],
    ridge: float,
) -> float:
    """Fraction of ``test_items`` (category, affordance) whose probe answer is right."""
    mean, std = train_x.mean(0), train_x.std(0) + 1e-3
    onehot = torch.zeros(len(train_y), len(AFFORDANCES), dtype=torch.float64)
    onehot[torch.arange(len(train_y)), torch.as_tensor(train_y)] = 1.0
    # The same regression as the prompt head's fit (training.fits.fit_prompt_head).
    weight, bias = ridge_regression((train_x - mean) / std, onehot, ridge)
    scores = (((test_x - mean) / std).double() @ weight.T + bias).numpy()
    right = 0
    for row, (category, affordance) in zip(scores, test_items):
        allowed = [AFFORDANCES.index(a) for a in CATEGORY_AFFORDANCES[category]]
        right += allowed[int(np.argmax(row[allowed]))] == AFFORDANCES.index(affordance)
    return right / len(test_items)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-affordance", type=int, default=24, help="training texts per pair")
    parser.add_argument("--held-out", type=int, default=6, help="test texts per pair and split")
    parser.add_argument("--ridge", type=float, default=0.1, help="relative ridge of the probe")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    lm = build_voxafford("small", language_model={"max_layers": 0}).language_model.eval()
    rng = np.random.default_rng(args.seed)
    train, closed, open_ = [], [], []
    for category, table in CATEGORY_AFFORDANCES.items():
        for aff in table:
            train += [(category, aff, make_instruction(category, aff, rng))
                      for _ in range(args.per_affordance)]  # fmt: skip
            for _ in range(args.held_out):
                closed_text = make_instruction(category, aff, rng, allow_part=False)
                open_text = make_instruction(category, aff, rng, vocabulary="open")
                closed.append((category, aff, closed_text))
                open_.append((category, aff, open_text))
    states = {
        name: token_states(lm, [t for _, _, t in items])
        for name, items in (("train", train), ("closed", closed), ("open", open_))
    }
    labels = np.array([AFFORDANCES.index(a) for _, a, _ in train])
    n_layers = states["train"].shape[0]
    print(f"{len(train)} training texts, {len(open_)} held-out texts per split; ridge {args.ridge}")
    print(f"{'layer':>5s} {'closed':>8s} {'open-set':>9s}")
    acc = {"closed": [], "open": []}
    for layer in range(n_layers):
        for split, items in (("closed", closed), ("open", open_)):
            acc[split].append(
                probe_accuracy(
                    states["train"][layer],
                    labels,
                    states[split][layer],
                    [(c, a) for c, a, _ in items],
                    args.ridge,
                )
            )
        print(f"{layer + 1:5d} {acc['closed'][-1]:8.2f} {acc['open'][-1]:9.2f}", flush=True)
    print(
        json.dumps(
            {
                "layers": n_layers,
                "open_accuracy": [round(a, 3) for a in acc["open"]],
                "closed_accuracy": [round(a, 3) for a in acc["closed"]],
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
