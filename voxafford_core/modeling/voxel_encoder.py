"""The frozen voxel VQVAE encoder of ShapeLLM-Omni (``VQVAE3D.Encoder``), tapped at three scales.

The layout mirrors ShapeLLM-Omni's ``SparseStructure_vqEncoder`` (TRELLIS sparse-structure
style): ``input_layer`` conv, ``blocks`` = per level ``num_res_blocks`` ``ResBlock3d`` then a
stride-2 ``DownsampleBlock3d`` (``.conv``), ``middle_block``, ``out_layer``; channel LayerNorm and
SiLU. ``3DVQVAE.bin`` holds the whole VQVAE under ``Encoder.*``, ``Decoder.*`` and ``vq.*``; only
``Encoder.*`` is read, strictly.
"""

from __future__ import annotations

from dataclasses import dataclass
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
        return self.run(x, self.padding)

    def run(self, x: torch.Tensor, padding: tuple[int, ...]) -> torch.Tensor:
        """The convolution with another ``padding`` (``(0, 0, 0)``: on an already padded crop)."""
        if x.device.type == "cpu" and torch.backends.mkldnn.is_available():
            w = self.weight if self.weight.dtype == torch.float32 else self.weight.float()
            b = None if self.bias is None else self.bias.float()
            out = torch.ops.aten.mkldnn_convolution(
                x.float(), w, b, padding, self.stride, self.dilation, self.groups
            )
            return out.to(x.dtype)
        return F.conv3d(x, self.weight, self.bias, self.stride, padding, self.dilation, self.groups)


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


Box = tuple[tuple[int, int], tuple[int, int], tuple[int, int]]


def _grow(box: Box, by: int, size: int | None) -> Box:
    """``box`` widened by ``by`` cells on every side, clipped to ``[0, size)`` unless ``None``."""
    if size is None:
        return tuple((lo - by, hi + by) for lo, hi in box)  # type: ignore[return-value]
    return tuple((max(lo - by, 0), min(hi + by, size)) for lo, hi in box)  # type: ignore[return-value]


def _region(box: Box, inner: Box) -> tuple[slice, ...]:
    """Slices of ``inner`` in the coordinates of a tensor that covers ``box``."""
    return tuple(slice(i_lo - lo, i_hi - lo) for (lo, _), (i_lo, i_hi) in zip(box, inner))


def _cells(box: Box) -> tuple[slice, ...]:
    return tuple(slice(lo, hi) for lo, hi in box)


@dataclass
class _BoxedField:
    """A feature grid that equals ``background`` outside ``box``, where it is ``data (B, C,
    *box sides)``. ``background (1, C, R + 2, R + 2, R + 2)`` is the field on an empty grid with
    a ring of zeros around it (a convolution's zero padding); boxes are in grid cells."""

    background: torch.Tensor
    box: Box
    data: torch.Tensor

    def over(self, region: Box) -> torch.Tensor:
        """The field on ``region`` (``box`` grown by at most 2 cells, at most 1 outside the
        grid), zero outside the grid: a convolution's input as the dense grid would give it.
        Only the ring between ``box`` and ``region`` is read from the background."""
        sides = [hi - lo for lo, hi in region]
        out = torch.empty(
            (self.data.shape[0], self.data.shape[1], *sides),
            dtype=self.data.dtype,
            device=self.data.device,
            memory_format=torch.channels_last_3d,
        )
        out[(slice(None), slice(None), *_region(region, self.box))] = self.data
        for axis in range(3):
            (r_lo, r_hi), (b_lo, b_hi) = region[axis], self.box[axis]
            for lo, hi in ((r_lo, b_lo), (b_hi, r_hi)):
                if lo >= hi:
                    continue
                slab = list(region)
                slab[axis] = (lo, hi)
                source = tuple(slice(s_lo + 1, s_hi + 1) for s_lo, s_hi in slab)
                out[(slice(None), slice(None), *_region(region, tuple(slab)))] = self.background[
                    (slice(None), slice(None), *source)
                ]
        return out

    def dense(self) -> torch.Tensor:
        inner = self.background[:, :, 1:-1, 1:-1, 1:-1]
        out = inner.expand(self.data.shape[0], -1, -1, -1, -1).clone(
            memory_format=torch.channels_last_3d
        )
        out[(slice(None), slice(None), *_cells(self.box))] = self.data
        return out


