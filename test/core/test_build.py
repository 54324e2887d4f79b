"""The preset registry and building models offline."""

from __future__ import annotations

import pytest
import torch

from voxafford_core.build import PRESETS, build_voxafford, preset_config
from voxafford_core.modeling.config import LanguageModelConfig
from voxafford_core.modeling.llm_source import load_causal_lm


def test_registry_has_the_presets():
    assert {"paper", "paper_qwen3", "small", "tiny"} <= set(PRESETS)
    paper = preset_config("paper")
    assert (paper.language_model.lora_r, paper.language_model.lora_alpha) == (32, 48)
    assert paper.voxel_encoder.channels == (32, 128, 512) and paper.point_encoder.num_group == 512
    assert "Phi-4-mini-instruct" in paper.language_model.path
    assert "Qwen3" in preset_config("paper_qwen3").language_model.path


def test_unknown_preset_and_override_are_rejected():
    with pytest.raises(ValueError, match="unknown preset"):
        build_voxafford("huge")
    with pytest.raises(ValueError, match="unknown override"):
        preset_config("tiny", colour="red")
    with pytest.raises(ValueError, match="aggregation"):
        preset_config("tiny", ablation={"aggregation": "sum"})


def test_overrides_merge_into_the_preset():
    cfg = preset_config("tiny", ablation={"use_fusion": False}, num_points=128)
    assert (
        cfg.ablation.use_fusion is False
        and cfg.ablation.gate == "compatibility"
        and cfg.num_points == 128
    )


def test_tiny_is_deterministic_per_seed():
    a, b, c = build_voxafford("tiny"), build_voxafford("tiny"), build_voxafford("tiny", seed=1)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


@pytest.mark.parametrize(
    ("arch", "targets"), [("phi3", ("qkv_proj", "o_proj")), ("qwen3", ("q_proj", "v_proj"))]
)
def test_other_llm_families_build(arch, targets):
    model = build_voxafford("tiny", language_model={"architecture": arch, "lora_targets": targets})
    lora = [n for n, _ in model.named_parameters() if "lora_A" in n]
    assert lora and all(any(t in n for t in targets) for n in lora)
    assert model(torch.randn(1, 256, 3), ["grasp"], labels_text=True).logits.shape == (1, 256)


def test_wrong_lora_targets_are_explained():
    with pytest.raises(ValueError, match="lora_targets"):
        build_voxafford("tiny", language_model={"lora_targets": ("nonexistent_proj",)})


def test_llm_saved_with_save_pretrained_loads_from_its_directory(tmp_path):
    cfg = preset_config("tiny").language_model
    torch.manual_seed(0)
    lm, tok = load_causal_lm(cfg)
    lm.save_pretrained(tmp_path)
    tok.save_pretrained(tmp_path)
    model = build_voxafford(
        "tiny",
        language_model={
            "source": "directory",
            "path": str(tmp_path),
            "lora_targets": ("q_proj", "v_proj"),
        },
    )
    base = model.language_model.llm.get_base_model()
    assert torch.equal(
        base.get_input_embeddings().weight[: lm.config.vocab_size], lm.get_input_embeddings().weight
    )
    assert model.language_model.tokenizer("grasp")["input_ids"] == tok("grasp")["input_ids"]
    assert model(torch.randn(1, 256, 3), ["grasp"], labels_text=False).logits.shape == (1, 256)


def test_missing_paper_weights_raise_file_not_found(tmp_path, monkeypatch):
    monkeypatch.setenv("VOXAFFORD_MODELS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="pointbert_ulip2"):
        build_voxafford("paper")
    with pytest.raises(FileNotFoundError, match="Phi-4-mini-instruct"):
        load_causal_lm(preset_config("paper").language_model)


def test_missing_gguf_package_is_explained(tmp_path):
    cfg = LanguageModelConfig(
        source="gguf_package",
        gguf_package="no_such_pkg_xyz",
        gguf_file="x.gguf",
        cache_dir=str(tmp_path),
    )
    with pytest.raises(FileNotFoundError, match="no_such_pkg_xyz"):
        load_causal_lm(cfg)


@pytest.mark.slow
def test_small_preset_builds_offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("TRANSFORMERS_OFFLINE", "1")
    model = build_voxafford("small")
    lm = model.language_model
    assert lm.hidden_size == 576 and type(lm.llm.get_base_model()).__name__ == "LlamaForCausalLM"
    assert lm.tokenizer.convert_ids_to_tokens(lm.aff_ids) == ["<AFF_0>", "<AFF_1>", "<AFF_2>"]
    with torch.no_grad():
        out = model(torch.randn(1, 2048, 3), ["grasp the mug by its handle"], labels_text=False)
    assert out.logits.shape == (1, 2048) and torch.isfinite(out.logits).all()
