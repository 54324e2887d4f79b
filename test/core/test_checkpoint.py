"""Checkpoints: safetensors + config.json, exact round trip, strict loading with clear errors."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from voxafford_core.build import build_voxafford
from voxafford_core.checkpoint import load_checkpoint, save_checkpoint


def _perturbed_tiny(**overrides):
    model = build_voxafford("tiny", seed=3, **overrides)
    gen = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for _, p in model.named_parameters():
            if p.requires_grad:
                p.add_(0.1 * torch.randn(p.shape, generator=gen))
    return model.eval()


def test_round_trip_is_exact(tmp_path):
    model = _perturbed_tiny(ablation={"scales": (32, 64)})
    save_checkpoint(model, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json", "model.safetensors"]
    assert json.loads((tmp_path / "config.json").read_text())["config"]["ablation"]["scales"] == [
        32,
        64,
    ]
    loaded = load_checkpoint(tmp_path)
    assert loaded.config == model.config
    a, b = model.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    pts = torch.randn(1, 256, 3)
    with torch.no_grad():
        assert torch.equal(
            model(pts, ["grasp"], labels_text=False).logits,
            loaded(pts, ["grasp"], labels_text=False).logits,
        )


def test_checkpoint_holds_only_what_training_changes(tmp_path):
    model = _perturbed_tiny()
    # Pretend the pretrained parts come from their own files: they must then be left out.
    model.config.point_encoder.checkpoint = "ulip2.pt"
    model.config.voxel_encoder.checkpoint = "3DVQVAE.bin"
    model.config.language_model = dataclasses.replace(
        model.config.language_model, source="directory", path="llm"
    )
    keys = set(model.trainable_state_dict())
    assert not any(k.startswith(("point_encoder.", "voxel_encoder.")) for k in keys)
    llm = [k for k in keys if k.startswith("language_model.")]
    assert llm and all(
        "lora_" in k or k in ("language_model.aff_embed", "language_model.aff_out") for k in llm
    )
    # The tiny LLM is random (no source): its base weights must be carried.
    model.config.point_encoder.checkpoint = ""
    model.config.voxel_encoder.checkpoint = ""
    model.config.language_model = dataclasses.replace(model.config.language_model, source="random")
    full = set(model.trainable_state_dict())
    assert any(k.endswith("embed_tokens.weight") for k in full) and any(
        k.startswith("point_encoder.") for k in full
    )


def test_mismatches_name_file_and_key(tmp_path):
    model = _perturbed_tiny()
    save_checkpoint(model, tmp_path)
    weights = tmp_path / "model.safetensors"
    state = load_file(str(weights))
    key = "decoder.mask_token.weight"
    state[key] = torch.zeros(2, 7)
    save_file(state, str(weights))
    with pytest.raises(ValueError, match=rf"model\.safetensors.*{key}"):
        load_checkpoint(tmp_path)
    del state[key]
    state["decoder.extra"] = torch.zeros(1)
    save_file(state, str(weights))
    with pytest.raises(
        ValueError, match=r"missing keys.*mask_token.*unexpected keys.*decoder\.extra"
    ):
        load_checkpoint(tmp_path)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"config\.json"):
        load_checkpoint(tmp_path / "nothing")


def test_checkpoint_file_is_not_a_pickle(tmp_path):
    save_checkpoint(_perturbed_tiny(), tmp_path)
    head = (tmp_path / "model.safetensors").read_bytes()[:16]
    assert not head.startswith(b"\x80") and not head.startswith(
        b"PK"
    )  # neither pickle nor torch zip
