"""Batch order and the three stages' training items."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from voxafford_core.data.affordances import AFFORDANCES
from voxafford_core.data.shapes import CATEGORIES
from voxafford_core.training.data import (
    affordance_groups,
    batch_indices,
    group_items,
    stage0_clouds,
    stage1_items,
    stage2_dataset,
    subsample,
)


def test_batches_cover_each_epoch_once_and_repeat_exactly():
    n, b = 10, 3
    drawn = np.concatenate(
        [batch_indices(n, b, s, seed=1, stage=2) for s in range(10)]
    )  # 30 = 3 epochs
    for e in range(3):
        assert sorted(drawn[e * n : (e + 1) * n]) == list(range(n))
    again = batch_indices(n, b, 4, seed=1, stage=2)
    assert np.array_equal(again, drawn[12:15])
    assert not np.array_equal(
        drawn[:10], np.concatenate([batch_indices(n, b, s, seed=2, stage=2) for s in range(4)])[:10]
    )


def test_ranks_take_disjoint_slices_of_the_global_batch():
    n = 16
    r0 = batch_indices(n, 4, 1, seed=0, stage=1, rank=0, world=2)
    r1 = batch_indices(n, 4, 1, seed=0, stage=1, rank=1, world=2)
    single = batch_indices(n, 8, 1, seed=0, stage=1)
    assert np.array_equal(np.concatenate([r0, r1]), single)
    with pytest.raises(ValueError, match="empty"):
        batch_indices(0, 4, 0, seed=0, stage=1)


def test_subsample_keeps_or_pads():
    pts = torch.zeros(5, 3)
    gen = torch.Generator().manual_seed(0)
    assert subsample(pts, 5, gen).tolist() == [0, 1, 2, 3, 4]
    down = subsample(torch.zeros(50, 3), 8, gen)
    assert len(down) == 8 and len(set(down.tolist())) == 8
    up = subsample(pts, 9, gen)
    assert len(up) == 9 and up[:5].tolist() == [0, 1, 2, 3, 4] and up.max() < 5


def test_fps_subsample_spreads_points_from_a_random_start():
    # A dense clump of 90 points and 10 far-apart ones: FPS keeps every far point, a random
    # subset of 12 keeps about one of them.
    rng = np.random.default_rng(0)
    far = np.stack([np.arange(10) * 1.0, np.zeros(10), np.zeros(10)], 1) + 5.0
    pts = torch.from_numpy(np.concatenate([rng.normal(0, 0.01, (90, 3)), far]).astype(np.float32))
    gen = torch.Generator().manual_seed(0)
    starts = set()
    for _ in range(4):
        idx = subsample(pts, 12, gen, method="fps")
        assert len(set(idx.tolist())) == 12 and set(range(90, 100)) <= set(idx.tolist())
        starts.add(int(idx[0]))
    assert len(starts) > 1  # the first point (where f_PB's own FPS starts) is random
    with pytest.raises(ValueError, match="sampling"):
        subsample(pts, 12, gen, method="grid")


def test_stage_items_from_generated_data(mini_data):
    clouds = stage0_clouds(mini_data)
    # 4 train shapes in PartNet format plus one partial view each.
    assert len(clouds) == 8
    assert {CATEGORIES[c.label] for c in clouds} == {"mug", "knife", "chair", "bottle"}
    items = stage1_items(mini_data)
    assert len(items) >= 4 * 2
    for it in items:
        assert it.target.shape == (2048,) and 0 < it.target.sum() < 2048
        assert it.instruction.endswith((".", "?"))
    groups = group_items([it.group for it in items])
    assert len(groups) == 4 and sum(len(g) for g in groups) == len(items)
    for g in groups:
        assert all(np.array_equal(items[g[0]].points, items[i].points) for i in g)
        # The parts of one shape partition its points.
        assert np.array_equal(sum(items[i].target for i in g), np.ones(2048, dtype=np.float32))
    ds = stage2_dataset(mini_data)
    agroups = affordance_groups(ds)
    assert sum(len(g) for g in agroups) == len(ds) and max(len(g) for g in agroups) > 1
    for g in agroups:
        first = ds.samples[g[0]]
        assert all(np.array_equal(first.points, ds.samples[i].points) for i in g)
        assert len({ds.samples[i].affordance for i in g}) == len(g)
    assert len(ds) > 0 and {ds[i]["affordance"] for i in range(len(ds))} <= set(AFFORDANCES)
    assert len(stage2_dataset(mini_data, include_partial=False)) < len(ds)
    with pytest.raises(FileNotFoundError, match="generate"):
        stage1_items(mini_data / "nowhere")
