"""Affordance-aware spatial propagation (paper Sec. 3.2).

Eq. (4): p_aff = LN(q_aff + CrossAttention(q_aff, T_hat, T_hat)),  q_aff = f_q(mean_j t_j)
Eq. (5): F_hat = F + f_zero(CrossAttention(F, T, T)),  f_zero zero-initialised
"""

from __future__ import annotations

import torch
from torch import nn

from voxafford_core.modeling.common import CrossAttention


class AffordancePrompt(nn.Module):
    """Eq. (4). ``forward(original T (B, K, D), prompt tokens (B, K, D)) -> p_aff (B, 1, D)``.

    ``aggregation='concat'`` is the "w/o token aggregation" ablation: the prompt tokens are
    concatenated and projected instead of attended over, so each gets a fixed weight.
    """

    def __init__(self, *, dim: int, num_heads: int, num_tokens: int, aggregation: str) -> None:
        super().__init__()
        self.aggregation = aggregation
        self.f_q = nn.Linear(dim, dim)
        if aggregation == "attention":
            self.cross_attn = CrossAttention(dim=dim, num_heads=num_heads)
        else:
            self.concat_proj = nn.Linear(num_tokens * dim, dim)
        self.norm = nn.LayerNorm(dim)

    @torch.no_grad()
    def reset_to_identity(
        self, norm_weight: torch.Tensor, norm_bias: torch.Tensor, *, share: float = 0.0
    ) -> None:
        """Start as ``p_aff = LayerNorm(mean_j T_j)`` with the given affine LayerNorm while the
        fusion is still the identity (T_hat = T).

        ``f_q`` becomes ``(1 - share) I`` and the aggregation the plain mean of the prompt
        tokens scaled by ``share``: for attention a zero query projection (uniform weights),
        identity values and ``share I`` out; for concat ``share / K`` per token. With
        ``share = 0`` the aggregation starts at zero (the shipped model's start): the fusion's
        W_j and gates then sit behind two zeros and get no gradient through the prompt until
        the aggregation has grown; ``share > 0`` opens that path from the first step.
        """
        if not 0.0 <= share < 1.0:
            raise ValueError(f"share must be in [0, 1), got {share}")
        dim = self.f_q.weight.shape[0]
        eye = torch.eye(dim, dtype=self.f_q.weight.dtype, device=self.f_q.weight.device)
        self.f_q.weight.copy_((1.0 - share) * eye)
        nn.init.zeros_(self.f_q.bias)
        if self.aggregation == "attention":
            attn = self.cross_attn.attn
            nn.init.zeros_(attn.q_proj.weight)
            nn.init.zeros_(attn.q_proj.bias)
            attn.v_proj.weight.copy_(eye)
            nn.init.zeros_(attn.v_proj.bias)
            attn.out_proj.weight.copy_(share * eye)
            nn.init.zeros_(attn.out_proj.bias)
        else:
            k = self.concat_proj.weight.shape[1] // dim
            self.concat_proj.weight.copy_((share / k) * eye.repeat(1, k))
            nn.init.zeros_(self.concat_proj.bias)
        self.norm.weight.copy_(norm_weight.to(self.norm.weight))
        self.norm.bias.copy_(norm_bias.to(self.norm.bias))

    def forward(self, tokens: torch.Tensor, prompt_tokens: torch.Tensor) -> torch.Tensor:
        q_aff = self.f_q(tokens.mean(dim=1, keepdim=True))
        if self.aggregation == "attention":
            agg = self.cross_attn(q_aff, prompt_tokens, prompt_tokens)
        else:
            agg = self.concat_proj(prompt_tokens.flatten(1)).unsqueeze(1)
        return self.norm(q_aff + agg)


class FeatureInjection(nn.Module):
    """Eq. (5). ``forward(F (B, N, D), tokens (B, K, D)) -> F_hat (B, N, D)``; identity at init."""

    def __init__(self, *, dim: int, num_heads: int) -> None:
        super().__init__()
        self.cross_attn = CrossAttention(dim=dim, num_heads=num_heads)
        self.f_zero = nn.Linear(dim, dim)
        nn.init.zeros_(self.f_zero.weight)
        nn.init.zeros_(self.f_zero.bias)

    def forward(self, features: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        return features + self.f_zero(self.cross_attn(features, tokens, tokens))
