"""Point-cloud operations in pure torch: sampling, neighbourhoods, normalisation, voxelisation.

Everything here is batched over a leading ``B`` axis and differentiable where it makes sense,
so the same code serves training and inference on CPU or GPU.
"""

from __future__ import annotations

import numpy as np
import torch


def farthest_point_sample(
    points: torch.Tensor, num_samples: int, *, start: int = 0
) -> torch.Tensor:
    """Indices of ``num_samples`` farthest-point-sampled points.

    Args:
        points: ``(B, N, 3)`` coordinates.
        num_samples: how many to keep; may exceed ``N`` (indices then repeat).
        start: index of the first sample, fixed so that results are deterministic.

    Returns:
        ``(B, S)`` long indices into ``N``.
    """
    if points.dim() != 3:
        raise ValueError(f"points must be (B, N, 3), got shape {tuple(points.shape)}")
    bsz, n, _ = points.shape
    if num_samples >= n:
        # More samples than points: take all, then wrap around, so shapes stay static.
        idx = torch.arange(num_samples, device=points.device) % n
        return idx.unsqueeze(0).expand(bsz, -1).contiguous()
    if points.device.type == "cpu":
        return torch.from_numpy(_farthest_point_sample_numpy(points, num_samples, start))
    pts = points.detach().float()
    idx = torch.empty(bsz, num_samples, dtype=torch.long, device=points.device)
    dist = torch.full((bsz, n), float("inf"), device=points.device)
    farthest = torch.full((bsz,), start, dtype=torch.long, device=points.device)
    batch = torch.arange(bsz, device=points.device)
    for i in range(num_samples):
        idx[:, i] = farthest
        centroid = pts[batch, farthest].unsqueeze(1)
        dist = torch.minimum(dist, ((pts - centroid) ** 2).sum(-1))
        farthest = dist.argmax(-1)
    return idx


def _farthest_point_sample_numpy(points: torch.Tensor, num_samples: int, start: int) -> np.ndarray:
    """The same loop in NumPy: on a CPU each step is a few microseconds instead of the tens
    that a handful of small torch calls cost (2048 -> 1024 points: ~20 ms here, not 90)."""
    pts = points.detach().float().numpy()
    bsz, n, _ = pts.shape
    idx = np.empty((bsz, num_samples), dtype=np.int64)
    for b in range(bsz):
        x, y, z = (np.ascontiguousarray(pts[b, :, k]) for k in range(3))
        dist = np.full(n, np.inf, dtype=np.float32)
        d, t = np.empty_like(dist), np.empty_like(dist)
        farthest = start
        for i in range(num_samples):
            idx[b, i] = farthest
            # (dx^2 + dy^2) + dz^2, summed in the same order as the torch loop.
            np.subtract(x, x[farthest], out=d)
            np.multiply(d, d, out=d)
            np.subtract(y, y[farthest], out=t)
            np.multiply(t, t, out=t)
            np.add(d, t, out=d)
            np.subtract(z, z[farthest], out=t)
            np.multiply(t, t, out=t)
            np.add(d, t, out=d)
            np.minimum(dist, d, out=dist)
            farthest = int(dist.argmax())
    return idx


