"""VoxAfford checkpoints: ``model.safetensors`` + ``config.json``; nothing is unpickled.

The safetensors file holds :meth:`VoxAfford.trainable_state_dict` only (LoRA adapters, the
affordance token rows, projectors, fusion, propagation, backbone, decoder, and any frozen part
that has no pretrained source file), so a ``paper`` checkpoint stays small; the rest is rebuilt
from the configured local pretrained files.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from voxafford_core.config import from_dict, to_dict

WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "config.json"
FORMAT_VERSION = 1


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


def save_checkpoint(model: nn.Module, directory: str | Path) -> Path:
    """Write ``model.safetensors`` and ``config.json`` into ``directory`` (created); returns it."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    # clone(): tied weights share storage, which safetensors refuses to write twice.
    state = {
        k: v.detach().to("cpu").contiguous().clone()
        for k, v in model.trainable_state_dict().items()
    }
    save_file(
        state,
        str(directory / WEIGHTS_NAME),
        metadata={"format": "pt", "voxafford": str(FORMAT_VERSION)},
    )
    payload = {"format_version": FORMAT_VERSION, "config": to_dict(model.config)}
    (directory / CONFIG_NAME).write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    return directory


def read_config(directory: str | Path):
    """The :class:`VoxAffordConfig` stored in ``directory/config.json``."""
    from voxafford_core.modeling.config import VoxAffordConfig

    path = Path(directory) / CONFIG_NAME
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} does not exist; a VoxAfford checkpoint is a directory with "
            f"{CONFIG_NAME} and {WEIGHTS_NAME}"
        )
    payload = json.loads(path.read_text())
    if "config" not in payload:
        raise ValueError(f"{path} has no 'config' entry; was it written by save_checkpoint?")
    return from_dict(VoxAffordConfig, payload["config"])


def load_checkpoint(
    directory: str | Path, *, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32
):
    """Rebuild the model from ``config.json`` and load ``model.safetensors`` strictly; eval mode."""
    from safetensors.torch import load_file

    from voxafford_core.build import build_from_config

    directory = Path(directory)
    config = read_config(directory)
    weights = directory / WEIGHTS_NAME
    if not weights.is_file():
        raise FileNotFoundError(f"{weights} does not exist")
    model = build_from_config(config)
    model.load_trainable_state_dict(load_file(str(weights)), source=str(weights))
    return model.to(device=device, dtype=dtype).eval()
