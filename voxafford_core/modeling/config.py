"""Configuration dataclasses of the VoxAfford model, one per paper component.

``VoxAffordConfig`` nests them; ``voxafford_core.config.to_dict`` / ``from_dict`` turn it into
the ``config.json`` a checkpoint carries, so a checkpoint rebuilds its own model. Every ablation
of the paper's Tables 4-7 is a field of :class:`AblationConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass

from voxafford_core.config import check_choice, check_positive, check_range, param

VOXEL_SCALES = (16, 32, 64)


def _check_int_tuple(owner: str, name: str, value: tuple, *, min_len: int = 1) -> None:
    if len(value) < min_len or not all(isinstance(v, int) and v > 0 for v in value):
        raise ValueError(
            f"{owner}.{name} must be a tuple of at least {min_len} positive ints, got {value!r}"
        )


@dataclass
class PointEncoderConfig:
    """f_pe: PointBERT (ULIP-2 layout), frozen; its tokens go into the LLM prompt."""

    checkpoint: str = param(
        "", description="ULIP-2 PointBERT .pt file; empty: random weights kept in our checkpoint"
    )
    trans_dim: int = param(384, description="transformer width of PointBERT")
    depth: int = param(12, description="number of PointBERT transformer blocks")
    num_heads: int = param(6, description="attention heads of PointBERT")
    encoder_dims: int = param(256, description="output width of the mini-PointNet group tokenizer")
    num_group: int = param(512, description="number of point groups (FPS centres) = point tokens")
    group_size: int = param(32, description="points per group (kNN)")

    def __post_init__(self) -> None:
        for name in ("trans_dim", "depth", "num_heads", "encoder_dims", "num_group", "group_size"):
            check_positive("PointEncoderConfig", name, getattr(self, name))
        if self.trans_dim % self.num_heads:
            raise ValueError(
                f"PointEncoderConfig.trans_dim ({self.trans_dim}) must be divisible by "
                f"num_heads ({self.num_heads})"
            )


@dataclass
class LanguageModelConfig:
    """The causal LM with LoRA and the K affordance tokens <AFF_0> ... <AFF_{K-1}>."""

    source: str = param(
        "random",
        description="where the LLM comes from: 'directory' (save_pretrained dir at path), "
        "'gguf_package' (a GGUF shipped in a Python package, cached as safetensors), "
        "'random' (built from the fields below, for tests)",
    )
    path: str = param("", description="local model directory when source is 'directory'")
    gguf_package: str = param(
        "", description="Python package holding the GGUF (source 'gguf_package')"
    )
    gguf_file: str = param("", description="GGUF file name inside that package")
    cache_dir: str = param(
        "",
        description="where a GGUF is cached as safetensors; "
        "empty: $VOXAFFORD_CACHE or ~/.cache/voxafford",
    )
    architecture: str = param(
        "llama", description="model family for source 'random': llama, phi3 or qwen3"
    )
    hidden_size: int = param(64, description="hidden width for source 'random'")
    num_layers: int = param(2, description="decoder layers for source 'random'")
    num_heads: int = param(4, description="attention heads for source 'random'")
    num_kv_heads: int = param(2, description="key/value heads for source 'random'")
    intermediate_size: int = param(128, description="MLP width for source 'random'")
    max_layers: int = param(
        0, description="keep only the first N decoder layers (0: all); a speed knob"
    )
    lora_r: int = param(32, description="LoRA rank (paper: 32)")
    lora_alpha: int = param(48, description="LoRA alpha (paper: 48)")
    lora_dropout: float = param(0.05, description="LoRA dropout")
    lora_targets: tuple[str, ...] = param(
        description="names of the attention projections that get LoRA adapters",
        factory=lambda: ("q_proj", "k_proj", "v_proj", "o_proj"),
    )
    preamble: str = param(
        "<|im_start|>system\nYou are a helpful assistant that finds affordance regions on 3D "
        "objects.<|im_end|>\n<|im_start|>user\nObject: ",
        description="prompt text before the point tokens (the cached scene prefix)",
    )
    query_template: str = param(
        "\n{query}<|im_end|>\n<|im_start|>assistant\n",
        description="prompt text after the point tokens; must contain {query}",
    )
    answer_template: str = param(
        "Sure, {tokens}.", description="the fixed answer; {tokens} becomes <AFF_0> ... <AFF_{K-1}>"
    )

    def __post_init__(self) -> None:
        owner = "LanguageModelConfig"
        check_choice(owner, "source", self.source, ("directory", "gguf_package", "random"))
        check_choice(owner, "architecture", self.architecture, ("llama", "phi3", "qwen3"))
        if self.source == "directory" and not self.path:
            raise ValueError(
                "LanguageModelConfig.path must name a model directory when source is 'directory'"
            )
        if self.source == "gguf_package" and not (self.gguf_package and self.gguf_file):
            raise ValueError(
                "LanguageModelConfig.gguf_package and gguf_file are required "
                "when source is 'gguf_package'"
            )
        for name in ("hidden_size", "num_layers", "num_heads", "num_kv_heads", "intermediate_size"):
            check_positive(owner, name, getattr(self, name))
        if self.max_layers < 0:
            raise ValueError(
                f"{owner}.max_layers must be >= 0 (0 keeps all), got {self.max_layers}"
            )
        check_positive(owner, "lora_r", self.lora_r)
        check_positive(owner, "lora_alpha", self.lora_alpha)
        check_range(owner, "lora_dropout", self.lora_dropout, 0.0, 0.99)
        if not self.lora_targets:
            raise ValueError(
                f"{owner}.lora_targets must name at least one module, e.g. ('q_proj',)"
            )
        if "{query}" not in self.query_template:
            raise ValueError(
                f"{owner}.query_template must contain '{{query}}', got {self.query_template!r}"
            )
        if "{tokens}" not in self.answer_template:
            raise ValueError(
                f"{owner}.answer_template must contain '{{tokens}}', got {self.answer_template!r}"
            )


@dataclass
class VoxelEncoderConfig:
    """The ShapeLLM-Omni VQVAE3D encoder (frozen), tapped at 64^3, 32^3 and 16^3."""

    checkpoint: str = param(
        "", description="3DVQVAE.bin; empty: random weights kept in our checkpoint"
    )
    resolution: int = param(64, description="occupancy grid side (ShapeLLM-Omni: 64)")
    channels: tuple[int, ...] = param(
        description="channels per level (ShapeLLM-Omni: 32, 128, 512)",
        factory=lambda: (32, 128, 512),
    )
    num_res_blocks: int = param(2, description="residual blocks per level")
    num_res_blocks_middle: int = param(2, description="residual blocks after the last level")
    latent_channels: int = param(8, description="latent channels of the (unused) output layer")

    def __post_init__(self) -> None:
        owner = "VoxelEncoderConfig"
        _check_int_tuple(owner, "channels", self.channels, min_len=3)
        if len(self.channels) != 3:
            raise ValueError(
                f"{owner}.channels must have 3 levels (64^3, 32^3, 16^3), got {self.channels}"
            )
        if self.resolution != 64:
            raise ValueError(
                f"{owner}.resolution must be 64 (scales 64^3, 32^3, 16^3), got {self.resolution}"
            )
        check_positive(owner, "num_res_blocks", self.num_res_blocks)
        if self.num_res_blocks_middle < 0:
            raise ValueError(
                f"{owner}.num_res_blocks_middle must be >= 0, got {self.num_res_blocks_middle}"
            )
        check_positive(owner, "latent_channels", self.latent_channels)


@dataclass
class FusionConfig:
    """Hierarchical voxel-token fusion (Sec. 3.1)."""

    num_heads: int = param(8, description="heads of the token-to-voxel cross-attention")
    voxel_keys: str = param(
        "occupied", description="attend over 'occupied' cells only (fast, sparse) or 'all' cells"
    )
    key_pos_embed: bool = param(
        True, description="add a Fourier embedding of cell centres to the keys"
    )
    gate_bias_init: float = param(
        -3.0, description="initial b_j of the compatibility gate (sigmoid(-3) = 0.05)"
    )

    def __post_init__(self) -> None:
        check_positive("FusionConfig", "num_heads", self.num_heads)
        check_choice("FusionConfig", "voxel_keys", self.voxel_keys, ("occupied", "all"))
        check_range("FusionConfig", "gate_bias_init", self.gate_bias_init, -20.0, 20.0)


@dataclass
class PropagationConfig:
    """Affordance-aware spatial propagation (Sec. 3.2): prompt and feature injection."""

    num_heads: int = param(8, description="heads of the prompt and injection cross-attentions")

    def __post_init__(self) -> None:
        check_positive("PropagationConfig", "num_heads", self.num_heads)


@dataclass
class PointBackboneConfig:
    """f_PB: Point Transformer (Zhao et al.) U-Net giving dense point features F."""

    channels: tuple[int, ...] = param(description="width per stage", factory=lambda: (64, 128))
    blocks: tuple[int, ...] = param(
        description="Point Transformer blocks per stage", factory=lambda: (1, 1)
    )
    stride: int = param(4, description="down-sampling ratio between stages")
    k: int = param(16, description="neighbours of each point in the vector attention")

    def __post_init__(self) -> None:
        owner = "PointBackboneConfig"
        _check_int_tuple(owner, "channels", self.channels)
        _check_int_tuple(owner, "blocks", self.blocks)
        if len(self.blocks) != len(self.channels):
            raise ValueError(
                f"{owner}.blocks {self.blocks} needs one entry per stage in {self.channels}"
            )
        check_positive(owner, "stride", self.stride)
        check_positive(owner, "k", self.k)


@dataclass
class DecoderConfig:
    """f_AFD: SAM two-way transformer giving per-point logits; ``dim`` is shared downstream."""

    dim: int = param(256, description="width of tokens, point features, fusion and decoder")
    depth: int = param(2, description="two-way transformer blocks (3D-ADLLM: 2)")
    num_heads: int = param(8, description="attention heads")
    mlp_dim: int = param(1024, description="MLP width inside the two-way blocks")
    attention_downsample_rate: int = param(
        2, description="SAM's token-to-point attention down-sampling"
    )

    def __post_init__(self) -> None:
        owner = "DecoderConfig"
        for name in ("dim", "depth", "num_heads", "mlp_dim", "attention_downsample_rate"):
            check_positive(owner, name, getattr(self, name))
        if (
            self.dim % self.num_heads
            or (self.dim // self.attention_downsample_rate) % self.num_heads
        ):
            raise ValueError(
                f"{owner}.dim ({self.dim}) and dim / attention_downsample_rate must be divisible "
                f"by num_heads ({self.num_heads})"
            )


LLM_INPUTS = ("point", "voxel", "both", "none")
#: What the presence head's affordance classifier can read of a request
#: (:attr:`VoxAffordConfig.presence_input`).
PRESENCE_INPUTS = ("tokens", "llm_states", "sentence", "tokens_sentence")


@dataclass
class AblationConfig:
    """The switches of the paper's Tables 4-7; the defaults are the full VoxAfford."""

    llm_input: str = param(
        "point",
        description="LLM scene input: 'point', 'voxel' or 'both' (Table 4), or 'none': the LLM "
        "reads the instruction only, and geometry reaches the tokens through the fusion alone",
    )
    use_fusion: bool = param(True, description="voxel-token fusion on; off: t_hat = t (Table 5)")
    use_injection: bool = param(True, description="feature injection on; off: F_hat = F (Table 5)")
    aggregation: str = param(
        "attention", description="prompt aggregation: 'attention' or 'concat' (Table 5)"
    )
    gate: str = param(
        "compatibility", description="'compatibility' gate or 'direct_add' (alpha = 1) (Table 5)"
    )
    prompt_tokens: str = param(
        "enhanced", description="tokens of the prompt: 'enhanced' (T_hat) or 'original' (T)"
    )
    injection_tokens: str = param(
        "original", description="tokens injected: 'original' (T) or 'enhanced' (T_hat)"
    )
    scales: tuple[int, ...] = param(
        description="voxel scale of each affordance token; its length is K (Table 7)",
        factory=lambda: (16, 32, 64),
    )

    def __post_init__(self) -> None:
        owner = "AblationConfig"
        check_choice(owner, "llm_input", self.llm_input, LLM_INPUTS)
        check_choice(owner, "aggregation", self.aggregation, ("attention", "concat"))
        check_choice(owner, "gate", self.gate, ("compatibility", "direct_add"))
        check_choice(owner, "prompt_tokens", self.prompt_tokens, ("enhanced", "original"))
        check_choice(owner, "injection_tokens", self.injection_tokens, ("original", "enhanced"))
        if not self.scales or any(s not in VOXEL_SCALES for s in self.scales):
            raise ValueError(
                f"{owner}.scales must be a non-empty tuple of {VOXEL_SCALES}, got {self.scales!r}"
            )


