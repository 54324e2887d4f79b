"""The frozen voxel VQVAE encoder of ShapeLLM-Omni (``VQVAE3D.Encoder``), tapped at three scales.

The layout mirrors ShapeLLM-Omni's ``SparseStructure_vqEncoder`` (TRELLIS sparse-structure
style): ``input_layer`` conv, ``blocks`` = per level ``num_res_blocks`` ``ResBlock3d`` then a
stride-2 ``DownsampleBlock3d`` (``.conv``), ``middle_block``, ``out_layer``; channel LayerNorm and
SiLU. ``3DVQVAE.bin`` holds the whole VQVAE under ``Encoder.*``, ``Decoder.*`` and ``vq.*``; only
``Encoder.*`` is read, strictly.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from voxafford_core.modeling.config import VoxelEncoderConfig
from voxafford_core.modeling.state import load_state_strict


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that always takes oneDNN (in float32) on CPU.

    PyTorch's CPU heuristic sends batch-1 grids with few ``C * D * H`` (e.g. 16 x 32 x 32) to
    its slow reference convolution, 5-8x slower here; the result is the same to rounding.
    Reduced-precision 3D convolutions have no fast CPU kernel here (bf16 was ~30x slower), so
    they also run in float32 and are cast back.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.device.type == "cpu" and torch.backends.mkldnn.is_available():
            w = self.weight if self.weight.dtype == torch.float32 else self.weight.float()
            b = None if self.bias is None else self.bias.float()
            out = torch.ops.aten.mkldnn_convolution(
                x.float(), w, b, self.padding, self.stride, self.dilation, self.groups
            )
            return out.to(x.dtype)
        return super().forward(x)


class ChannelLayerNorm3d(nn.LayerNorm):
    """LayerNorm over the channel axis of ``(B, C, D, H, W)``, computed in float32 (TRELLIS' norm).

    On a channels-last tensor the channel-last permute is a free view, so the normalisation
    runs over contiguous memory and the result stays channels-last for the next convolution.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x.permute(0, 2, 3, 4, 1)
        h = F.layer_norm(
            h.float(), self.normalized_shape, self.weight.float(), self.bias.float(), self.eps
        )
        return h.to(x.dtype).permute(0, 4, 1, 2, 3)


class ResBlock3d(nn.Module):
    def __init__(self, *, channels: int) -> None:
        super().__init__()
        self.norm1 = ChannelLayerNorm3d(channels)
        self.norm2 = ChannelLayerNorm3d(channels)
        self.conv1 = Conv3d(channels, channels, 3, padding=1)
        self.conv2 = Conv3d(channels, channels, 3, padding=1)
        self.skip_connection = nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.conv2(F.silu(self.norm2(h)))
        return h + self.skip_connection(x)


class DownsampleBlock3d(nn.Module):
    def __init__(self, *, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = Conv3d(in_channels, out_channels, 2, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class VoxelVQVAEEncoder(nn.Module):
    """``forward(occupancy (B, 1, 64, 64, 64))`` -> ``{R: (B, C_R, R, R, R)}`` for R = 64, 32, 16,
    in ``torch.channels_last_3d`` memory format.

    The 64^3 and 32^3 features are the outputs of each level's residual blocks (before
    down-sampling); the 16^3 features are the backbone output after ``middle_block``
    (ShapeLLM-Omni's ``using_out_layer=False``). ``out_layer`` exists only so the checkpoint
    loads strictly; it is not run.
    """

    def __init__(self, *, config: VoxelEncoderConfig) -> None:
        super().__init__()
        self.config = config
        ch = config.channels
        self.input_layer = Conv3d(1, ch[0], 3, padding=1)
        self.blocks = nn.ModuleList()
        self.tap_after: list[int] = []
        for i, c in enumerate(ch):
            self.blocks.extend(ResBlock3d(channels=c) for _ in range(config.num_res_blocks))
            if i < len(ch) - 1:
                self.tap_after.append(len(self.blocks) - 1)
                self.blocks.append(DownsampleBlock3d(in_channels=c, out_channels=ch[i + 1]))
        self.middle_block = nn.Sequential(
            *[ResBlock3d(channels=ch[-1]) for _ in range(config.num_res_blocks_middle)]
        )
        self.out_layer = nn.Sequential(
            ChannelLayerNorm3d(ch[-1]),
            nn.SiLU(),
            nn.Conv3d(ch[-1], config.latent_channels * 2, 3, padding=1),
        )

    def _weights_channels_last(self) -> None:
        fmt = torch.channels_last_3d
        for m in self.modules():
            if isinstance(m, nn.Conv3d) and not m.weight.is_contiguous(memory_format=fmt):
                m.weight.data = m.weight.data.contiguous(memory_format=fmt)

    @property
    def scale_channels(self) -> dict[int, int]:
        ch = self.config.channels
        return {64: ch[0], 32: ch[1], 16: ch[2]}

    def forward(self, occupancy: torch.Tensor) -> dict[int, torch.Tensor]:
        if occupancy.shape[-3:] != (64, 64, 64) or occupancy.dim() != 5:
            raise ValueError(f"occupancy must be (B, 1, 64, 64, 64), got {tuple(occupancy.shape)}")
        # channels_last_3d (activations and weights) takes oneDNN's fast 3D-convolution path on
        # CPU; contiguous tensors fall back to a several times slower convolution.
        self._weights_channels_last()
        x = occupancy.to(self.input_layer.weight.dtype).contiguous(
            memory_format=torch.channels_last_3d
        )
        h = self.input_layer(x)
        taps = []
        for i, block in enumerate(self.blocks):
            h = block(h)
            if i in self.tap_after:
                taps.append(h)
        h = self.middle_block(h)
        # The features stay channels-last (same shapes and values, other strides): the fusion
        # gathers occupied cells as rows of that layout, so no grid is copied to reorder it.
        return {64: taps[0], 32: taps[1], 16: h}


def load_shapellm_vqvae_encoder(module: VoxelVQVAEEncoder, path: str | Path) -> None:
    """Load the ``Encoder.*`` part of ShapeLLM-Omni's ``3DVQVAE.bin`` strictly into ``module``.

    The file is a torch state dict read with ``weights_only=True``; a ``module.`` prefix (DDP)
    is tolerated. Half-precision weights are cast to the module's dtype.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"VQVAE checkpoint {path} does not exist; set voxel_encoder.checkpoint"
        )
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    state = {k.removeprefix("module."): v for k, v in state.items()}
    picked = {k[len("Encoder.") :]: v for k, v in state.items() if k.startswith("Encoder.")}
    if not picked:
        raise ValueError(
            f"{path}: no 'Encoder.*' keys; is this ShapeLLM-Omni's 3DVQVAE.bin? "
            f"keys start {sorted(state)[:5]}"
        )
    load_state_strict(module, picked, source=str(path))
