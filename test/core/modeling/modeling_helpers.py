"""Shared helpers of the model tests (tiny preset, seeded)."""

from __future__ import annotations

import torch

from voxafford_core.build import build_voxafford


def tiny(**overrides):
    return build_voxafford("tiny", **overrides)


def perturb_zero_inits(model, seed: int = 1) -> None:
    """Give the zero-initialised parts (W_j, f_zero, gate w_j, LoRA B) random values.

    At initialisation those make several paths the identity; tests of what a path computes
    need them non-zero.
    """
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if (
                name.startswith("fusion.W.")
                or name.startswith("injection.f_zero.")
                or (name.startswith("fusion.gates.") and ".w." in name)
                or "lora_B" in name
            ):
                p.copy_(0.3 * torch.randn(p.shape, generator=gen))


def cloud(batch: int = 2, n: int = 256, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(batch, n, 3, generator=gen)
