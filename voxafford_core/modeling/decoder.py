"""f_AFD: the SAM two-way transformer over point features, producing per-point logits (Eq. 6)."""

from __future__ import annotations

import torch
from torch import nn

from voxafford_core.modeling.common import MLP, Attention, FourierPositionEmbedding
from voxafford_core.modeling.config import DecoderConfig


class TwoWayAttentionBlock(nn.Module):
    """SAM's block: token self-attention, token->point, MLP, point->token cross-attention."""

    def __init__(
        self,
        *,
        dim: int,
        num_heads: int,
        mlp_dim: int,
        downsample_rate: int,
        skip_first_layer_pe: bool,
    ) -> None:
        super().__init__()
        self.self_attn = Attention(dim=dim, num_heads=num_heads)
        self.norm1 = nn.LayerNorm(dim)
        self.cross_attn_token_to_point = Attention(
            dim=dim, num_heads=num_heads, downsample_rate=downsample_rate
        )
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = MLP(in_dim=dim, hidden_dim=mlp_dim, out_dim=dim)
        self.norm3 = nn.LayerNorm(dim)
        self.norm4 = nn.LayerNorm(dim)
        self.cross_attn_point_to_token = Attention(
            dim=dim, num_heads=num_heads, downsample_rate=downsample_rate
        )
        self.skip_first_layer_pe = skip_first_layer_pe

    def forward(
        self,
        queries: torch.Tensor,
        keys: torch.Tensor,
        query_pe: torch.Tensor,
        key_pe: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.skip_first_layer_pe:
            queries = self.self_attn(queries, queries, queries)
        else:
            q = queries + query_pe
            queries = queries + self.self_attn(q, q, queries)
        queries = self.norm1(queries)
        q, k = queries + query_pe, keys + key_pe
        queries = self.norm2(queries + self.cross_attn_token_to_point(q, k, keys))
        queries = self.norm3(queries + self.mlp(queries))
        q, k = queries + query_pe, keys + key_pe
        keys = self.norm4(keys + self.cross_attn_point_to_token(k, q, queries))
        return queries, keys


class TwoWayTransformer(nn.Module):
    """``forward(point_embedding (B, N, D), point_pe (B, N, D), tokens (B, T, D))``
    -> ``(tokens (B, T, D), points (B, N, D))``."""

    def __init__(
        self, *, depth: int, dim: int, num_heads: int, mlp_dim: int, downsample_rate: int
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            TwoWayAttentionBlock(
                dim=dim,
                num_heads=num_heads,
                mlp_dim=mlp_dim,
                downsample_rate=downsample_rate,
                skip_first_layer_pe=(i == 0),
            )
            for i in range(depth)
        )
        self.final_attn_token_to_point = Attention(
            dim=dim, num_heads=num_heads, downsample_rate=downsample_rate
        )
        self.norm_final_attn = nn.LayerNorm(dim)

    def forward(
        self, point_embedding: torch.Tensor, point_pe: torch.Tensor, tokens: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        queries, keys = tokens, point_embedding
        for layer in self.layers:
            queries, keys = layer(queries, keys, tokens, point_pe)
        q, k = queries + tokens, keys + point_pe
        queries = self.norm_final_attn(queries + self.final_attn_token_to_point(q, k, keys))
        return queries, keys


class AffordanceDecoder(nn.Module):
    """Eq. (6): M_a = f_AFD(p_aff, F_hat).

    ``forward(p_aff (B, 1, D), F_hat (B, N, D), points (B, N, 3)) -> logits (B, N)``. A learned
    mask token joins the prompt; after the two-way transformer a hypernetwork MLP turns it into
    a per-point classifier applied to the refined point embeddings (SAM's mask head, in 3D).
    """

    def __init__(self, *, config: DecoderConfig) -> None:
        super().__init__()
        d = config.dim
        self.pe = FourierPositionEmbedding(dim=d)
        self.mask_token = nn.Embedding(1, d)
        self.transformer = TwoWayTransformer(
            depth=config.depth,
            dim=d,
            num_heads=config.num_heads,
            mlp_dim=config.mlp_dim,
            downsample_rate=config.attention_downsample_rate,
        )
        self.point_head = nn.Sequential(
            nn.Linear(d, d // 4), nn.LayerNorm(d // 4), nn.GELU(), nn.Linear(d // 4, d // 4)
        )
        self.hypernetwork = MLP(in_dim=d, hidden_dim=d, out_dim=d // 4, num_layers=3)

    def forward(
        self, prompt: torch.Tensor, features: torch.Tensor, points: torch.Tensor
    ) -> torch.Tensor:
        b = prompt.shape[0]
        tokens = torch.cat([self.mask_token.weight.unsqueeze(0).expand(b, -1, -1), prompt], dim=1)
        pe = self.pe(points).to(features.dtype)
        queries, keys = self.transformer(features, pe, tokens)
        hyper = self.hypernetwork(queries[:, 0])
        return torch.einsum("bnc,bc->bn", self.point_head(keys), hyper)