def index_points(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather rows of ``values`` ``(B, N, C)`` at ``idx`` ``(B, ...)`` -> ``(B, ..., C)``.

    Whole rows are copied (``index_select`` over the flattened batch), several times faster on
    a CPU than ``gather``'s element-wise copy with an expanded index; the values are the same.
    """
    bsz, n, chans = values.shape
    flat = idx.reshape(bsz, -1)
    if bsz > 1:
        flat = flat + torch.arange(bsz, device=idx.device).unsqueeze(1) * n
    out = values.reshape(bsz * n, chans).index_select(0, flat.reshape(-1))
    return out.reshape(*idx.shape, chans)


def knn(query: torch.Tensor, reference: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the ``k`` nearest ``reference`` points of each ``query`` point.

    Args:
        query: ``(B, M, 3)``.
        reference: ``(B, N, 3)``.
        k: neighbours per query; clipped to ``N``.

    Returns:
        ``(B, M, k)`` long indices into ``N``, nearest first.
    """
    k = min(k, reference.shape[1])
    dist = torch.cdist(query.float(), reference.float())
    return dist.topk(k, dim=-1, largest=False, sorted=True).indices


def normalize_unit_sphere(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Centre points on their centroid and scale them into the unit sphere.

    Args:
        points: ``(B, N, 3)``.

    Returns:
        ``(normalised (B, N, 3), centre (B, 1, 3), scale (B, 1, 1))`` with
        ``points == normalised * scale + centre``.
    """
    centre = points.mean(dim=1, keepdim=True)
    shifted = points - centre
    scale = shifted.norm(dim=-1).amax(dim=1).clamp_min(1e-9).view(-1, 1, 1)
    return shifted / scale, centre, scale


def voxel_indices(points: torch.Tensor, resolution: int) -> torch.Tensor:
    """Integer voxel coordinates ``(B, N, 3)`` of points in ``[-0.5, 0.5]^3`` on an ``R^3`` grid.

    Voxel size is ``1 / resolution`` as in ShapeLLM-Omni; points outside the cube are clamped.
    """
    ijk = torch.floor((points + 0.5) * resolution).long()
    return ijk.clamp_(0, resolution - 1)


def voxelize(points: torch.Tensor, resolution: int = 64) -> torch.Tensor:
    """Binary occupancy grid of points in ``[-0.5, 0.5]^3``.

    Args:
        points: ``(B, N, 3)``.
        resolution: grid side ``R``.

    Returns:
        ``(B, 1, R, R, R)`` float occupancy indexed ``[x, y, z]``.
    """
    bsz = points.shape[0]
    ijk = voxel_indices(points, resolution)
    flat = (ijk[..., 0] * resolution + ijk[..., 1]) * resolution + ijk[..., 2]
    grid = torch.zeros(bsz, resolution**3, dtype=points.dtype, device=points.device)
    grid.scatter_(1, flat, 1.0)
    return grid.view(bsz, 1, resolution, resolution, resolution)


def occupied_voxel_features(
    features: torch.Tensor, occupancy: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Features and centres of the occupied cells of a grid, padded over the batch.

    Args:
        features: ``(B, C, R, R, R)`` voxel features (any memory format; channels-last is read
            without a copy).
        occupancy: ``(B, 1, R0, R0, R0)`` occupancy at a finer (or equal) resolution ``R0``;
            a coarse cell is occupied when any of its fine cells is.

    Returns:
        ``(feats (B, M, C), centres (B, M, 3) in [-0.5, 0.5], valid (B, M) bool)`` where
        ``M`` is the largest number of occupied cells over the batch.
    """
    bsz, chans, res = features.shape[0], features.shape[1], features.shape[-1]
    occ = occupancy
    if occ.shape[-1] != res:
        occ = torch.nn.functional.max_pool3d(occ.float(), occ.shape[-1] // res)
    mask = occ.reshape(bsz, -1) > 0
    cells = [m.nonzero().squeeze(1) for m in mask]
    m = max(max(int(c.numel()) for c in cells), 1)
    order = torch.zeros(bsz, m, dtype=torch.long, device=features.device)
    valid = torch.zeros(bsz, m, dtype=torch.bool, device=features.device)
    for b, c in enumerate(cells):
        order[b, : c.numel()] = c
        valid[b, : c.numel()] = True
    if chans > 1 and features.is_contiguous(memory_format=torch.channels_last_3d):
        # Channels-last: each cell's features are one contiguous row of this free view.
        rows = features.permute(0, 2, 3, 4, 1).reshape(bsz, -1, chans)
        feats = torch.gather(rows, 1, order.unsqueeze(-1).expand(-1, -1, chans))
    else:
        flat = features.reshape(bsz, chans, -1)
        feats = torch.gather(flat, 2, order.unsqueeze(1).expand(-1, chans, -1)).transpose(1, 2)
    i = order // (res * res)
    j = (order // res) % res
    k = order % res
    centres = (torch.stack([i, j, k], dim=-1).to(features.dtype) + 0.5) / res - 0.5
    return feats, centres, valid


def sample_voxel_features(features: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Trilinearly interpolate a voxel feature grid at point positions.

    Args:
        features: ``(B, C, R, R, R)`` indexed ``[x, y, z]``.
        points: ``(B, N, 3)`` in ``[-0.5, 0.5]``.

    Returns:
        ``(B, N, C)``.
    """
    # grid_sample's last axis is (x, y, z) -> (W, H, D), i.e. reversed tensor order.
    grid = (points * 2.0).flip(-1).view(points.shape[0], -1, 1, 1, 3).to(features.dtype)
    out = torch.nn.functional.grid_sample(features, grid, mode="bilinear", align_corners=False)
    return out.view(features.shape[0], features.shape[1], -1).transpose(1, 2)


def nearest_neighbor_map(
    query: torch.Tensor, reference: torch.Tensor, chunk: int = 8192
) -> torch.Tensor:
    """For each ``query`` point, the index of its nearest ``reference`` point.

    Args:
        query: ``(M, 3)``.
        reference: ``(N, 3)``.
        chunk: query rows per distance block, bounding memory to ``chunk * N``.

    Returns:
        ``(M,)`` long indices into ``N``.
    """
    out = []
    for start in range(0, query.shape[0], chunk):
        d = torch.cdist(query[start : start + chunk].float(), reference.float())
        out.append(d.argmin(dim=-1))
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.long)
