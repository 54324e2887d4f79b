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

from voxafford_core.build import build_from_config
from voxafford_core.config import from_dict, to_dict
from voxafford_core.modeling.state import load_state_strict

WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "config.json"
FORMAT_VERSION = 1

__all__ = [
    "CONFIG_NAME",
    "FORMAT_VERSION",
    "WEIGHTS_NAME",
    "load_checkpoint",
    "load_state_strict",
    "read_config",
    "save_checkpoint",
]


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

    directory = Path(directory)
    config = read_config(directory)
    weights = directory / WEIGHTS_NAME
    if not weights.is_file():
        raise FileNotFoundError(f"{weights} does not exist")
    model = build_from_config(config)
    model.load_trainable_state_dict(load_file(str(weights)), source=str(weights))
    return model.to(device=device, dtype=dtype).eval()
