"""Building blocks shared by several components: attention, MLPs, positional encodings."""

from __future__ import annotations

import itertools
import math

import torch
import torch.nn.functional as F
from torch import nn


class MLP(nn.Module):
    """A plain MLP ``in -> hidden ... -> out`` with GELU between layers."""

    def __init__(self, *, in_dim: int, hidden_dim: int, out_dim: int, num_layers: int = 2) -> None:
        super().__init__()
        dims = [in_dim] + [hidden_dim] * (num_layers - 1) + [out_dim]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = F.gelu(x)
        return x


class Attention(nn.Module):
    """Multi-head attention with optional down-projection of q/k/v (as in SAM).

    ``forward(q (B, Nq, D), k (B, Nk, D), v (B, Nk, D), key_padding_mask (B, Nk) bool, True =
    valid)`` returns ``(B, Nq, D)``.
    """

    def __init__(
        self, *, dim: int, num_heads: int, downsample_rate: int = 1, kv_dim: int | None = None
    ) -> None:
        super().__init__()
        inner = dim // downsample_rate
        if inner % num_heads:
            raise ValueError(f"attention width {inner} must be divisible by num_heads {num_heads}")
        kv_dim = kv_dim or dim
        self.num_heads = num_heads
        self.q_proj = nn.Linear(dim, inner)
        self.k_proj = nn.Linear(kv_dim, inner)
        self.v_proj = nn.Linear(kv_dim, inner)
        self.out_proj = nn.Linear(inner, dim)

    def split_heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        return x.view(b, n, self.num_heads, c // self.num_heads).transpose(1, 2)

    def forward(
        self,
        q: torch.Tensor,
        k: torch.Tensor,
        v: torch.Tensor,
        key_padding_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        q, k, v = (
            self.split_heads(self.q_proj(q)),
            self.split_heads(self.k_proj(k)),
            self.split_heads(self.v_proj(v)),
        )
        mask = None
        if key_padding_mask is not None:
            mask = key_padding_mask[:, None, None, :]
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        b, h, n, d = out.shape
        return self.out_proj(out.transpose(1, 2).reshape(b, n, h * d))


class CrossAttention(nn.Module):
    """``CrossAttention(query, key, value)`` of the paper's equations: one attention call."""

    def __init__(self, *, dim: int, num_heads: int) -> None:
        super().__init__()
        self.attn = Attention(dim=dim, num_heads=num_heads)

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        key_padding_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        return self.attn(query, key, value, key_padding_mask)


class FourierPositionEmbedding(nn.Module):
    """Random Fourier features of 3D coordinates (SAM's ``PositionEmbeddingRandom`` in 3D).

    ``forward(coords (..., 3) in about [-1, 1]) -> (..., dim)``. The Gaussian matrix is a
    buffer so that it is saved with the module and a reload reproduces the same encoding.
    """

    def __init__(self, *, dim: int, scale: float = 1.0) -> None:
        super().__init__()
        if dim % 2:
            raise ValueError(f"FourierPositionEmbedding dim must be even, got {dim}")
        self.register_buffer("gaussian_matrix", scale * torch.randn(3, dim // 2))

    def forward(self, coords: torch.Tensor) -> torch.Tensor:
        proj = 2 * math.pi * coords.to(self.gaussian_matrix.dtype) @ self.gaussian_matrix
        return torch.cat([proj.sin(), proj.cos()], dim=-1)
