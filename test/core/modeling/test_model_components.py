"""Each paper component on its own: shapes and the identity-at-initialisation paths."""

from __future__ import annotations

import pytest
import torch

from voxafford_core.modeling.config import (
    DecoderConfig,
    FusionConfig,
    PointBackboneConfig,
    PointEncoderConfig,
    VoxelEncoderConfig,
)
from voxafford_core.modeling.decoder import AffordanceDecoder
from voxafford_core.modeling.fusion import CompatibilityGate, VoxelTokenFusion
from voxafford_core.modeling.point_backbone import PointTransformer
from voxafford_core.modeling.point_encoder import PointBERT
from voxafford_core.modeling.propagation import AffordancePrompt, FeatureInjection
from voxafford_core.modeling.voxel_encoder import VoxelVQVAEEncoder
from voxafford_core.point_ops import voxelize

D = 32


def _voxels(batch=2):
    torch.manual_seed(0)
    pts = torch.rand(batch, 300, 3) - 0.5
    occ = voxelize(pts, 64)
    enc = VoxelVQVAEEncoder(
        config=VoxelEncoderConfig(channels=(8, 8, 16), num_res_blocks=1, num_res_blocks_middle=1)
    )
    with torch.no_grad():
        return enc(occ), occ, enc.scale_channels


def test_point_encoder_shapes():
    torch.manual_seed(0)
    cfg = PointEncoderConfig(
        trans_dim=32, depth=1, num_heads=2, encoder_dims=32, num_group=16, group_size=8
    )
    tokens, centres = PointBERT(config=cfg).eval()(torch.randn(2, 128, 3))
    assert tokens.shape == (2, 17, 32) and centres.shape == (2, 16, 3)


def test_voxel_encoder_taps_three_scales():
    feats, _, ch = _voxels()
    assert {k: tuple(v.shape) for k, v in feats.items()} == {
        64: (2, 8, 64, 64, 64),
        32: (2, 8, 32, 32, 32),
        16: (2, 16, 16, 16, 16),
    }
    assert ch == {64: 8, 32: 8, 16: 16}


def test_fusion_is_identity_at_init_and_gate_starts_near_zero():
    feats, occ, ch = _voxels()
    for gate in ("compatibility", "direct_add"):
        torch.manual_seed(0)
        fusion = VoxelTokenFusion(
            config=FusionConfig(num_heads=4),
            dim=D,
            scales=(16, 32, 64),
            scale_channels=ch,
            gate=gate,
        )
        t = torch.randn(2, 3, D)
        t_hat, alpha = fusion(t, fusion.prepare(feats, occ))
        assert torch.equal(t_hat, t)
        expected = (
            torch.sigmoid(torch.tensor(-3.0)) if gate == "compatibility" else torch.tensor(1.0)
        )
        assert torch.allclose(alpha, expected.expand(2, 3))


def test_fusion_equation_3_after_training_moves_weights():
    feats, occ, ch = _voxels()
    torch.manual_seed(0)
    fusion = VoxelTokenFusion(
        config=FusionConfig(num_heads=4),
        dim=D,
        scales=(16, 32, 64),
        scale_channels=ch,
        gate="direct_add",
    )
    with torch.no_grad():
        for w in fusion.W:
            w.weight.normal_()
    t = torch.randn(2, 3, D)
    t_hat, _ = fusion(t, fusion.prepare(feats, occ))
    assert not torch.allclose(t_hat, t)
    # Token j only sees its own scale: changing the 64^3 features moves token 2 only.
    feats2 = dict(feats)
    feats2[64] = feats[64] + torch.randn_like(feats[64])
    t_hat2, _ = fusion(t, fusion.prepare(feats2, occ))
    assert torch.equal(t_hat2[:, :2], t_hat[:, :2]) and not torch.allclose(
        t_hat2[:, 2], t_hat[:, 2]
    )


def test_compatibility_gate_is_sigmoid_of_linear_form():
    torch.manual_seed(0)
    gate = CompatibilityGate(dim=D, bias_init=-3.0)
    with torch.no_grad():
        gate.w.weight.normal_()
    t, g = torch.randn(4, D), torch.randn(4, D)
    expected = torch.sigmoid(
        gate.w.weight @ torch.cat([gate.f_s(t), gate.f_g(g)], -1).T + gate.w.bias[:, None]
    ).T
    assert torch.allclose(gate(t, g), expected, atol=1e-6)


def test_feature_injection_is_identity_at_init():
    torch.manual_seed(0)
    inj = FeatureInjection(dim=D, num_heads=4)
    f, t = torch.randn(2, 50, D), torch.randn(2, 3, D)
    assert torch.equal(inj(f, t), f)
    with torch.no_grad():
        inj.f_zero.weight.normal_()
    assert not torch.allclose(inj(f, t), f)


def test_affordance_prompt_attention_and_concat():
    torch.manual_seed(0)
    t, t_hat = torch.randn(2, 3, D), torch.randn(2, 3, D)
    attn = AffordancePrompt(dim=D, num_heads=4, num_tokens=3, aggregation="attention")
    p = attn(t, t_hat)
    q = attn.f_q(t.mean(1, keepdim=True))
    assert p.shape == (2, 1, D)
    assert torch.allclose(p, attn.norm(q + attn.cross_attn(q, t_hat, t_hat)), atol=1e-6)
    cat = AffordancePrompt(dim=D, num_heads=4, num_tokens=3, aggregation="concat")
    expected = cat.norm(
        cat.f_q(t.mean(1, keepdim=True)) + cat.concat_proj(t_hat.reshape(2, 1, 3 * D))
    )
    assert torch.allclose(cat(t, t_hat), expected, atol=1e-6)
    assert not hasattr(cat, "cross_attn")
    # The stage-2 start: LayerNorm(mean T) while T_hat == T, and half of it read from T_hat.
    w, b = 1.0 + 0.1 * torch.randn(D), 0.1 * torch.randn(D)
    for prompt in (attn, cat):
        prompt.reset_to_identity(w, b, share=0.5)
        start = torch.nn.functional.layer_norm(t.mean(1, keepdim=True), (D,), w, b)
        assert torch.allclose(prompt(t, t), start, atol=1e-5)
        moved = torch.nn.functional.layer_norm(
            0.5 * t.mean(1, keepdim=True) + 0.5 * t_hat.mean(1, keepdim=True), (D,), w, b
        )
        assert torch.allclose(prompt(t, t_hat), moved, atol=1e-5)
        prompt.reset_to_identity(w, b)  # share 0: the prompt tokens do not count at first
        assert torch.allclose(prompt(t, t_hat), start, atol=1e-5)
    with pytest.raises(ValueError, match="share"):
        attn.reset_to_identity(w, b, share=1.0)


def test_point_backbone_and_decoder_shapes():
    torch.manual_seed(0)
    pts = torch.randn(2, 128, 3)
    f = PointTransformer(
        config=PointBackboneConfig(channels=(16, 32, 32), blocks=(1, 1, 1), stride=4, k=8),
        out_dim=D,
    )(pts)
    assert f.shape == (2, 128, D)
    dec = AffordanceDecoder(config=DecoderConfig(dim=D, depth=2, num_heads=4, mlp_dim=64))
    logits = dec(torch.randn(2, 1, D), f, pts)
    assert logits.shape == (2, 128) and torch.isfinite(logits).all()
