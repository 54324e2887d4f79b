"""Training data of the three stages, read from a generated (or real) data root.

- stage 0: point clouds with their category (PartNet-format full shapes, plus the partial views
  of the AffordanceNet-format files) for occupancy reconstruction and category classification;
- stage 1: part segmentation, one item per (shape, part present): a part query and its mask;
- stage 2: affordance items of :class:`~voxafford_core.data.datasets.AffordanceDataset`
  (closed vocabulary, canonical affordance names), full shapes and optionally partial views,
  phrased with the legacy templates or the natural-language grammar (``instructions``), and
  optionally without the out-of-distribution pairs (``OOD_PAIRS``), which evaluation keeps.

Batches are drawn by :func:`batch_indices`, a pure function of ``(seed, stage, step, rank)``,
so a resumed run sees exactly the batches it would have seen without stopping.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from voxafford_core.data.affordances import AFFORDANCES, OOD_PAIRS
from voxafford_core.data.datasets import AffordanceDataset, AffordanceDatasetConfig
from voxafford_core.data.instructions import (
    INSTRUCTION_STYLES,
    as_instruction,
    object_phrase,
    training_instruction,
)
from voxafford_core.data.readers import AffordanceSample, read_affordancenet, read_partnet
from voxafford_core.data.shapes import CATEGORIES
from voxafford_core.point_ops import farthest_point_sample
from voxafford_core.training.config import SAMPLINGS

PART_TEMPLATES: tuple[str, ...] = (
    "segment the {part} of the {object}.",
    "where is the {part} of this {object}?",
    "find the {part} of the {object}.",
    "highlight the {object}'s {part}.",
)


@dataclass
class Cloud:
    """A point cloud ``points (N, 3)`` float32 of category index ``label`` into CATEGORIES."""

    points: np.ndarray
    label: int


@dataclass
class SegItem:
    """A text query and its binary mask ``target (N,)`` over ``points (N, 3)``; items of one
    shape share ``group``."""

    points: np.ndarray
    instruction: str
    target: np.ndarray
    group: int = 0
    part: str = ""


def _require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise FileNotFoundError(
            f"{path} does not exist; {what} (generate data with "
            "`python -m voxafford_core.data.generate --out DIR --seed 1`)"
        )
    return path


def stage0_clouds(data_dir: str | Path, *, include_partial: bool = True) -> list[Cloud]:
    """Training clouds with category labels for the encoders' pretraining."""
    root = Path(data_dir)
    out = [
        Cloud(s.points, CATEGORIES.index(s.category))
        for s in read_partnet(_require_dir(root / "partnet", "stage 0 needs partnet/"), "train")
    ]
    if include_partial and (root / "affordancenet" / "partial_train_data.pkl").is_file():
        seen: set[tuple[str, str]] = set()
        for s in read_affordancenet(root / "affordancenet", "train", "partial"):
            if (s.shape_id, s.view) not in seen:
                seen.add((s.shape_id, s.view))
                out.append(Cloud(s.points, CATEGORIES.index(s.category)))
    return out


def stage1_items(data_dir: str | Path, seed: int = 0) -> list[SegItem]:
    """One part-segmentation item per (shape, part present) of the PartNet-format train split."""
    root = Path(data_dir)
    items = []
    for i, s in enumerate(
        read_partnet(_require_dir(root / "partnet", "stage 1 needs partnet/"), "train")
    ):
        rng = np.random.default_rng([seed, i])
        for pid in np.unique(s.part_ids):
            name = s.part_names[int(pid)] if s.part_names else f"part {int(pid)}"
            template = PART_TEMPLATES[int(rng.integers(len(PART_TEMPLATES)))]
            text = template.format(part=name.replace("_", " "), object=object_phrase(s.category))
            mask = (s.part_ids == pid).astype(np.float32)
            items.append(SegItem(s.points, text, mask, i, f"{s.category}/{name}"))
    return items


class StyledAffordanceDataset(AffordanceDataset):
    """:class:`AffordanceDataset` whose instructions come in one of
    :data:`~voxafford_core.data.instructions.INSTRUCTION_STYLES`; item ``i``'s instruction is
    fixed by ``(config.seed, i)`` as in the base class. Natural instructions are put in the
    form the predictor gives every query (:func:`as_instruction`: first letter upper-case, an
    end mark), keeping their other casing, typos and wording."""

    def __init__(
        self,
        samples: Sequence[AffordanceSample],
        config: AffordanceDatasetConfig | None = None,
        *,
        style: str = "templates",
    ):
        if style not in INSTRUCTION_STYLES:
            raise ValueError(f"instructions must be one of {INSTRUCTION_STYLES}, got {style!r}")
        super().__init__(samples, config)
        self.style = style

    def instruction(self, index: int) -> str:
        s = self.samples[index]
        if self.style == "templates" or (self.config.keep_instructions and s.instruction):
            return super().instruction(index)
        rng = np.random.default_rng([self.config.seed, index])
        if self.style == "mixed" and rng.random() < 0.5:
            return super().instruction(index)  # the templates, as that style draws them
        style = "natural" if self.style == "mixed" else self.style
        return as_instruction(training_instruction(s.category, s.affordance, rng, style))


