"""A torch ``Dataset`` of (points, instruction, answer, target mask) for affordance training.

Closed set (training): instructions use the canonical affordance names (a sample's own
instruction is kept when it has one). Open set (evaluation, on held-out shapes generated with
a seed never used for training): instructions are rebuilt with OpenAD's open-vocabulary
names, so no query word was seen in training.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from voxafford_core.config import check_choice, check_range, param
from voxafford_core.data.affordances import OPENAD_CLASSES, OPENAD_OPEN_NAMES
from voxafford_core.data.instructions import make_answer, make_instruction
from voxafford_core.data.readers import AffordanceSample

__all__ = ["AffordanceDataset", "AffordanceDatasetConfig", "collate_affordance"]

_OPEN_TO_CLOSED = dict(zip(OPENAD_OPEN_NAMES, OPENAD_CLASSES))


@dataclass
class AffordanceDatasetConfig:
    """How samples become training or evaluation items."""

    vocabulary: str = param("closed", description="'closed' (canonical names) or 'open' (OpenAD)")
    threshold: float = param(0.5, description="soft score at or above which a point is positive")
    seed: int = param(0, description="seed of the instruction template choice")
    keep_instructions: bool = param(
        True, description="keep a sample's own instruction in the closed set"
    )

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_choice(name, "vocabulary", self.vocabulary, ("closed", "open"))
        check_range(name, "threshold", self.threshold, 0.0, 1.0)


class AffordanceDataset(Dataset):
    """Items: ``{"points": (N, 3) float32, "instruction": str, "answer": str,
    "target": (N,) float32 0/1, "scores": (N,) float32, "shape_id", "category", "affordance"}``.

    The instruction of item ``i`` is fixed by ``(config.seed, i)``, so epochs and runs agree.
    """

    def __init__(
        self, samples: Sequence[AffordanceSample], config: AffordanceDatasetConfig | None = None
    ):
        if len(samples) == 0:
            raise ValueError("AffordanceDataset needs at least one sample; the reader found none")
        self.samples = list(samples)
        self.config = config or AffordanceDatasetConfig()

    def __len__(self) -> int:
        return len(self.samples)

    def instruction(self, index: int) -> str:
        s = self.samples[index]
        if self.config.vocabulary == "closed" and self.config.keep_instructions and s.instruction:
            return s.instruction
        affordance = _OPEN_TO_CLOSED.get(s.affordance, s.affordance)
        rng = np.random.default_rng([self.config.seed, index])
        return make_instruction(s.category, affordance, rng, vocabulary=self.config.vocabulary)

    def __getitem__(self, index: int) -> dict:
        s = self.samples[index]
        affordance = _OPEN_TO_CLOSED.get(s.affordance, s.affordance)
        scores = torch.from_numpy(np.asarray(s.scores, dtype=np.float32))
        return {
            "points": torch.from_numpy(np.asarray(s.points, dtype=np.float32)),
            "instruction": self.instruction(index),
            "answer": s.answer or make_answer(s.category, affordance),
            "target": (scores >= self.config.threshold).float(),
            "scores": scores,
            "shape_id": s.shape_id,
            "category": s.category,
            "affordance": affordance,
        }


def collate_affordance(items: Sequence[dict]) -> dict:
    """Stack tensors ``(B, N, 3)`` / ``(B, N)``; strings become lists."""
    out: dict = {}
    for key in items[0]:
        values = [it[key] for it in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else values
    return out
