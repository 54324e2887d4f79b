"""Hierarchical voxel-token spatial fusion (paper Sec. 3.1).

Eq. (1): g_j = CrossAttention(t_j, phi_j(V_j), phi_j(V_j))
Eq. (2): alpha_j = sigmoid(w_j^T [f_s(t_j); f_g(g_j)] + b_j)
Eq. (3): t_hat_j = t_j + alpha_j * W_j g_j

Token j is paired with voxel scale ``scales[j]``. The query-independent part (phi_j and the
key/value projections of the attention) is computed once per scene by :meth:`prepare`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from voxafford_core.modeling.common import Attention, FourierPositionEmbedding
from voxafford_core.modeling.config import FusionConfig
from voxafford_core.point_ops import occupied_voxel_features


@dataclass
class VoxelMemory:
    """Per-token keys/values over its paired scale: lists of ``(B, M_j, D)`` and ``(B, M_j)``."""

    keys: list[torch.Tensor]
    values: list[torch.Tensor]
    valid: list[torch.Tensor]

    def expand(self, batch: int) -> VoxelMemory:
        """The same memory repeated for ``batch`` queries of one scene (views, no copies)."""
        return VoxelMemory(
            keys=[k.expand(batch, -1, -1) for k in self.keys],
            values=[v.expand(batch, -1, -1) for v in self.values],
            valid=[m.expand(batch, -1) for m in self.valid],
        )

    def select(self, index: torch.Tensor) -> VoxelMemory:
        """The memories of scenes ``index (Q,)``, e.g. one row per query of a batch of scenes."""
        return VoxelMemory(
            keys=[k.index_select(0, index) for k in self.keys],
            values=[v.index_select(0, index) for v in self.values],
            valid=[m.index_select(0, index) for m in self.valid],
        )


class CompatibilityGate(nn.Module):
    """Eq. (2): a scalar gate per token from the token and its retrieved geometry.

    ``w_j`` starts at zero and ``b_j`` at ``bias_init`` so that alpha_j starts near zero
    (ControlNet-style). ``forward(t (B, D), g (B, D)) -> alpha (B, 1)``.
    """

    def __init__(self, *, dim: int, bias_init: float) -> None:
        super().__init__()
        self.f_s = nn.Linear(dim, dim)
        self.f_g = nn.Linear(dim, dim)
        self.w = nn.Linear(2 * dim, 1)
        nn.init.zeros_(self.w.weight)
        nn.init.constant_(self.w.bias, bias_init)

    def forward(self, t: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.w(torch.cat([self.f_s(t), self.f_g(g)], dim=-1)))


class ScaleRetrieval(nn.Module):
    """Eq. (1) for one token: phi_j and the token-to-voxel cross-attention."""

    def __init__(self, *, voxel_channels: int, dim: int, num_heads: int, pos_embed: bool) -> None:
        super().__init__()
        self.phi = nn.Linear(voxel_channels, dim)
        self.cross_attn = Attention(dim=dim, num_heads=num_heads)
        self.pos_embed = FourierPositionEmbedding(dim=dim) if pos_embed else None


class VoxelTokenFusion(nn.Module):
    """``prepare(voxel_features, occupancy)`` per scene; ``forward(T (B, K, D), memory)`` -> T_hat.

    ``gate='direct_add'`` is the "w/o compatibility gate" ablation (alpha_j = 1). ``W_j`` is
    zero-initialised, so T_hat == T at initialisation with either gate.
    """

    def __init__(
        self,
        *,
        config: FusionConfig,
        dim: int,
        scales: tuple[int, ...],
        scale_channels: dict[int, int],
        gate: str,
    ) -> None:
        super().__init__()
        self.config = config
        self.scales = tuple(scales)
        self.gate_mode = gate
        self.retrieval = nn.ModuleList(
            ScaleRetrieval(
                voxel_channels=scale_channels[s],
                dim=dim,
                num_heads=config.num_heads,
                pos_embed=config.key_pos_embed,
            )
            for s in self.scales
        )
        self.gates = nn.ModuleList(
            CompatibilityGate(dim=dim, bias_init=config.gate_bias_init) for _ in self.scales
        )
        self.W = nn.ModuleList(nn.Linear(dim, dim, bias=False) for _ in self.scales)
        for w in self.W:
            nn.init.zeros_(w.weight)

    def prepare(
        self, voxel_features: dict[int, torch.Tensor], occupancy: torch.Tensor
    ) -> VoxelMemory:
        """Keys/values of each token over its scale; ``{R: (B, C_R, R, R, R)}``, ``(B, 1, 64^3)``.

        Computed once per scene.
        """
        keys, values, valid = [], [], []
        per_scale: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        for s, ret in zip(self.scales, self.retrieval):
            if s not in per_scale:
                feats = voxel_features[s]
                if self.config.voxel_keys == "occupied":
                    per_scale[s] = occupied_voxel_features(feats, occupancy)
                else:
                    b, c, r = feats.shape[0], feats.shape[1], feats.shape[-1]
                    flat = feats.reshape(b, c, -1).transpose(1, 2)
                    ax = (torch.arange(r, device=feats.device, dtype=feats.dtype) + 0.5) / r - 0.5
                    centres = torch.stack(torch.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(
                        1, -1, 3
                    )
                    per_scale[s] = (
                        flat,
                        centres.expand(b, -1, -1),
                        torch.ones(b, r**3, dtype=torch.bool, device=feats.device),
                    )
            feats, centres, mask = per_scale[s]
            v = ret.phi(feats.to(ret.phi.weight.dtype))
            k = v if ret.pos_embed is None else v + ret.pos_embed(centres * 2.0).to(v.dtype)
            attn = ret.cross_attn
            keys.append(attn.k_proj(k))
            values.append(attn.v_proj(v))
            valid.append(mask)
        return VoxelMemory(keys=keys, values=values, valid=valid)

    def retrieve(self, tokens: torch.Tensor, memory: VoxelMemory) -> torch.Tensor:
        """Eq. (1): the geometry g_j ``(B, K, D)`` each token retrieves from its scale."""
        if tokens.shape[1] != len(self.scales):
            raise ValueError(
                f"fusion expects {len(self.scales)} tokens (one per scale), got {tokens.shape[1]}"
            )
        out = []
        for j, ret in enumerate(self.retrieval):
            t = tokens[:, j]
            attn = ret.cross_attn
            q = attn.split_heads(attn.q_proj(t.unsqueeze(1)))
            k, v = attn.split_heads(memory.keys[j]), attn.split_heads(memory.values[j])
            mask = memory.valid[j][:, None, None, :]
            g = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=mask)
            out.append(attn.out_proj(g.transpose(1, 2).reshape(t.shape[0], -1)))
        return torch.stack(out, dim=1)

    def gate_values(self, tokens: torch.Tensor, retrieved: torch.Tensor) -> torch.Tensor:
        """Eq. (2): alpha ``(B, K)`` of tokens ``(B, K, D)`` and their retrievals g."""
        if self.gate_mode != "compatibility":
            return torch.ones(tokens.shape[:2], dtype=tokens.dtype, device=tokens.device)
        return torch.cat(
            [gate(tokens[:, j], retrieved[:, j]) for j, gate in enumerate(self.gates)], dim=1
        )

    @torch.no_grad()
    def open_gates(self) -> None:
        """Gate biases to 0: alpha_j = 0.5 while the gate weights w_j are still zero."""
        for gate in self.gates:
            nn.init.zeros_(gate.w.bias)

    def forward(
        self, tokens: torch.Tensor, memory: VoxelMemory
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ``(T_hat (B, K, D), alpha (B, K))``."""
        g = self.retrieve(tokens, memory)
        alpha = self.gate_values(tokens, g)
        out = [tokens[:, j] + alpha[:, j : j + 1] * w(g[:, j]) for j, w in enumerate(self.W)]
        return torch.stack(out, dim=1), alpha