def stage2_dataset(
    data_dir: str | Path,
    *,
    include_partial: bool = True,
    seed: int = 0,
    instructions: str = "templates",
    hold_out: Collection[tuple[str, str]] = (),
) -> StyledAffordanceDataset:
    """Closed-vocabulary affordance training items (canonical names only).

    ``instructions``: ``"templates"``, ``"natural"`` or ``"mixed"`` (see
    :func:`training_instruction`).
    ``hold_out``: (category, affordance) pairs left out of the items, e.g.
    :data:`~voxafford_core.data.affordances.OOD_PAIRS`.
    """
    root = _require_dir(Path(data_dir) / "affordancenet", "stage 2 needs affordancenet/")
    samples = read_affordancenet(root, "train", "full")
    if include_partial and (root / "partial_train_data.pkl").is_file():
        samples += read_affordancenet(root, "train", "partial")
    unknown = sorted({s.affordance for s in samples} - set(AFFORDANCES))
    if unknown:
        raise ValueError(
            f"{root}: affordances {unknown} are not in the closed set {list(AFFORDANCES)}"
        )
    held = {tuple(p) for p in hold_out}
    samples = [s for s in samples if (s.category, s.affordance) not in held]
    config = AffordanceDatasetConfig(vocabulary="closed", seed=seed)
    return StyledAffordanceDataset(samples, config, style=instructions)


def stage2_hold_out(hold_out_ood: bool) -> tuple[tuple[str, str], ...]:
    """The pairs stage 2 leaves out: :data:`OOD_PAIRS` with ``hold_out_ood``, else none."""
    return OOD_PAIRS if hold_out_ood else ()


def group_items(keys: Sequence) -> list[np.ndarray]:
    """Indices of the items that share a key (one shape, one view), in first-seen order."""
    groups: dict = {}
    for i, k in enumerate(keys):
        groups.setdefault(k, []).append(i)
    return [np.asarray(v, dtype=np.int64) for v in groups.values()]


def affordance_groups(dataset: AffordanceDataset) -> list[np.ndarray]:
    """The items of each (shape, view) of ``dataset``: every affordance of one point cloud."""
    return group_items([(s.source, s.shape_id, s.view) for s in dataset.samples])


def batch_indices(
    num_items: int,
    batch_size: int,
    step: int,
    *,
    seed: int,
    stage: int,
    rank: int = 0,
    world: int = 1,
) -> np.ndarray:
    """Indices of this process's batch at ``step``: a fresh permutation per epoch, shared by
    all processes, each taking its own contiguous slice of the global batch."""
    if num_items < 1:
        raise ValueError("cannot draw batches from an empty data set")
    start = (step * world + rank) * batch_size
    positions = np.arange(start, start + batch_size)
    epochs, offsets = positions // num_items, positions % num_items
    out = np.empty(batch_size, dtype=np.int64)
    for e in np.unique(epochs):
        perm = np.random.default_rng([seed, stage, int(e)]).permutation(num_items)
        sel = epochs == e
        out[sel] = perm[offsets[sel]]
    return out


def subsample(
    points: torch.Tensor, num: int, generator: torch.Generator, *, method: str = "random"
) -> torch.Tensor:
    """Indices ``(num,)`` of a subset of ``points (N, 3)`` (all when N <= num, padded with
    repeats when N < num).

    ``method='random'``: a uniformly random subset. ``'fps'``: farthest-point sampling from a
    random first point, in FPS order: what the predictor feeds the model at inference (from
    point 0), so training sees the same even density and point order.
    """
    if method not in SAMPLINGS:
        raise ValueError(f"sampling method must be one of {SAMPLINGS}, got {method!r}")
    n = points.shape[0]
    if n == num:
        return torch.arange(n)
    if n > num:
        if method == "fps":
            start = int(torch.randint(0, n, (1,), generator=generator))
            return farthest_point_sample(points.unsqueeze(0), num, start=start)[0]
        return torch.randperm(n, generator=generator)[:num]
    extra = torch.randint(0, n, (num - n,), generator=generator)
    return torch.cat([torch.arange(n), extra])
