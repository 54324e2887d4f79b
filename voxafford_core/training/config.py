"""Training configuration: one dataclass per stage, nested in :class:`TrainConfig`.

A config file (YAML or JSON) holds a dict of :class:`TrainConfig` fields; ``key=value``
overrides on the command line address nested fields with dots (``stage2.steps=50``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from voxafford_core.config import check_choice, check_positive, check_range, from_dict, param
from voxafford_core.data.instructions import INSTRUCTION_STYLES
from voxafford_core.modeling.config import LLM_INPUTS, PRESENCE_INPUTS, FusionConfig

# How a training cloud is cut to the model's point count (StageConfig.sampling).
SAMPLINGS = ("random", "fps")

STAGES = (0, 1, 2)


@dataclass
class Stage0Config:
    """Stage 0: pretrain the encoders that have no pretrained weights here, then freeze them.

    The voxel VQVAE encoder learns occupancy reconstruction (with a small decoder, thrown away
    afterwards); PointBERT learns category classification of the procedural shapes.
    """

    vqvae_steps: int = param(200, description="VQVAE occupancy-reconstruction steps (0 skips)")
    vqvae_batch_size: int = param(4, description="occupancy grids per step and process")
    vqvae_lr: float = param(2e-3, description="AdamW learning rate of the VQVAE pretraining")
    vqvae_pos_weight: float = param(
        8.0, description="BCE weight of occupied cells (occupancy is sparse)"
    )
    pointbert_steps: int = param(200, description="PointBERT classification steps (0 skips)")
    pointbert_batch_size: int = param(16, description="clouds per step and process")
    pointbert_lr: float = param(1e-3, description="AdamW learning rate of PointBERT pretraining")

    def __post_init__(self) -> None:
        owner = "Stage0Config"
        for name in ("vqvae_steps", "pointbert_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{owner}.{name} must be >= 0, got {getattr(self, name)}")
        for name in (
            "vqvae_batch_size",
            "vqvae_lr",
            "vqvae_pos_weight",
            "pointbert_batch_size",
            "pointbert_lr",
        ):
            check_positive(owner, name, getattr(self, name))


@dataclass
class StageConfig:
    """One optimisation stage of the VoxAfford model (stage 1 or stage 2)."""

    steps: int = param(100, description="optimizer steps (0 skips the stage)")
    batch_size: int = param(4, description="point clouds per step and process")
    queries_per_shape: int = param(
        4,
        description="queries (parts or affordances) of each point cloud in a step; several "
        "queries of one shape make the decoder depend on the query, not on the shape alone",
    )
    lr: float = param(3e-4, description="peak AdamW learning rate")
    weight_decay: float = param(0.0, description="AdamW weight decay")
    warmup_steps: int = param(10, description="linear warm-up steps, then cosine decay to lr_min")
    lr_min_ratio: float = param(0.1, description="final learning rate as a fraction of lr")
    grad_clip: float = param(1.0, description="gradient-norm clip (0 disables)")
    prompt: str = param(
        "llm",
        description="stage 1 only: 'llm' (part queries through the LLM path) or "
        "'part_embedding' (a learned prompt per part: pretrains f_PB and f_AFD to segment "
        "what a prompt names, as SAM is pretrained before LISA)",
    )
    frozen_groups: tuple[str, ...] = param(
        description="parameter groups this stage leaves as they are, e.g. point_backbone and "
        "decoder: a stage-2 run then fits only the query path to a decoder pretrained in stage 1",
        factory=tuple,
    )
    query_lr_scale: float = param(
        1.0,
        description="learning rate of the query path (LoRA, <AFF_j> embeddings, scene and "
        "token projections, affordance prompt) as a fraction of lr; small values keep the "
        "prompts of different queries apart while f_PB and f_AFD learn to read them",
    )
    injection_lr_scale: float = param(
        0.0,
        description="learning rate of the feature injection (Eq. 5) as a fraction of lr (0: "
        "query_lr_scale's); its f_zero starts at zero, and at 0.1 x lr it had moved to a weight "
        "norm of 0.06 after 600 steps (0.58 at 1.0)",
    )
    lambda_ce: float = param(1.0, description="weight of the answer cross-entropy (stage 2)")
    lambda_align: float = param(
        0.0,
        description="stage 2 only: weight of the prompt alignment, the mean squared distance "
        "of each query's affordance prompt to the stage-1 prompt of the part(s) that carry its "
        "affordance (CATEGORY_AFFORDANCES); a per-query target that keeps the query path from "
        "giving every query the same prompt (0: the paper's loss alone)",
    )
    fit_prompt_head: bool = param(
        False,
        description="stage 2 only: start by fitting the token projection's last layer by "
        "least squares so that each query's prompt begins at the stage-1 prompt of its "
        "affordance's parts (a linear probe before fine-tuning, LP-FT)",
    )
    text_fit_instructions: int = param(
        0,
        description="stage 2 with fit_prompt_head: train the whole token projection first on "
        "this many freshly drawn training instructions, text only (their affordance-token "
        "states depend on the instruction alone with llm_input: none), each toward the "
        "stage-1 prompt of its affordance's parts (0: fit only its last layer, by least "
        "squares on the prompt-fit shapes' queries)",
    )
    text_fit_steps: int = param(
        1500, description="stage 2 with text_fit_instructions: optimiser steps of that fit"
    )
    prompt_mean_share: float = param(
        0.0,
        description="stage 2 with fit_prompt_head: the share of the fitted prompt that starts "
        "in the token aggregation, as the plain mean of the enhanced tokens (0: a zero "
        "aggregation; the fusion then gets no gradient through the prompt at first)",
    )
    fit_fusion: bool = param(
        False,
        description="stage 2 with fit_prompt_head and prompt_mean_share > 0: then fit the "
        "fusion's W_j by least squares on the same queries, so that each query's enhanced "
        "tokens start to carry what its fitted prompt misses of its target, from the geometry "
        "they retrieve; opens the gates to 0.5 (otherwise W_j start at zero)",
    )
    unnamed_fraction: float = param(
        0.0,
        description="stage 2: the share of instructions that ask about 'the object' instead of "
        "naming its category (unname_object), so that the category must come from the geometry",
    )
    told_fraction: float = param(
        0.0,
        description="stage 2: the share of instructions that name no object (names_an_object: "
        "'grasp it by the handle') read with their category stated, as the predictor's category "
        "hint tells such requests ('... (the object is a mug).', with_category); also applied to "
        "the text fit's instructions and the presence head's, which share that draw",
    )
    negative_fraction: float = param(
        0.0,
        description="stage 2: the chance that each shape of a step is also asked, in the "
        "instructions' style, for an affordance its category never carries in the training "
        "data (never a held-out pair), with an all-zero target, so that the model learns to "
        "mark nothing where nothing affords the request (OpenAD's class-level mIoU^c takes "
        "each point's highest score over all 18 affordances)",
    )
    negative_style: str = param(
        "same",
        description="stage 2 with negative_fraction: the words of the negative requests, "
        "'same' (the instructions' style) or 'templates' (the templates' words only, so that "
        "no everyday request is ever answered with nothing)",
    )
    prompt_teacher: str = param(
        "",
        description="stage 2: stage 1's part-prompt file for lambda_align and fit_prompt_head "
        "('': OUTPUT/stage1/part_prompts.safetensors of this run); stage 1 with "
        "part_embedding: the prompts to start from, to continue an earlier stage 1 (with "
        "init_from its checkpoint; '': a fresh start)",
    )
    sampling: str = param(
        "random",
        description="how a cloud is cut to num_points: 'random' subsets or 'fps' "
        "(farthest-point sampling from a random first point, as the predictor samples)",
    )
    stretch: float = param(
        0.0,
        description="each training cloud stretched along x, y and z by its own random factors, "
        "log-uniform in [1/(1+stretch), 1+stretch], then centred and scaled back into the unit "
        "sphere (proportions nobody modelled: a longer handle, a squatter body); 0: off",
    )
    lambda_bce: float = param(2.0, description="weight of the per-point BCE")
    lambda_dice: float = param(0.5, description="weight of the dice loss")
    pos_weight: float = param(1.0, description="BCE weight of positive points (1: plain BCE)")

    def __post_init__(self) -> None:
        owner = "StageConfig"
        if self.steps < 0:
            raise ValueError(f"{owner}.steps must be >= 0, got {self.steps}")
        check_positive(owner, "batch_size", self.batch_size)
        check_positive(owner, "queries_per_shape", self.queries_per_shape)
        check_positive(owner, "lr", self.lr)
        if self.warmup_steps < 0:
            raise ValueError(f"{owner}.warmup_steps must be >= 0, got {self.warmup_steps}")
        check_range(owner, "lr_min_ratio", self.lr_min_ratio, 0.0, 1.0)
        check_positive(owner, "pos_weight", self.pos_weight)
        check_positive(owner, "query_lr_scale", self.query_lr_scale)
        check_choice(owner, "prompt", self.prompt, ("llm", "part_embedding"))
        check_choice(owner, "sampling", self.sampling, SAMPLINGS)
        check_range(owner, "prompt_mean_share", self.prompt_mean_share, 0.0, 0.99)
        check_range(owner, "unnamed_fraction", self.unnamed_fraction, 0.0, 1.0)
        check_range(owner, "told_fraction", self.told_fraction, 0.0, 1.0)
        check_range(owner, "negative_fraction", self.negative_fraction, 0.0, 1.0)
        check_range(owner, "stretch", self.stretch, 0.0, 1.0)
        check_choice(owner, "negative_style", self.negative_style, ("same", "templates"))
        if self.injection_lr_scale < 0:
            raise ValueError(
                f"{owner}.injection_lr_scale must be >= 0, got {self.injection_lr_scale}"
            )
        for name in (
            "weight_decay",
            "grad_clip",
            "lambda_ce",
            "lambda_bce",
            "lambda_dice",
            "lambda_align",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{owner}.{name} must be >= 0, got {getattr(self, name)}")


def _stage1_default() -> StageConfig:
    return StageConfig(steps=100, lr=1e-3, lambda_ce=0.0)


def _stage2_default() -> StageConfig:
    return StageConfig(steps=300, lr=3e-4)


@dataclass
class PresenceConfig:
    """The presence head, fitted on the frozen stage-2 model
    (:mod:`voxafford_core.training.presence`): a category classifier on the training clouds'
    point features and an affordance classifier on what the model makes of training
    instructions (``affordance_input``)."""

    affordance_input: str = param(
        "tokens",
        description="what the affordance classifier reads of a request: 'tokens', the "
        "projected affordance tokens T; 'llm_states', the LLM's <AFF_j> hidden states side "
        "by side (before the projection that stage 2 fits to the masks); 'sentence', the "
        "request's all-MiniLM-L6-v2 sentence embedding; 'tokens_sentence', T and that "
        "embedding side by side",
    )

    instructions: int = param(
        8000,
        description="training instructions the affordance classifier is fitted on (the same "
        "draw as stage2.text_fit_instructions when equal, whose LLM states are then reused)",
    )
    steps: int = param(1500, description="full-batch AdamW steps of each classifier")
    lr: float = param(1e-2, description="AdamW learning rate")
    weight_decay: float = param(1e-3, description="AdamW weight decay of the category classifier")
    affordance_weight_decays: tuple[float, ...] = param(
        (1e-3, 1e-2, 1e-1, 1.0),
        description="candidate weight decays of the affordance classifier; the one that "
        "carries best between the templates' words and the everyday grammar's is used (one "
        "candidate: used as it is)",
    )
    transfer_instructions: int = param(
        1000, description="instructions per grammar for choosing the affordance weight decay"
    )

    def __post_init__(self) -> None:
        owner = "PresenceConfig"
        check_choice(owner, "affordance_input", self.affordance_input, PRESENCE_INPUTS)
        for name in ("instructions", "steps", "lr", "transfer_instructions"):
            check_positive(owner, name, getattr(self, name))
        if self.weight_decay < 0:
            raise ValueError(f"{owner}.weight_decay must be >= 0, got {self.weight_decay}")
        if not self.affordance_weight_decays or min(self.affordance_weight_decays) < 0:
            raise ValueError(
                f"{owner}.affordance_weight_decays must be one or more values >= 0, got "
                f"{self.affordance_weight_decays!r}"
            )


@dataclass
class TrainConfig:
    """Everything one training run needs; a config file holds these fields."""

    preset: str = param(
        "small", description="model preset of voxafford_core.build (tiny, small, ...)"
    )
    use_fusion: bool = param(
        True, description="voxel-token fusion on (off: the paper's key ablation)"
    )
    llm_input: str = param(
        "point",
        description="what the LLM reads besides the instruction (AblationConfig.llm_input): "
        "'point' tokens (the paper), 'voxel', 'both' or 'none'",
    )
    llm_max_layers: int = param(
        0, description="keep only the first N LLM layers (0: all); a speed knob of the model config"
    )
    num_points: int = param(0, description="points per object the model sees (0: the preset's)")
    point_backbone_channels: tuple[int, ...] = param(
        description="f_PB's width per stage, one Point Transformer block each (empty: the "
        "preset's); more stages see further: each one has a quarter of the points",
        factory=tuple,
    )
    gate_bias_init: float = param(
        FusionConfig.gate_bias_init,
        description="initial b_j of the fusion's compatibility gates (-3: alpha_j = 0.05; 0: "
        "0.5). W_j starts at zero either way, so T_hat = T at the start; at -3 the gate also "
        "holds the fusion's output and its gradient to a twentieth",
    )
    model_seed: int = param(0, description="seed of the model's randomly initialised parts")
    init_from: str = param(
        "", description="checkpoint directory whose weights start the run (e.g. share stages 0-1)"
    )
    data_dir: str = param("", description="generated data root (holds affordancenet/, partnet/)")
    output_dir: str = param("runs/small", description="where stages, logs and the final model go")
    seed: int = param(
        0, description="seed of data order and dropout (per step, so resume is exact)"
    )
    include_partial: bool = param(True, description="train stage 2 on partial views as well")
    instructions: str = param(
        "templates",
        description="how stage 2 phrases its affordance instructions: 'templates' (a few dozen "
        "sentence templates, one phrase per affordance; three of those phrases are OpenAD "
        "open-set names) or 'natural' (voxafford_core.data.grammar: commands, questions and "
        "indirect requests as people type them, with and without the object's and the part's "
        "name, no open-set name; it leaves objects unnamed itself, so stage2.unnamed_fraction "
        "must be 0) or 'mixed' (each instruction one of the two, even odds; the same rule)",
    )
    hold_out_ood: bool = param(
        False,
        description="leave the out-of-distribution pairs (voxafford_core.data.affordances."
        "OOD_PAIRS, e.g. a mug's wrap_grasp) out of stage 2, so that evaluate --split ood "
        "measures pairs never trained on",
    )
    max_samples: int = param(0, description="use at most this many training samples (0: all)")
    mixed_precision: str = param("no", description="Accelerate mixed precision: 'no' or 'bf16'")
    cpu: bool = param(True, description="force CPU even where an accelerator is present")
    max_steps_per_run: int = param(
        0,
        description="stop a stage after this many steps in one call (0: run it to the end)",
    )
    log_every: int = param(10, description="log a line every N steps")
    save_every: int = param(50, description="write a resumable state every N steps")
    stage0: Stage0Config = param(description="encoder pretraining", factory=Stage0Config)
    stage1: StageConfig = param(
        description="part-segmentation pretraining", factory=_stage1_default
    )
    stage2: StageConfig = param(description="affordance training", factory=_stage2_default)
    presence: PresenceConfig = param(
        description="the presence head fitted after stage 2", factory=PresenceConfig
    )

    def __post_init__(self) -> None:
        owner = "TrainConfig"
        check_choice(owner, "mixed_precision", self.mixed_precision, ("no", "bf16"))
        check_choice(owner, "llm_input", self.llm_input, LLM_INPUTS)
        check_choice(owner, "instructions", self.instructions, INSTRUCTION_STYLES)
        if self.instructions != "templates" and self.stage2.unnamed_fraction > 0:
            raise ValueError(
                f"{owner}.instructions {self.instructions!r} leaves objects unnamed itself (a "
                "share of its instructions say 'it', 'this thing'); set "
                f"stage2.unnamed_fraction to 0, got {self.stage2.unnamed_fraction}"
            )
        check_range(owner, "gate_bias_init", self.gate_bias_init, -20.0, 20.0)
        if self.llm_max_layers < 0:
            raise ValueError(f"{owner}.llm_max_layers must be >= 0, got {self.llm_max_layers}")
        if self.num_points < 0:
            raise ValueError(
                f"{owner}.num_points must be >= 0 (0: the preset's), got {self.num_points}"
            )
        if self.max_steps_per_run < 0:
            raise ValueError(
                f"{owner}.max_steps_per_run must be >= 0, got {self.max_steps_per_run}"
            )
        if self.max_samples < 0:
            raise ValueError(f"{owner}.max_samples must be >= 0, got {self.max_samples}")
        check_positive(owner, "log_every", self.log_every)
        check_positive(owner, "save_every", self.save_every)
        self._check_stage_options()

    def _check_stage_options(self) -> None:
        """The options that belong to one stage, or need another option, set consistently."""
        s1, s2 = self.stage1, self.stage2
        if s1.lambda_align > 0:
            raise ValueError("stage1.lambda_align must be 0: prompt alignment is a stage-2 loss")
        if s1.fit_prompt_head or s1.fit_fusion or s1.unnamed_fraction or s1.told_fraction:
            raise ValueError(
                "stage1.fit_prompt_head, fit_fusion, unnamed_fraction and told_fraction are "
                "stage-2 options "
                "(stage 1 asks for parts by name)"
            )
        if s2.fit_fusion:
            if not (s2.fit_prompt_head and s2.prompt_mean_share > 0):
                raise ValueError(
                    "stage2.fit_fusion needs fit_prompt_head and prompt_mean_share > 0: the "
                    "fusion reaches the prompt through its token aggregation, which the head "
                    "fit sets"
                )
            if not self.use_fusion:
                raise ValueError("stage2.fit_fusion needs use_fusion: true")
        if s1.text_fit_instructions:
            raise ValueError("stage1.text_fit_instructions is a stage-2 option")
        if s1.negative_fraction:
            raise ValueError("stage1.negative_fraction is a stage-2 option")
        if s2.text_fit_instructions < 0 or s2.text_fit_steps < 1:
            raise ValueError(
                "stage2.text_fit_instructions must be >= 0 and text_fit_steps >= 1, got "
                f"{s2.text_fit_instructions} and {s2.text_fit_steps}"
            )
        if s2.text_fit_instructions:
            if not s2.fit_prompt_head:
                raise ValueError("stage2.text_fit_instructions needs fit_prompt_head: true")
            if self.llm_input != "none":
                raise ValueError(
                    "stage2.text_fit_instructions needs llm_input: none (with point tokens in "
                    "the LLM's input the token states depend on the cloud, not the text alone)"
                )

    def model_overrides(self) -> dict[str, Any]:
        """The overrides of :func:`voxafford_core.build.preset_config` this run asks for."""
        out: dict[str, Any] = {
            "seed": self.model_seed,
            "ablation": {"use_fusion": self.use_fusion, "llm_input": self.llm_input},
            "fusion": {"gate_bias_init": self.gate_bias_init},
        }
        if self.llm_max_layers:
            out["language_model"] = {"max_layers": self.llm_max_layers}
        if self.num_points:
            out["num_points"] = self.num_points
        if self.point_backbone_channels:
            channels = tuple(int(c) for c in self.point_backbone_channels)
            out["point_backbone"] = {"channels": channels, "blocks": (1,) * len(channels)}
        return out


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        if text.startswith("[") and text.endswith("]"):
            # A list of bare words, as a shell passes [lora,aff_tokens]: the words, as strings.
            return [_parse_value(w.strip()) for w in text[1:-1].split(",") if w.strip()]
        low = text.lower()
        if low in ("true", "false"):
            return low == "true"
        return text


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key=value`` strings (dotted keys for nested fields) to a config dict in place."""
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like key=value, e.g. stage2.steps=50")
        key, value = item.split("=", 1)
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {item!r}: {p!r} is not a nested config")
        node[parts[-1]] = _parse_value(value)
    return data


def load_config(path: str | Path | None, overrides: list[str] | None = None) -> TrainConfig:
    """Read a YAML or JSON config file (or start from defaults), apply overrides, validate."""
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file {path} does not exist; see configs/ for examples")
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError(f"{path} must hold a mapping of TrainConfig fields")
    apply_overrides(data, list(overrides or []))
    return from_dict(TrainConfig, data)
