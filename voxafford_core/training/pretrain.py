"""Stage 0 modules: the heads that pretrain the frozen encoders, thrown away afterwards.

Neither encoder of the ``small`` preset has pretrained weights on this machine (no ULIP-2
PointBERT, no ShapeLLM-Omni VQVAE), so stage 0 trains them once and freezes them:

- :class:`VoxelReconstruction`: the VQVAE encoder plus a small transposed-conv decoder learn
  64^3 occupancy reconstruction from the 16^3 backbone output (weighted BCE);
- :class:`PointCategoryClassifier`: PointBERT plus a linear head learn category
  classification of the procedural shapes (so its tokens tell the LLM what the object is).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from voxafford_core.modeling.point_encoder import PointBERT
from voxafford_core.modeling.voxel_encoder import VoxelVQVAEEncoder


class VoxelReconstruction(nn.Module):
    """``forward(occupancy (B, 1, 64, 64, 64))`` -> reconstruction logits of the same shape."""

    def __init__(self, *, encoder: VoxelVQVAEEncoder) -> None:
        super().__init__()
        self.encoder = encoder
        c = encoder.config.channels
        self.decoder = nn.Sequential(
            nn.ConvTranspose3d(c[2], c[1], 2, stride=2),
            nn.SiLU(),
            nn.ConvTranspose3d(c[1], c[0], 2, stride=2),
            nn.SiLU(),
            nn.Conv3d(c[0], 1, 3, padding=1),
        )

    def forward(self, occupancy: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(occupancy)[16])


def reconstruction_loss(
    logits: torch.Tensor, occupancy: torch.Tensor, pos_weight: float
) -> torch.Tensor:
    """Weighted BCE of occupancy ``logits`` against ``occupancy`` (both ``(B, 1, R, R, R)``)."""
    weight = torch.tensor(pos_weight, device=logits.device)
    return F.binary_cross_entropy_with_logits(logits.float(), occupancy.float(), pos_weight=weight)


class PointCategoryClassifier(nn.Module):
    """``forward(points (B, N, 3))`` -> category logits ``(B, num_classes)`` from PointBERT."""

    def __init__(self, *, encoder: PointBERT, num_classes: int) -> None:
        super().__init__()
        self.encoder = encoder
        dim = encoder.config.trans_dim
        self.head = nn.Sequential(nn.LayerNorm(2 * dim), nn.Linear(2 * dim, num_classes))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        tokens, _ = self.encoder(points)
        # ULIP/PointBERT's classification feature: class token and max over group tokens.
        feat = torch.cat([tokens[:, 0], tokens[:, 1:].amax(dim=1)], dim=-1)
        return self.head(feat)


class PartPromptSegmenter(nn.Module):
    """Stage-1 part segmentation through f_PB and f_AFD with a learned prompt per part name.

    ``forward(points (B, N, 3), part_ids (Q,), scene_index (Q,))`` -> logits ``(Q, N)``. The
    prompt of a part is a row of a learned table (LayerNorm-ed, as the affordance prompt is),
    so the decoder learns to segment what a prompt names before stage 2 teaches the LLM path
    to produce such prompts, as SAM's decoder is pretrained before LISA maps [SEG] onto it.
    """

    def __init__(self, *, point_backbone: nn.Module, decoder: nn.Module, num_parts: int, dim: int):
        super().__init__()
        self.point_backbone = point_backbone
        self.decoder = decoder
        self.part_prompt = nn.Embedding(num_parts, dim)
        self.norm = nn.LayerNorm(dim)

    def prompts(self) -> torch.Tensor:
        """Every part's prompt ``(P, D)``, as the decoder receives it."""
        return self.norm(self.part_prompt.weight)

    def forward(
        self, points: torch.Tensor, part_ids: torch.Tensor, scene_index: torch.Tensor
    ) -> torch.Tensor:
        from voxafford_core.point_ops import normalize_unit_sphere

        pts = normalize_unit_sphere(points)[0]
        features = self.point_backbone(pts).index_select(0, scene_index)
        prompt = self.prompts().index_select(0, part_ids).unsqueeze(1)
        return self.decoder(prompt, features, pts.index_select(0, scene_index))