class VoxelVQVAEEncoder(nn.Module):
    """``forward(occupancy (B, 1, 64, 64, 64))`` -> ``{R: (B, C_R, R, R, R)}`` for R = 64, 32, 16,
    in ``torch.channels_last_3d`` memory format.

    The 64^3 and 32^3 features are the outputs of each level's residual blocks (before
    down-sampling); the 16^3 features are the backbone output after ``middle_block``
    (ShapeLLM-Omni's ``using_out_layer=False``). ``out_layer`` exists only so the checkpoint
    loads strictly; it is not run.

    Without gradients, the 64^3 and 32^3 levels (about nine tenths of the dense cost) are
    computed only inside the occupied cells' bounding box, grown by one cell per 3^3
    convolution and halved by each down-sampling: outside it every layer's value is the value
    the same layer has on an empty grid (it sees no occupied cell), which is computed once per
    set of weights and kept. The result equals the dense computation to float32 rounding
    (:meth:`forward_dense` is the reference).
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
        self._empty: tuple[tuple, list[torch.Tensor]] | None = None

    def _weights_channels_last(self) -> None:
        fmt = torch.channels_last_3d
        for m in self.modules():
            if isinstance(m, nn.Conv3d) and not m.weight.is_contiguous(memory_format=fmt):
                m.weight.data = m.weight.data.contiguous(memory_format=fmt)

    @property
    def scale_channels(self) -> dict[int, int]:
        ch = self.config.channels
        return {64: ch[0], 32: ch[1], 16: ch[2]}

    def _check(self, occupancy: torch.Tensor) -> torch.Tensor:
        if occupancy.shape[-3:] != (64, 64, 64) or occupancy.dim() != 5:
            raise ValueError(f"occupancy must be (B, 1, 64, 64, 64), got {tuple(occupancy.shape)}")
        # channels_last_3d (activations and weights) takes oneDNN's fast 3D-convolution path on
        # CPU; contiguous tensors fall back to a several times slower convolution.
        self._weights_channels_last()
        return occupancy.to(self.input_layer.weight.dtype).contiguous(
            memory_format=torch.channels_last_3d
        )

    @property
    def _boxed_blocks(self) -> int:
        """How many of ``blocks`` the boxed path runs: both levels up to the 32^3 features."""
        return self.tap_after[1] + 1

    def _remaining(self, h: torch.Tensor, taps: list[torch.Tensor], start: int) -> dict:
        """``blocks[start:]`` and the middle block on the dense grid ``h``."""
        for i in range(start, len(self.blocks)):
            h = self.blocks[i](h)
            if i in self.tap_after:
                taps.append(h)
        h = self.middle_block(h)
        # The features stay channels-last (same shapes and values, other strides): the fusion
        # gathers occupied cells as rows of that layout, so no grid is copied to reorder it.
        return {64: taps[0], 32: taps[1], 16: h}

    def forward_dense(self, occupancy: torch.Tensor) -> dict[int, torch.Tensor]:
        """Every layer on the whole grid (with gradients when enabled)."""
        return self._remaining(self.input_layer(self._check(occupancy)), [], 0)

    def forward(self, occupancy: torch.Tensor) -> dict[int, torch.Tensor]:
        x = self._check(occupancy)
        occupied = x[:, 0].amax(dim=0) > 0  # over the batch: one box for every sample
        needs_grad = torch.is_grad_enabled() and any(p.requires_grad for p in self.parameters())
        if needs_grad or not bool(occupied.any()):  # gradients, or nothing to put a box around
            return self._remaining(self.input_layer(x), [], 0)
        taps: list[torch.Tensor] = []
        h = self._boxed(x, occupied, taps)
        return self._remaining(h, taps, self._boxed_blocks)

    def _empty_grid_fields(self, like: torch.Tensor) -> list[torch.Tensor]:
        """The boxed layers' inputs on an empty grid, each with a ring of zeros (``(1, C, R + 2,
        R + 2, R + 2)``), in the order :meth:`_boxed` reads them: per residual block its input
        and its two normalised activations, per down-sampling its input, then the last output.
        Kept until a weight, the device or the dtype changes."""
        key = (like.device, like.dtype, *((p.data_ptr(), p._version) for p in self.parameters()))
        if self._empty is not None and self._empty[0] == key:
            return self._empty[1]
        with torch.no_grad():
            h = self.input_layer(like.new_zeros((1, 1, 64, 64, 64)))
            fields = []
            for block in self.blocks[: self._boxed_blocks]:
                if isinstance(block, ResBlock3d):
                    s1 = F.silu(block.norm1(h))
                    s2 = F.silu(block.norm2(block.conv1(s1)))
                    fields += [h, s1, s2]
                    h = block.conv2(s2) + h
                else:
                    fields.append(h)
                    h = block(h)
            fields.append(h)
            fields = [
                F.pad(f, (1, 1, 1, 1, 1, 1)).contiguous(memory_format=torch.channels_last_3d)
                for f in fields
            ]
        self._empty = (key, fields)
        return fields

    def _boxed(
        self, x: torch.Tensor, occupied: torch.Tensor, taps: list[torch.Tensor]
    ) -> torch.Tensor:
        """``blocks[:_boxed_blocks]`` inside the box of ``occupied (R, R, R)``; appends the 64^3
        tap to ``taps`` and returns the 32^3 features (dense, the last tap)."""
        fields = iter(self._empty_grid_fields(x))
        size = x.shape[-1]
        box: Box = tuple(  # type: ignore[assignment]
            (int(idx.min()), int(idx.max()) + 1) for idx in occupied.nonzero().unbind(1)
        )

        def conv(field: _BoxedField, layer: Conv3d) -> tuple[Box, torch.Tensor]:
            out_box = _grow(field.box, 1, size)
            return out_box, layer.run(field.over(_grow(out_box, 1, None)), (0, 0, 0))

        zeros = x.new_zeros((1, 1, size + 2, size + 2, size + 2))
        occupied_box = _BoxedField(zeros, box, x[(slice(None), slice(None), *_cells(box))])
        h_box, h = conv(occupied_box, self.input_layer)
        for i, block in enumerate(self.blocks[: self._boxed_blocks]):
            if isinstance(block, ResBlock3d):
                h_bg, s1_bg, s2_bg = next(fields), next(fields), next(fields)
                s1 = _BoxedField(s1_bg, h_box, F.silu(block.norm1(h)))
                c1_box, c1 = conv(s1, block.conv1)
                s2 = _BoxedField(s2_bg, c1_box, F.silu(block.norm2(c1)))
                out_box, out = conv(s2, block.conv2)
                h = out + _BoxedField(h_bg, h_box, h).over(out_box)
                h_box = out_box
            else:  # 2^3 down-sampling with stride 2: the box halves, rounded outwards
                field = _BoxedField(next(fields), h_box, h)
                if i - 1 in self.tap_after:
                    taps.append(field.dense())
                region = tuple((lo // 2 * 2, (hi + 1) // 2 * 2) for lo, hi in h_box)
                h = block(field.over(region))  # type: ignore[arg-type]
                h_box = tuple((lo // 2, hi // 2) for lo, hi in region)  # type: ignore[assignment]
                size //= 2
        last = _BoxedField(next(fields), h_box, h).dense()
        taps.append(last)
        return last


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
