"""Point operations: sampling, neighbourhoods, normalisation, voxelisation."""

from __future__ import annotations

import pytest
import torch

from voxafford_core.point_ops import (
    farthest_point_sample,
    index_points,
    knn,
    nearest_neighbor_map,
    normalize_unit_sphere,
    occupied_voxel_features,
    sample_voxel_features,
    voxel_indices,
    voxelize,
)


def test_fps_picks_distinct_spread_points():
    line = torch.linspace(0, 1, 101).view(1, -1, 1).expand(1, 101, 3).contiguous()
    idx = farthest_point_sample(line, 3)
    assert idx.shape == (1, 3)
    assert sorted(idx[0].tolist()) == [0, 50, 100]


def test_fps_more_samples_than_points_wraps():
    pts = torch.randn(2, 5, 3)
    idx = farthest_point_sample(pts, 7)
    assert idx.shape == (2, 7) and idx.max() < 5


def test_knn_matches_brute_force():
    gen = torch.Generator().manual_seed(0)
    ref, q = torch.randn(1, 50, 3, generator=gen), torch.randn(1, 7, 3, generator=gen)
    idx = knn(q, ref, 4)
    d = ((q[0, :, None] - ref[0, None]) ** 2).sum(-1)
    assert torch.equal(idx[0], d.argsort(dim=1)[:, :4])
    assert torch.equal(index_points(ref, idx)[0, 2, 0], ref[0, idx[0, 2, 0]])


def test_index_points_matches_gather_over_a_batch_with_gradients():
    gen = torch.Generator().manual_seed(0)
    values = torch.randn(3, 20, 5, generator=gen, requires_grad=True)
    idx = torch.randint(0, 20, (3, 7, 4), generator=gen)
    out = index_points(values, idx)
    expected = torch.stack([values[b][idx[b]] for b in range(3)])
    assert out.shape == (3, 7, 4, 5) and torch.equal(out, expected)
    out.sum().backward()
    counts = torch.zeros(3, 20)
    for b in range(3):
        counts[b].index_add_(0, idx[b].reshape(-1), torch.ones(idx[b].numel()))
    assert torch.equal(values.grad, counts.unsqueeze(-1).expand(-1, -1, 5))


def test_normalize_unit_sphere_inverts():
    pts = torch.randn(2, 100, 3) * 3 + 5
    out, centre, scale = normalize_unit_sphere(pts)
    assert torch.allclose(out.norm(dim=-1).amax(dim=1), torch.ones(2))
    assert torch.allclose(out.mean(dim=1), torch.zeros(2, 3), atol=1e-5)
    assert torch.allclose(out * scale + centre, pts, atol=1e-5)


def test_voxelize_occupancy_and_indices():
    pts = torch.tensor(
        [[[-0.5, -0.5, -0.5], [0.49, 0.0, 0.0], [0.49, 0.0, 0.001], [0.7, 0.0, 0.0]]]
    )
    grid = voxelize(pts, 64)
    assert grid.shape == (1, 1, 64, 64, 64)
    # Two points share a cell and one outside is clamped onto the same border cell: 2 occupied.
    assert int(grid.sum()) == 2
    assert grid[0, 0, 0, 0, 0] == 1 and grid[0, 0, 63, 32, 32] == 1
    assert voxel_indices(pts, 64)[0, 1].tolist() == [63, 32, 32]


def test_occupied_voxel_features_gathers_occupied_cells():
    pts = torch.tensor([[[0.1, 0.2, -0.3], [-0.4, 0.0, 0.25]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    occ = voxelize(pts, 64)
    feats = torch.arange(2 * 2 * 16**3, dtype=torch.float32).view(2, 2, 16, 16, 16)
    f, centres, valid = occupied_voxel_features(feats, occ)
    assert f.shape == (2, 2, 2) and valid.tolist() == [[True, True], [True, False]]
    ijk = voxel_indices(pts[0], 16)
    for c in range(2):
        i, j, k = ijk[c].tolist()
        row = (centres[0] - ((ijk[c].float() + 0.5) / 16 - 0.5)).abs().sum(-1).argmin()
        assert torch.equal(f[0, row], feats[0, :, i, j, k])


def test_occupied_voxel_features_read_channels_last_grids_exactly():
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(2, 300, 3, generator=gen) - 0.5
    occ = voxelize(pts, 64)
    for res in (64, 32, 16):
        feats = torch.randn(2, 8, res, res, res, generator=gen)
        last = feats.contiguous(memory_format=torch.channels_last_3d)
        assert not last.is_contiguous()
        got, ref = occupied_voxel_features(last, occ), occupied_voxel_features(feats, occ)
        for a, b in zip(got, ref):
            assert torch.equal(a, b)
        assert got[0].shape[1] > 100


def test_sample_voxel_features_at_cell_centres_is_exact():
    feats = torch.randn(1, 3, 8, 8, 8)
    ijk = torch.tensor([[1, 2, 3], [7, 0, 5]])
    centres = ((ijk.float() + 0.5) / 8 - 0.5).unsqueeze(0)
    out = sample_voxel_features(feats, centres)
    for n, (i, j, k) in enumerate(ijk.tolist()):
        assert torch.allclose(out[0, n], feats[0, :, i, j, k], atol=1e-5)


def test_nearest_neighbor_map():
    ref = torch.tensor([[0.0, 0, 0], [1.0, 0, 0]])
    q = torch.tensor([[0.2, 0, 0], [0.9, 0.1, 0], [2.0, 0, 0]])
    assert nearest_neighbor_map(q, ref, chunk=2).tolist() == [0, 1, 1]


def _fps_torch_reference(points, k, start=0):
    bsz, n, _ = points.shape
    pts = points.float()
    idx = torch.empty(bsz, k, dtype=torch.long)
    dist = torch.full((bsz, n), float("inf"))
    far = torch.full((bsz,), start, dtype=torch.long)
    rows = torch.arange(bsz)
    for i in range(k):
        idx[:, i] = far
        dist = torch.minimum(dist, ((pts - pts[rows, far].unsqueeze(1)) ** 2).sum(-1))
        far = dist.argmax(-1)
    return idx


@pytest.mark.parametrize(("n", "k", "start"), [(2048, 1024, 0), (300, 16, 7), (1000, 999, 3)])
def test_cpu_farthest_point_sampling_matches_the_torch_loop_exactly(n, k, start):
    pts = torch.randn(2, n, 3, generator=torch.Generator().manual_seed(n)) * 0.4
    got = farthest_point_sample(pts.requires_grad_(), k, start=start)
    assert got.dtype == torch.long and got.shape == (2, k)
    assert torch.equal(got, _fps_torch_reference(pts.detach(), k, start))
    assert all(len(set(row.tolist())) == k for row in got)
