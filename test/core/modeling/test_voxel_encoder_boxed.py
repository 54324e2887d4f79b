"""The voxel encoder's 64^3 level computed inside the occupied box equals the dense grid."""

from __future__ import annotations

import pytest
import torch

from voxafford_core.modeling.config import VoxelEncoderConfig
from voxafford_core.modeling.voxel_encoder import VoxelVQVAEEncoder


def _encoder(channels=(8, 16, 32), res_blocks=1, seed=0) -> VoxelVQVAEEncoder:
    torch.manual_seed(seed)
    enc = VoxelVQVAEEncoder(
        config=VoxelEncoderConfig(
            channels=channels, num_res_blocks=res_blocks, num_res_blocks_middle=1
        )
    )
    with torch.no_grad():  # non-trivial norms, so that every layer's empty value matters
        for name, p in enc.named_parameters():
            if "norm" in name:
                p.copy_(torch.randn_like(p) * 0.5 + (1.0 if name.endswith("weight") else 0.0))
    return enc.eval().requires_grad_(False)


def _grid(*boxes) -> torch.Tensor:
    """Occupancy (B, 1, 64^3) with random cells inside each sample's boxes."""
    gen = torch.Generator().manual_seed(1)
    occ = torch.zeros(len(boxes), 1, 64, 64, 64)
    for b, sample in enumerate(boxes):
        for (x0, x1), (y0, y1), (z0, z1) in sample:
            cells = torch.rand(x1 - x0, y1 - y0, z1 - z0, generator=gen) < 0.3
            occ[b, 0, x0:x1, y0:y1, z0:z1] = cells.float()
    return occ


def _corner() -> torch.Tensor:
    occ = torch.zeros(1, 1, 64, 64, 64)
    occ[0, 0, 63, 63, 0] = 1.0
    return occ


def _cases() -> dict[str, torch.Tensor]:
    return {
        "centred": _grid([((20, 40), (25, 35), (10, 50))]),
        "touching two faces": _grid([((0, 12), (40, 64), (30, 34))]),
        "one cell in a corner": _corner(),
        "two samples, far apart": _grid(
            [((2, 10), (2, 10), (2, 10))], [((50, 60), (30, 40), (55, 64))]
        ),
        "whole grid": _grid([((0, 64), (0, 64), (0, 64))]),
        "empty": torch.zeros(2, 1, 64, 64, 64),
    }


def _max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) for k in a)


@pytest.mark.parametrize("res_blocks", [1, 2])
@pytest.mark.parametrize("case", list(_cases()))
def test_boxed_equals_dense(case, res_blocks):
    enc = _encoder(res_blocks=res_blocks)
    occ = _cases()[case]
    with torch.no_grad():
        dense = enc.forward_dense(occ)
        boxed = enc(occ)
    assert {k: v.shape for k, v in boxed.items()} == {k: v.shape for k, v in dense.items()}
    assert _max_diff(boxed, dense) < 1e-5
    # The layer outputs really differ from an empty grid's (so the test sees the box's values).
    if occ.any():
        empty = enc.forward_dense(torch.zeros_like(occ))
        assert _max_diff(dense, empty) > 1e-2


def test_outputs_are_not_the_kept_empty_fields():
    """Writing into a result must not change the next scene's (the empty fields are kept)."""
    enc = _encoder()
    occ = _cases()["centred"]
    with torch.no_grad():
        first = enc(occ)
        first[64].fill_(123.0)
        empty = enc(torch.zeros_like(occ))
        empty[64].fill_(-5.0)
        again = enc(occ)
        dense = enc.forward_dense(occ)
    assert _max_diff(again, dense) < 1e-5


def test_new_weights_recompute_the_empty_fields():
    enc = _encoder(seed=0)
    occ = _cases()["touching two faces"]
    with torch.no_grad():
        enc(occ)  # keeps the empty fields of seed 0
        enc.load_state_dict(_encoder(seed=3).state_dict())
        assert _max_diff(enc(occ), enc.forward_dense(occ)) < 1e-5
        for p in enc.parameters():  # an in-place change too
            p.mul_(1.5)
        assert _max_diff(enc(occ), enc.forward_dense(occ)) < 1e-5


def test_gradients_take_the_dense_path():
    enc = _encoder().requires_grad_(True)
    occ = _cases()["centred"]
    out = enc(occ)
    assert out[16].requires_grad
    out[16].sum().backward()
    assert enc.input_layer.weight.grad is not None and enc.input_layer.weight.grad.abs().sum() > 0
