"""Training config files and overrides, the loss terms and the learning-rate schedule."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import torch

from voxafford_core.training.config import StageConfig, TrainConfig, apply_overrides, load_config
from voxafford_core.training.losses import bce_loss, dice_loss, mask_losses
from voxafford_core.training.trainer import lr_at, step_seed

CONFIGS = Path(__file__).resolve().parents[3] / "configs"


def test_shipped_configs_load_and_validate():
    full = load_config(CONFIGS / "small.yaml")
    ablation = load_config(CONFIGS / "small_no_fusion.yaml")
    assert full.preset == ablation.preset == "small"
    assert full.use_fusion and not ablation.use_fusion
    # The ablation gets the same stage-2 budget as the full model, from the same stage 1; only
    # the fusion's own start (fit_fusion) has nothing to act on without it.
    assert full.stage2.fit_fusion and not ablation.stage2.fit_fusion
    assert dataclasses.replace(ablation.stage2, prompt_teacher="", fit_fusion=True) == full.stage2
    assert Path(ablation.stage2.prompt_teacher).parent == Path(full.output_dir) / "stage1"
    assert Path(ablation.init_from) == Path(full.output_dir) / "stage1" / "model"
    assert full.model_overrides()["ablation"] == {"use_fusion": True, "llm_input": "none"}
    assert ablation.model_overrides()["ablation"] == {"use_fusion": False, "llm_input": "none"}
    assert ablation.model_overrides()["language_model"] == {"max_layers": full.llm_max_layers}
    assert ablation.model_overrides()["point_backbone"] == full.model_overrides()["point_backbone"]


def test_overrides_reach_nested_fields_and_parse_types(tmp_path):
    cfg_file = tmp_path / "c.json"
    cfg_file.write_text('{"preset": "tiny", "stage2": {"steps": 7}}')
    cfg = load_config(
        cfg_file, ["stage2.lr=0.01", "use_fusion=false", "data_dir=/x", "stage1.steps=3"]
    )
    assert cfg.stage2.steps == 7 and cfg.stage2.lr == 0.01
    assert cfg.use_fusion is False and cfg.data_dir == "/x" and cfg.stage1.steps == 3
    wider = load_config(cfg_file, ["point_backbone_channels=[8,16,24]"])
    assert wider.model_overrides()["point_backbone"] == {
        "channels": (8, 16, 24),
        "blocks": (1, 1, 1),
    }
    from voxafford_core.build import build_voxafford

    model = build_voxafford("tiny", **wider.model_overrides())
    assert (
        model.config.point_backbone.channels == (8, 16, 24) and len(model.point_backbone.down) == 2
    )
    assert "point_backbone" not in cfg.model_overrides()
    opened = load_config(cfg_file, ["gate_bias_init=0.0"])
    model = build_voxafford("tiny", **opened.model_overrides())
    assert all(float(g.w.bias) == 0.0 for g in model.fusion.gates)
    assert float(build_voxafford("tiny", **cfg.model_overrides()).fusion.gates[0].w.bias) == -3.0
    with pytest.raises(ValueError, match="sampling"):
        load_config(cfg_file, ["stage2.sampling=grid"])
    blind = build_voxafford("tiny", **load_config(cfg_file, ["llm_input=none"]).model_overrides())
    assert blind.config.ablation.llm_input == "none" and not list(
        blind.scene_projector.parameters()
    )
    listed = load_config(cfg_file, ["stage2.frozen_groups=[lora, aff_tokens]"])
    assert listed.stage2.frozen_groups == ("lora", "aff_tokens")
    with pytest.raises(ValueError, match="key=value"):
        apply_overrides({}, ["stage2.steps"])
    with pytest.raises(ValueError, match="no fields"):
        load_config(None, ["stage2.stepz=3"])


def test_invalid_values_name_the_field():
    with pytest.raises(ValueError, match=r"StageConfig\.batch_size"):
        StageConfig(batch_size=0)
    with pytest.raises(ValueError, match=r"TrainConfig\.mixed_precision"):
        TrainConfig(mixed_precision="fp8")
    with pytest.raises(ValueError, match=r"TrainConfig\.llm_input"):
        TrainConfig(llm_input="image")
    with pytest.raises(ValueError, match=r"StageConfig\.lambda_dice"):
        StageConfig(lambda_dice=-1.0)
    with pytest.raises(ValueError, match=r"StageConfig\.injection_lr_scale"):
        StageConfig(injection_lr_scale=-1.0)
    with pytest.raises(ValueError, match=r"StageConfig\.prompt_mean_share"):
        StageConfig(prompt_mean_share=1.0)
    with pytest.raises(FileNotFoundError, match="configs/"):
        load_config("/nonexistent.yaml")


def test_dice_loss_hand_computed():
    # p = sigmoid(0) = 0.5 everywhere; t = [1, 0]: 1 - (2 * 0.5 + 1) / (1.0 + 1 + 1) = 1/3
    logits = torch.zeros(1, 2)
    target = torch.tensor([[1.0, 0.0]])
    assert dice_loss(logits, target).item() == pytest.approx(1.0 / 3.0)
    # A confident, exact prediction has (almost) no loss; the opposite one almost 1.
    big = torch.tensor([[30.0, -30.0]])
    assert dice_loss(big, target).item() == pytest.approx(0.0, abs=1e-6)
    assert dice_loss(-big, target).item() == pytest.approx(1.0 - 1.0 / 3.0, abs=1e-6)


def test_bce_loss_hand_computed():
    logits = torch.tensor([[0.0, 2.0]])
    target = torch.tensor([[1.0, 0.0]])
    expected = (math.log(2.0) + math.log(1.0 + math.exp(2.0))) / 2.0
    assert bce_loss(logits, target).item() == pytest.approx(expected, rel=1e-6)
    assert set(mask_losses(logits, target)) == {"bce", "dice"}
    # pos_weight scales the positive point's term only: (3 log 2 + log(1 + e^2)) / 2.
    weighted = (3.0 * math.log(2.0) + math.log(1.0 + math.exp(2.0))) / 2.0
    assert bce_loss(logits, target, pos_weight=3.0).item() == pytest.approx(weighted, rel=1e-6)


def test_lr_schedule_warms_up_then_decays_to_the_floor():
    kw = dict(lr=1.0, steps=110, warmup=10, min_ratio=0.1)
    assert lr_at(0, **kw) == pytest.approx(0.1)
    assert lr_at(9, **kw) == pytest.approx(1.0)
    assert lr_at(10, **kw) == pytest.approx(1.0)
    assert lr_at(60, **kw) == pytest.approx(0.55)
    assert lr_at(110, **kw) == pytest.approx(0.1)
    assert lr_at(5, lr=2.0, steps=10, warmup=0, min_ratio=0.0) == pytest.approx(1.0)


def test_step_seeds_differ_per_step_stage_and_rank():
    seeds = {step_seed(0, s, k, r) for s in (1, 2) for k in range(5) for r in (0, 1)}
    assert len(seeds) == 20
    assert step_seed(3, 2, 7, 1) == step_seed(3, 2, 7, 1)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["stage1.lambda_align=1"], "prompt alignment is a stage-2 loss"),
        (["stage1.fit_prompt_head=true"], "are stage-2 options"),
        (["stage1.unnamed_fraction=0.5"], "are stage-2 options"),
        (["stage1.told_fraction=0.5"], "are stage-2 options"),
        (["stage2.told_fraction=1.5"], "told_fraction"),
        (["stage2.fit_prompt_head=false"], "fit_fusion needs fit_prompt_head"),
        (["stage2.prompt_mean_share=0"], "fit_fusion needs fit_prompt_head"),
        (["use_fusion=false"], "fit_fusion needs use_fusion"),
        (["instructions=natural", "stage2.unnamed_fraction=0.5"], "'natural' leaves objects"),
        (["stage2.unnamed_fraction=0.5"], "'mixed' leaves objects unnamed itself"),
        (["stage1.text_fit_instructions=10"], "text_fit_instructions is a stage-2 option"),
        (["stage2.text_fit_steps=0"], "text_fit_steps >= 1"),
        (
            ["stage2.fit_prompt_head=false", "stage2.fit_fusion=false"],
            "text_fit_instructions needs fit_prompt_head",
        ),
        (["llm_input=point"], "text_fit_instructions needs llm_input: none"),
        (["stage1.negative_fraction=0.5"], "negative_fraction is a stage-2 option"),
        (["stage2.negative_fraction=1.5"], "negative_fraction"),
        (["stage2.negative_style=natural"], "negative_style"),
    ],
)
def test_options_of_the_wrong_stage_are_refused_when_the_config_is_read(overrides, message):
    # Before any model is built or any step taken, not minutes into a run.
    with pytest.raises(ValueError, match=message):
        load_config(CONFIGS / "small.yaml", overrides)
    load_config(CONFIGS / "small.yaml", ["use_fusion=false", "stage2.fit_fusion=false"])
