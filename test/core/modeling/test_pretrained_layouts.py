"""Random weights written in the original key layouts and file formats load strictly.

The key names below are written out literally from the original code (ULIP's
``models/pointbert/point_encoder.py`` + ``dvae.py``; ShapeLLM-Omni's ``VQVAE3D``), not taken
from our modules, so these tests fail if our module names drift from the originals.
"""

from __future__ import annotations

import pytest
import torch

from voxafford_core.modeling.config import PointEncoderConfig, VoxelEncoderConfig
from voxafford_core.modeling.point_encoder import PointBERT, load_ulip2_pointbert
from voxafford_core.modeling.voxel_encoder import VoxelVQVAEEncoder, load_shapellm_vqvae_encoder


def ulip_pointbert_shapes(dim: int, depth: int, enc: int) -> dict[str, tuple[int, ...]]:
    s = {
        "cls_token": (1, 1, dim),
        "cls_pos": (1, 1, dim),
        "reduce_dim.weight": (dim, enc),
        "reduce_dim.bias": (dim,),
        "pos_embed.0.weight": (128, 3),
        "pos_embed.0.bias": (128,),
        "pos_embed.2.weight": (dim, 128),
        "pos_embed.2.bias": (dim,),
        "norm.weight": (dim,),
        "norm.bias": (dim,),
        "encoder.first_conv.0.weight": (128, 3, 1),
        "encoder.first_conv.0.bias": (128,),
        "encoder.first_conv.3.weight": (256, 128, 1),
        "encoder.first_conv.3.bias": (256,),
        "encoder.second_conv.0.weight": (512, 512, 1),
        "encoder.second_conv.0.bias": (512,),
        "encoder.second_conv.3.weight": (enc, 512, 1),
        "encoder.second_conv.3.bias": (enc,),
    }
    for bn, c in (("encoder.first_conv.1", 128), ("encoder.second_conv.1", 512)):
        s.update(
            {
                f"{bn}.weight": (c,),
                f"{bn}.bias": (c,),
                f"{bn}.running_mean": (c,),
                f"{bn}.running_var": (c,),
                f"{bn}.num_batches_tracked": (),
            }
        )
    for i in range(depth):
        b = f"blocks.blocks.{i}"
        s.update(
            {
                f"{b}.norm1.weight": (dim,),
                f"{b}.norm1.bias": (dim,),
                f"{b}.norm2.weight": (dim,),
                f"{b}.norm2.bias": (dim,),
                f"{b}.attn.qkv.weight": (3 * dim, dim),
                f"{b}.attn.proj.weight": (dim, dim),
                f"{b}.attn.proj.bias": (dim,),
                f"{b}.mlp.fc1.weight": (4 * dim, dim),
                f"{b}.mlp.fc1.bias": (4 * dim,),
                f"{b}.mlp.fc2.weight": (dim, 4 * dim),
                f"{b}.mlp.fc2.bias": (dim,),
            }
        )
    return s