@dataclass
class VoxAffordConfig:
    """The whole model; a checkpoint's ``config.json`` holds it as a dict under ``"config"``."""

    point_encoder: PointEncoderConfig = param(description="f_pe", factory=PointEncoderConfig)
    language_model: LanguageModelConfig = param(
        description="LLM + LoRA", factory=LanguageModelConfig
    )
    voxel_encoder: VoxelEncoderConfig = param(
        description="VQVAE encoder", factory=VoxelEncoderConfig
    )
    fusion: FusionConfig = param(description="voxel-token fusion", factory=FusionConfig)
    propagation: PropagationConfig = param(
        description="spatial propagation", factory=PropagationConfig
    )
    point_backbone: PointBackboneConfig = param(description="f_PB", factory=PointBackboneConfig)
    decoder: DecoderConfig = param(description="f_AFD", factory=DecoderConfig)
    ablation: AblationConfig = param(description="paper ablations", factory=AblationConfig)
    num_points: int = param(
        2048, description="points per object the model sees (the predictor resamples)"
    )
    normalize_input: bool = param(
        True, description="centre and scale input points into the unit sphere"
    )
    seed: int = param(
        0, description="seed of randomly initialised parts, so a rebuild is identical"
    )
    presence_categories: tuple[str, ...] = param(
        (),
        description="the categories of the presence head, which says whether the object affords "
        "a request at all (empty: no head; fitted after stage 2 by "
        "voxafford_core.training.presence)",
    )
    presence_input: str = param(
        "tokens",
        description="what the presence head's affordance classifier reads of a request: "
        "'tokens', the projected affordance tokens T (K x decoder.dim); 'llm_states', the "
        "LLM's own <AFF_j> hidden states side by side (K x the LLM's hidden size); 'sentence', "
        "the request's all-MiniLM-L6-v2 embedding (384); 'tokens_sentence', T and that "
        "embedding side by side",
    )

    def __post_init__(self) -> None:
        check_positive("VoxAffordConfig", "num_points", self.num_points)
        check_choice("VoxAffordConfig", "presence_input", self.presence_input, PRESENCE_INPUTS)
        if self.point_encoder.group_size > self.num_points:
            raise ValueError(
                f"PointEncoderConfig.group_size ({self.point_encoder.group_size}) must be <= "
                f"VoxAffordConfig.num_points ({self.num_points})"
            )
        if (
            self.decoder.dim % self.fusion.num_heads
            or self.decoder.dim % self.propagation.num_heads
        ):
            raise ValueError(
                f"DecoderConfig.dim ({self.decoder.dim}) must be divisible by "
                f"FusionConfig.num_heads ({self.fusion.num_heads}) and "
                f"PropagationConfig.num_heads ({self.propagation.num_heads})"
            )

    @property
    def num_aff_tokens(self) -> int:
        """K, the number of affordance tokens (one per entry of ``ablation.scales``)."""
        return len(self.ablation.scales)
