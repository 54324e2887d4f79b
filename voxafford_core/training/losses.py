"""Mask losses of the affordance objective L = λ1 L_CE + λ2 L_BCE + λ3 L_Dice (paper Eq. 9)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def bce_loss(logits: torch.Tensor, target: torch.Tensor, pos_weight: float = 1.0) -> torch.Tensor:
    """Mean per-point BCE of ``logits (B, N)`` against ``target (B, N)`` in [0, 1].

    ``pos_weight`` > 1 weighs positive points up, so that a short run on masks that cover a
    minority of the points does not settle on predicting nothing.
    """
    weight = None if pos_weight == 1.0 else torch.tensor(pos_weight, device=logits.device)
    return F.binary_cross_entropy_with_logits(logits.float(), target.float(), pos_weight=weight)


def dice_loss(logits: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """Soft dice loss, averaged over masks: ``1 - (2 Σ p t + eps) / (Σ p + Σ t + eps)``.

    ``logits (B, N)``, ``target (B, N)``; ``eps = 1`` (LISA / 3D-ADLLM) keeps an empty ground
    truth with an empty prediction near zero loss.
    """
    p = torch.sigmoid(logits.float())
    t = target.float()
    num = 2.0 * (p * t).sum(-1) + eps
    den = p.sum(-1) + t.sum(-1) + eps
    return (1.0 - num / den).mean()


def mask_losses(
    logits: torch.Tensor, target: torch.Tensor, pos_weight: float = 1.0
) -> dict[str, torch.Tensor]:
    """``{"bce", "dice"}`` for ``logits (B, N)`` and ``target (B, N)``."""
    return {"bce": bce_loss(logits, target, pos_weight), "dice": dice_loss(logits, target)}
