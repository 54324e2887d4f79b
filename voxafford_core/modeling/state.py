"""Strict loading of a state dict into a module: every key and shape checked, dtypes cast.

Used by the pretrained-file loaders of ``modeling/``, by :class:`VoxAfford` for its trainable
state and by checkpoints; it sits below all of them and imports only torch.
"""

from __future__ import annotations

import torch
from torch import nn


def load_state_strict(
    module: nn.Module,
    state: dict[str, torch.Tensor],
    *,
    source: str,
    expected_keys: set[str] | None = None,
) -> None:
    """Load ``state`` into ``module`` after checking keys and shapes; dtypes are cast.

    Raises ``ValueError`` naming ``source`` and the offending keys when keys are missing or
    unexpected or a shape differs.
    """
    own = module.state_dict()
    expected = set(own) if expected_keys is None else expected_keys
    missing = sorted(expected - set(state))
    unexpected = sorted(set(state) - expected)
    problems = []
    if missing:
        problems.append(
            f"missing keys ({len(missing)}): {missing[:8]}{' ...' if len(missing) > 8 else ''}"
        )
    if unexpected:
        problems.append(
            f"unexpected keys ({len(unexpected)}): {unexpected[:8]}"
            f"{' ...' if len(unexpected) > 8 else ''}"
        )
    for key in sorted(expected & set(state)):
        if tuple(own[key].shape) != tuple(state[key].shape):
            problems.append(
                f"shape mismatch for key {key!r}: file has {tuple(state[key].shape)}, "
                f"model has {tuple(own[key].shape)}"
            )
    if problems:
        raise ValueError(
            f"cannot load {source}: " + "; ".join(problems) + "; does the file match the config?"
        )
    with torch.no_grad():
        for key in expected:
            own[key].copy_(state[key].to(own[key].dtype))