def _random(shapes, dtype=torch.float32, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return {
        k: (torch.tensor(7) if v == () else torch.randn(v, generator=gen).to(dtype))
        for k, v in shapes.items()
    }


@pytest.mark.parametrize(
    ("outer", "prefix"), [("state_dict", "module.point_encoder."), ("model", "point_encoder.")]
)
def test_ulip2_pointbert_checkpoint_loads_strictly(tmp_path, outer, prefix):
    cfg = PointEncoderConfig(
        trans_dim=48, depth=2, num_heads=4, encoder_dims=64, num_group=8, group_size=8
    )
    weights = _random(ulip_pointbert_shapes(48, 2, 64))
    blob = {prefix + k: v for k, v in weights.items()}
    # The rest of a ULIP-2 checkpoint: projection heads and other towers, ignored.
    blob["module.pc_projection"] = torch.randn(96, 32)
    blob["module.logit_scale"] = torch.tensor(1.0)
    path = tmp_path / "pointbert_ulip2.pt"
    torch.save({outer: blob, "epoch": 10}, path)
    module = PointBERT(config=cfg)
    assert set(module.state_dict()) == set(weights)
    load_ulip2_pointbert(module, path)
    for k, v in module.state_dict().items():
        assert torch.equal(v, weights[k]), k


def test_ulip2_mismatch_names_file_and_key(tmp_path):
    weights = _random(ulip_pointbert_shapes(48, 2, 64))
    weights["reduce_dim.weight"] = torch.randn(48, 32)
    del weights["norm.bias"]
    path = tmp_path / "bad.pt"
    torch.save({"state_dict": {"module.point_encoder." + k: v for k, v in weights.items()}}, path)
    cfg = PointEncoderConfig(
        trans_dim=48, depth=2, num_heads=4, encoder_dims=64, num_group=8, group_size=8
    )
    with pytest.raises(ValueError, match=r"bad\.pt.*norm\.bias.*reduce_dim\.weight"):
        load_ulip2_pointbert(PointBERT(config=cfg), path)


def vqvae_encoder_shapes(ch, latent=8) -> dict[str, tuple[int, ...]]:
    """``VQVAE3D.Encoder`` with num_res_blocks=2, num_res_blocks_middle=2 (ShapeLLM-Omni)."""
    s = {"Encoder.input_layer.weight": (ch[0], 1, 3, 3, 3), "Encoder.input_layer.bias": (ch[0],)}

    def res(prefix, c):
        s.update(
            {
                f"{prefix}.norm1.weight": (c,),
                f"{prefix}.norm1.bias": (c,),
                f"{prefix}.norm2.weight": (c,),
                f"{prefix}.norm2.bias": (c,),
                f"{prefix}.conv1.weight": (c, c, 3, 3, 3),
                f"{prefix}.conv1.bias": (c,),
                f"{prefix}.conv2.weight": (c, c, 3, 3, 3),
                f"{prefix}.conv2.bias": (c,),
            }
        )

    i = 0
    for level, c in enumerate(ch):
        for _ in range(2):
            res(f"Encoder.blocks.{i}", c)
            i += 1
        if level < len(ch) - 1:
            s[f"Encoder.blocks.{i}.conv.weight"] = (ch[level + 1], c, 2, 2, 2)
            s[f"Encoder.blocks.{i}.conv.bias"] = (ch[level + 1],)
            i += 1
    for m in range(2):
        res(f"Encoder.middle_block.{m}", ch[-1])
    s.update(
        {
            "Encoder.out_layer.0.weight": (ch[-1],),
            "Encoder.out_layer.0.bias": (ch[-1],),
            "Encoder.out_layer.2.weight": (2 * latent, ch[-1], 3, 3, 3),
            "Encoder.out_layer.2.bias": (2 * latent,),
        }
    )
    return s


def test_shapellm_vqvae_bin_loads_encoder_strictly(tmp_path):
    ch = (8, 16, 32)  # the real file has (32, 128, 512); the layout is the same
    enc_shapes = vqvae_encoder_shapes(ch)
    weights = _random(enc_shapes, dtype=torch.float16)  # use_fp16=True in ShapeLLM-Omni
    blob = dict(weights)
    blob["Decoder.input_layer.weight"] = torch.randn(ch[-1], 8, 3, 3, 3)
    blob["vq.embeddings.weight"] = torch.randn(64, 32)
    path = tmp_path / "3DVQVAE.bin"
    torch.save(blob, path)
    module = VoxelVQVAEEncoder(
        config=VoxelEncoderConfig(channels=ch, num_res_blocks=2, num_res_blocks_middle=2)
    )
    assert {"Encoder." + k for k in module.state_dict()} == set(enc_shapes)
    load_shapellm_vqvae_encoder(module, path)
    for k, v in module.state_dict().items():
        assert v.dtype == torch.float32 and torch.equal(v, weights["Encoder." + k].float()), k
    out = module(torch.zeros(1, 1, 64, 64, 64))
    assert out[16].shape == (1, 32, 16, 16, 16)


def test_vqvae_wrong_file_is_explained(tmp_path):
    path = tmp_path / "other.bin"
    torch.save({"foo.weight": torch.zeros(1)}, path)
    module = VoxelVQVAEEncoder(config=VoxelEncoderConfig(channels=(8, 16, 32)))
    with pytest.raises(ValueError, match="Encoder"):
        load_shapellm_vqvae_encoder(module, path)
    with pytest.raises(FileNotFoundError):
        load_shapellm_vqvae_encoder(module, tmp_path / "missing.bin")
