"""f_PB: a Point Transformer (Zhao et al., ICCV 2021) U-Net producing dense point features F.

Vector self-attention over k nearest neighbours:
``y_i = sum_j softmax_j(gamma(q_i - k_j + delta_ij)) * (v_j + delta_ij)``,
``delta_ij = theta(p_i - p_j)``.
LayerNorm replaces the original BatchNorm so that batch-1 inference and training behave the same.
"""

from __future__ import annotations

import torch
from torch import nn

from voxafford_core.modeling.config import PointBackboneConfig
from voxafford_core.point_ops import farthest_point_sample, index_points, knn


class PointTransformerLayer(nn.Module):
    """``forward(x (B, N, C), p (B, N, 3), idx (B, N, k)) -> (B, N, C)``."""

    def __init__(self, *, dim: int, share: int = 8) -> None:
        super().__init__()
        share = min(share, dim)
        self.share = share
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(dim, dim)
        self.v = nn.Linear(dim, dim)
        self.theta = nn.Sequential(
            nn.Linear(3, 3), nn.LayerNorm(3), nn.ReLU(inplace=True), nn.Linear(3, dim)
        )
        self.gamma = nn.Sequential(
            nn.LayerNorm(dim),
            nn.ReLU(inplace=True),
            nn.Linear(dim, dim // share),
            nn.LayerNorm(dim // share),
            nn.ReLU(inplace=True),
            nn.Linear(dim // share, dim // share),
        )

    def forward(self, x: torch.Tensor, p: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        q, k, v = self.q(x), self.k(x), self.v(x)
        k_n, v_n = index_points(k, idx), index_points(v, idx)
        delta = self.theta(p.unsqueeze(2) - index_points(p, idx))
        # In place on the fresh (B, N, k, C) temporaries: the same sums, fewer allocations.
        w = self.gamma((q.unsqueeze(2) - k_n).add_(delta)).softmax(dim=2)
        b, n, kk, c = v_n.shape
        vals = v_n.add_(delta).view(b, n, kk, self.share, c // self.share)
        return (vals * w.unsqueeze(3)).sum(dim=2).reshape(b, n, c)


class PointTransformerBlock(nn.Module):
    """Bottleneck residual block around a :class:`PointTransformerLayer`."""

    def __init__(self, *, dim: int) -> None:
        super().__init__()
        self.linear1 = nn.Linear(dim, dim, bias=False)
        self.norm1 = nn.LayerNorm(dim)
        self.attn = PointTransformerLayer(dim=dim)
        self.norm2 = nn.LayerNorm(dim)
        self.linear3 = nn.Linear(dim, dim, bias=False)
        self.norm3 = nn.LayerNorm(dim)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor, p: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        h = self.act(self.norm1(self.linear1(x)))
        h = self.act(self.norm2(self.attn(h, p, idx)))
        h = self.norm3(self.linear3(h))
        return self.act(h + x)


class TransitionDown(nn.Module):
    """FPS to ``N / stride`` points, then max-pool of an MLP over each point's kNN group."""

    def __init__(self, *, in_dim: int, out_dim: int, stride: int, k: int) -> None:
        super().__init__()
        self.stride, self.k = stride, k
        self.mlp = nn.Sequential(
            nn.Linear(in_dim + 3, out_dim, bias=False), nn.LayerNorm(out_dim), nn.ReLU(inplace=True)
        )

    def forward(self, x: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        m = max(1, p.shape[1] // self.stride)
        p_new = index_points(p, farthest_point_sample(p, m))
        idx = knn(p_new, p, self.k)
        grouped = torch.cat(
            [index_points(p, idx) - p_new.unsqueeze(2), index_points(x, idx)], dim=-1
        )
        return self.mlp(grouped).amax(dim=2), p_new


class TransitionUp(nn.Module):
    """Inverse-distance interpolation of coarse features (3 nearest) plus a skip projection."""

    def __init__(self, *, coarse_dim: int, fine_dim: int) -> None:
        super().__init__()
        self.coarse = nn.Sequential(
            nn.Linear(coarse_dim, fine_dim), nn.LayerNorm(fine_dim), nn.ReLU(inplace=True)
        )
        self.fine = nn.Sequential(
            nn.Linear(fine_dim, fine_dim), nn.LayerNorm(fine_dim), nn.ReLU(inplace=True)
        )

    def forward(
        self, x_c: torch.Tensor, p_c: torch.Tensor, x_f: torch.Tensor, p_f: torch.Tensor
    ) -> torch.Tensor:
        k = min(3, p_c.shape[1])
        d = torch.cdist(p_f.float(), p_c.float())
        dist, idx = d.topk(k, dim=-1, largest=False)
        w = 1.0 / (dist + 1e-8)
        w = (w / w.sum(-1, keepdim=True)).to(x_c.dtype)
        up = (index_points(self.coarse(x_c), idx) * w.unsqueeze(-1)).sum(2)
        return up + self.fine(x_f)


class PointTransformer(nn.Module):
    """f_PB. ``forward(points (B, N, 3)) -> F (B, N, out_dim)``."""

    def __init__(self, *, config: PointBackboneConfig, out_dim: int) -> None:
        super().__init__()
        self.config = config
        ch = config.channels
        self.stem = nn.Sequential(nn.Linear(3, ch[0]), nn.LayerNorm(ch[0]), nn.ReLU(inplace=True))
        self.down = nn.ModuleList(
            TransitionDown(in_dim=ch[i - 1], out_dim=ch[i], stride=config.stride, k=config.k)
            for i in range(1, len(ch))
        )
        self.enc = nn.ModuleList(
            nn.ModuleList(PointTransformerBlock(dim=c) for _ in range(nb))
            for c, nb in zip(ch, config.blocks)
        )
        self.up = nn.ModuleList(
            TransitionUp(coarse_dim=ch[i], fine_dim=ch[i - 1]) for i in range(len(ch) - 1, 0, -1)
        )
        self.head = nn.Linear(ch[0], out_dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        x, p = self.stem(points), points
        skips = []
        for i, blocks in enumerate(self.enc):
            if i > 0:
                x, p = self.down[i - 1](x, p)
            idx = knn(p, p, self.config.k)
            for block in blocks:
                x = block(x, p, idx)
            skips.append((x, p))
        for j, up in enumerate(self.up):
            x_f, p_f = skips[-2 - j]
            x = up(x, p, x_f, p_f)
            p = p_f
        return self.head(x)
