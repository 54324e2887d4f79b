"""VoxAfford composed from its parts (paper Fig. 2).

``encode_scene`` does everything that does not depend on the query; ``decode`` runs one or
many queries over an encoded scene; ``forward`` is both in one call, the training API.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import nn

from voxafford_core.modeling.common import MLP
from voxafford_core.modeling.config import VoxAffordConfig
from voxafford_core.modeling.decoder import AffordanceDecoder
from voxafford_core.modeling.fusion import VoxelMemory, VoxelTokenFusion
from voxafford_core.modeling.language_model import AffordanceLanguageModel, SuffixBatch
from voxafford_core.modeling.point_backbone import PointTransformer
from voxafford_core.modeling.point_encoder import PointBERT
from voxafford_core.modeling.presence import PresenceHead
from voxafford_core.modeling.propagation import AffordancePrompt, FeatureInjection
from voxafford_core.modeling.state import load_state_strict
from voxafford_core.modeling.voxel_encoder import VoxelVQVAEEncoder
from voxafford_core.point_ops import normalize_unit_sphere, sample_voxel_features, voxelize

# Which top-level parts each training stage updates (paper Sec. 3.3). The point encoder, the
# VQVAE encoder and the LLM's base weights are never trained.
# Stage 1 fits f_PB and f_AFD with the LLM backbone, PointBERT and the VQVAE frozen, and also
# the small adapters that carry a part query from the frozen LLM to f_AFD (LoRA, the <AFF_j>
# embeddings, the scene and token projections, the affordance prompt): through frozen random
# maps the query barely reaches the decoder, which then learns one mask for every part.
# The voxel-token fusion is left to stage 2.
STAGE_GROUPS: dict[int, tuple[str, ...]] = {
    1: (
        "lora",
        "aff_tokens",
        "scene_projector",
        "token_projection",
        "propagation",
        "injection",
        "point_backbone",
        "decoder",
    ),
    2: (
        "lora",
        "aff_tokens",
        "scene_projector",
        "token_projection",
        "fusion",
        "propagation",
        "injection",
        "point_backbone",
        "decoder",
    ),
}


@dataclass
class VoxAffordOutput:
    """``logits (B, N)`` mask logits; ``lm_loss`` if answers were scored; ``aux`` extras."""

    logits: torch.Tensor
    lm_loss: torch.Tensor | None = None
    aux: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass
class SceneEncoding:
    """Query-independent state of ``B`` scenes.

    ``points (B, N, 3)`` normalised; ``centre (B, 1, 3)`` and ``scale (B, 1, 1)`` undo it;
    ``features`` F ``(B, N, D)``; ``memory`` the fusion's voxel keys/values; ``prefix`` the LLM
    prompt prefix embeddings ``(B, P, H)``; ``prefix_cache`` its per-layer key/values (``B = 1``).
    """

    points: torch.Tensor
    centre: torch.Tensor
    scale: torch.Tensor
    features: torch.Tensor
    memory: VoxelMemory
    prefix: torch.Tensor
    prefix_cache: list[tuple[torch.Tensor, torch.Tensor]] | None = None

    def select(self, index: torch.Tensor) -> SceneEncoding:
        """Scenes ``index (Q,)`` of this batch, one row per query (no prefix cache)."""
        if self.prefix_cache is not None:
            raise ValueError("select() works on uncached encodings (cache_prefix=False)")
        return SceneEncoding(
            points=self.points.index_select(0, index),
            centre=self.centre.index_select(0, index),
            scale=self.scale.index_select(0, index),
            features=self.features.index_select(0, index),
            memory=self.memory.select(index),
            prefix=self.prefix.index_select(0, index),
        )


class SceneProjector(nn.Module):
    """Projects scene tokens into the LLM embedding space: point tokens and/or voxel tokens
    (``llm_input='none'``: no scene tokens, an empty ``(B, 0, hidden)``)."""

    def __init__(self, *, llm_input: str, point_dim: int, voxel_dim: int, hidden: int) -> None:
        super().__init__()
        self.llm_input = llm_input
        self.hidden = hidden
        if llm_input in ("point", "both"):
            self.point = nn.Sequential(
                nn.Linear(point_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden)
            )
        if llm_input in ("voxel", "both"):
            self.voxel = nn.Sequential(
                nn.Linear(voxel_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden)
            )

    def forward(
        self, point_tokens: torch.Tensor | None, voxel_tokens: torch.Tensor | None
    ) -> torch.Tensor:
        parts = []
        if self.llm_input in ("point", "both"):
            parts.append(self.point(point_tokens))
        if self.llm_input in ("voxel", "both"):
            parts.append(self.voxel(voxel_tokens))
        if not parts:
            return point_tokens.new_zeros(point_tokens.shape[0], 0, self.hidden)
        return torch.cat(parts, dim=1)


class TokenProjection(nn.Module):
    """The affordance-token states of the LLM ``(B, K, H)`` -> T ``(B, K, D)``.

    The states are standardised per channel before the MLP, with statistics measured once on
    training queries (:meth:`calibrate`, a data-dependent initialisation): in a pretrained LLM
    a few channels carry large activations that are the same for every query, and through a
    randomly initialised projection they drown the part of the state that depends on the
    query. Until calibrated the standardisation is the identity.
    """

    def __init__(self, *, hidden: int, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(hidden))
        self.register_buffer("inv_std", torch.ones(hidden))
        self.register_buffer("calibrated", torch.zeros((), dtype=torch.bool))
        self.mlp = MLP(in_dim=hidden, hidden_dim=hidden, out_dim=dim)

    @torch.no_grad()
    def calibrate(self, states: torch.Tensor, eps: float = 1e-3) -> None:
        """Set the per-channel mean and scale from sample states ``(..., H)``."""
        flat = states.detach().reshape(-1, states.shape[-1]).float()
        if flat.shape[0] < 2 or not torch.isfinite(flat).all():
            raise ValueError("calibrate needs at least two finite token states")
        self.mean.copy_(flat.mean(0))
        self.inv_std.copy_(1.0 / (flat.std(0) + eps * flat.std(0).mean() + 1e-6))
        self.calibrated.fill_(True)

    def hidden_features(self, states: torch.Tensor) -> torch.Tensor:
        """The standardised states through every layer but the last: ``forward`` is an affine
        map of these (what :func:`voxafford_core.training.fits.fit_prompt_head` solves for)."""
        x = (states - self.mean.to(states.dtype)) * self.inv_std.to(states.dtype)
        for layer in self.mlp.layers[:-1]:
            x = torch.nn.functional.gelu(layer(x))
        return x

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        return self.mlp.layers[-1](self.hidden_features(states))


class VoxAfford(nn.Module):
    """The VoxAfford model; build it with :func:`voxafford_core.build.build_voxafford`."""

    def __init__(
        self,
        *,
        config: VoxAffordConfig,
        point_encoder: PointBERT,
        language_model: AffordanceLanguageModel,
        voxel_encoder: VoxelVQVAEEncoder,
        scene_projector: SceneProjector,
        token_projection: TokenProjection,
        fusion: VoxelTokenFusion,
        prompt: AffordancePrompt,
        injection: FeatureInjection,
        point_backbone: PointTransformer,
        decoder: AffordanceDecoder,
        presence: PresenceHead | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.point_encoder = point_encoder
        self.language_model = language_model
        self.voxel_encoder = voxel_encoder
        self.scene_projector = scene_projector
        self.token_projection = token_projection
        self.fusion = fusion
        self.prompt = prompt
        self.injection = injection
        self.point_backbone = point_backbone
        self.decoder = decoder
        # Not trained by stages 1-2: fitted on the frozen model afterwards.
        self.presence = presence
        self.freeze_for_stage(2)

    # ----------------------------------------------------------------------------- parameters
    def parameter_groups(self) -> dict[str, list[tuple[str, nn.Parameter]]]:
        """Named parameters by group: the stage groups plus the frozen ``*_frozen`` ones."""
        groups: dict[str, list[tuple[str, nn.Parameter]]] = {}
        for name, p in self.named_parameters():
            groups.setdefault(self._group_of(name), []).append((name, p))
        return groups

    def _group_of(self, name: str) -> str:
        top = name.split(".", 1)[0]
        if top == "language_model":
            if "lora_" in name:
                return "lora"
            if name in ("language_model.aff_embed", "language_model.aff_out"):
                return "aff_tokens"
            return "llm_frozen"
        if top == "point_encoder":
            return "point_encoder_frozen"
        if top == "voxel_encoder":
            return "voxel_encoder_frozen"
        if top == "prompt":
            return "propagation"
        return top

    def freeze_for_stage(self, stage: int) -> None:
        """Set ``requires_grad``: stage 1 trains f_PB, f_AFD; stage 2 adds LoRA, fusion, etc."""
        if stage not in STAGE_GROUPS:
            raise ValueError(f"stage must be one of {sorted(STAGE_GROUPS)}, got {stage!r}")
        train = set(STAGE_GROUPS[stage])
        for group, params in self.parameter_groups().items():
            for _, p in params:
                p.requires_grad_(group in train)
        self.stage = stage

    def train(self, mode: bool = True) -> VoxAfford:
        super().train(mode)
        # The pretrained encoders always run in eval mode (BatchNorm statistics stay fixed).
        self.point_encoder.eval()
        self.voxel_encoder.eval()
        return self

    def _source_free_prefixes(self) -> tuple[str, ...]:
        """Frozen parts that no pretrained file can restore, so checkpoints must carry them."""
        out = []
        if not self.config.point_encoder.checkpoint:
            out.append("point_encoder.")
        if not self.config.voxel_encoder.checkpoint:
            out.append("voxel_encoder.")
        if self.config.language_model.source == "random":
            out.append("language_model.")
        return tuple(out)

    def trainable_state_dict(self) -> dict[str, torch.Tensor]:
        """What a checkpoint holds: the stage-2 groups plus frozen parts with no pretrained source.

        Buffers of those modules (e.g. Fourier matrices) are included; LLM base weights, the
        PointBERT and the VQVAE encoder are left out when they load from their own files.
        """
        source_free = self._source_free_prefixes()
        out = {}
        for name, t in self.state_dict().items():
            if name.startswith(source_free):
                out[name] = t
            elif name.startswith(("point_encoder.", "voxel_encoder.")):
                continue
            elif name.startswith("language_model.") and self._group_of(name) not in (
                "lora",
                "aff_tokens",
            ):
                continue
            else:
                out[name] = t
        return out

    def load_trainable_state_dict(
        self, state: dict[str, torch.Tensor], *, source: str = "state dict"
    ) -> None:
        """Load exactly the keys of :meth:`trainable_state_dict`; mismatches raise ValueError."""
        expected = self.trainable_state_dict()
        load_state_strict(self, state, source=source, expected_keys=set(expected))

    # ----------------------------------------------------------------------------- scene
    def encode_scene(self, points: torch.Tensor, *, cache_prefix: bool = False) -> SceneEncoding:
        """Everything that does not depend on the query, for ``points (B, N, 3)``."""
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        dtype = self.decoder.mask_token.weight.dtype
        points = points.to(dtype)
        if self.config.normalize_input:
            pts, centre, scale = normalize_unit_sphere(points)
        else:
            pts = points
            centre = torch.zeros_like(points[:, :1])
            scale = torch.ones_like(points[:, :1, :1])
        grid_pts = pts * 0.5  # unit sphere -> [-0.5, 0.5]^3, ShapeLLM-Omni's voxelisation cube
        llm_input = self.config.ablation.llm_input
        with torch.no_grad():
            # PointBERT's tokens and group centres feed only the LLM's scene tokens.
            point_tokens, centres = self.point_encoder(pts) if llm_input != "none" else (None, None)
            occupancy = voxelize(grid_pts, self.config.voxel_encoder.resolution)
            voxel_feats = self.voxel_encoder(occupancy)
        voxel_tokens = None
        if llm_input in ("voxel", "both"):
            # Voxel tokens for the LLM: the 16^3 features sampled at the PointBERT group centres.
            voxel_tokens = sample_voxel_features(voxel_feats[16], centres * 0.5).to(dtype)
        if llm_input == "none":
            scene_tokens = pts.new_zeros(pts.shape[0], 0, self.scene_projector.hidden)
        else:
            scene_tokens = self.scene_projector(point_tokens, voxel_tokens)
        prefix = self.language_model.prefix_embeds(scene_tokens)
        memory = self.fusion.prepare(voxel_feats, occupancy)
        features = self.point_backbone(pts)
        cache = None
        if cache_prefix:
            if points.shape[0] != 1:
                raise ValueError("cache_prefix needs a single scene (B = 1)")
            cache = self.language_model.cache_prefix(prefix)
        return SceneEncoding(
            points=pts,
            centre=centre,
            scale=scale,
            features=features,
            memory=memory,
            prefix=prefix,
            prefix_cache=cache,
        )

    # ----------------------------------------------------------------------------- query
    def affordance_tokens(
        self, scene: SceneEncoding, suffix: SuffixBatch
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """LLM hidden states of the suffix ``(B, L, H)`` and the tokens T ``(B, K, D)``."""
        hidden = self._suffix_hidden(scene, suffix)
        states = self.language_model.gather_aff(hidden, suffix.aff_positions)
        return hidden, self.token_projection(states)

    def _suffix_hidden(self, scene: SceneEncoding, suffix: SuffixBatch) -> torch.Tensor:
        """The LLM's hidden states of the suffix ``(B, L, H)`` after the scene's prefix."""
        if scene.prefix_cache is not None:
            return self.language_model.forward_cached(scene.prefix_cache, suffix)
        prefix = scene.prefix
        if prefix.shape[0] != suffix.ids.shape[0]:
            prefix = prefix.expand(suffix.ids.shape[0], -1, -1)
        return self.language_model.forward_full(prefix, suffix)

    def decode_tokens(
        self, scene: SceneEncoding, tokens: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """From T ``(Q, K, D)`` to logits ``(Q, N)``: fusion, prompt, injection, decoder."""
        ab = self.config.ablation
        q = tokens.shape[0]
        features, points, memory = scene.features, scene.points, scene.memory
        if features.shape[0] != q:
            if features.shape[0] != 1:
                raise ValueError(
                    f"{features.shape[0]} scenes but {q} queries; use one scene or one per query"
                )
            features, points, memory = (
                features.expand(q, -1, -1),
                points.expand(q, -1, -1),
                memory.expand(q),
            )
        aux: dict[str, torch.Tensor] = {}
        if ab.use_fusion:
            enhanced, alpha = self.fusion(tokens, memory)
            aux["gate"] = alpha
        else:
            enhanced = tokens
        prompt_src = enhanced if ab.prompt_tokens == "enhanced" else tokens
        inject_src = tokens if ab.injection_tokens == "original" else enhanced
        p_aff = self.prompt(tokens, prompt_src)
        f_hat = self.injection(features, inject_src) if ab.use_injection else features
        logits = self.decoder(p_aff, f_hat, points)
        aux.update(tokens=tokens, enhanced_tokens=enhanced, prompt=p_aff)
        return logits, aux

    @property
    def tokens_depend_on_scene(self) -> bool:
        """Whether the LLM reads scene tokens (``llm_input`` other than 'none'): otherwise the
        affordance tokens of an instruction are the same over every scene."""
        return self.config.ablation.llm_input != "none"

    def instruction_tokens(self, scene: SceneEncoding, instructions: Sequence[str]) -> torch.Tensor:
        """The affordance tokens T ``(Q, K, D)`` of ``instructions`` over ``scene``."""
        return self.token_projection(self.instruction_states(scene, instructions))

    def instruction_states(self, scene: SceneEncoding, instructions: Sequence[str]) -> torch.Tensor:
        """The LLM's hidden states at the affordance tokens ``(Q, K, H)`` of ``instructions``
        over ``scene`` (what :attr:`token_projection` turns into T)."""
        suffix = self.language_model.suffix_batch(
            list(instructions), None, truncate_after_aff=True, device=scene.features.device
        )
        return self.language_model.gather_aff(
            self._suffix_hidden(scene, suffix), suffix.aff_positions
        )

    def decode(
        self,
        scene: SceneEncoding,
        instructions: Sequence[str],
        answers: Sequence[str] | None = None,
        *,
        labels_text: bool = False,
    ) -> VoxAffordOutput:
        """Run ``instructions`` over ``scene`` (one scene for all, or one scene per instruction)."""
        device = scene.features.device
        suffix = self.language_model.suffix_batch(
            list(instructions), answers, truncate_after_aff=not labels_text, device=device
        )
        hidden, tokens = self.affordance_tokens(scene, suffix)
        logits, aux = self.decode_tokens(scene, tokens)
        lm_loss = self.language_model.lm_loss(hidden, suffix.labels) if labels_text else None
        return VoxAffordOutput(logits=logits, lm_loss=lm_loss, aux=aux)

    def forward(
        self,
        points: torch.Tensor,
        instructions: Sequence[str],
        answers: Sequence[str] | None = None,
        labels_text: bool = True,
        scene_index: torch.Tensor | None = None,
    ) -> VoxAffordOutput:
        """Training API: ``points (B, N, 3)`` and instructions -> ``VoxAffordOutput``.

        One instruction per object, or with ``scene_index (Q,)`` (long, values in ``[0, B)``)
        ``Q`` instructions over the ``B`` objects, each scene encoded once: several
        affordances of one shape in a batch. ``lm_loss`` is the answer cross-entropy when
        ``labels_text`` (answers default to :func:`default_answer`); otherwise ``None`` and the
        suffix stops at the last AFF token.
        """
        b = points.shape[0]
        if scene_index is None:
            if len(instructions) != b:
                raise ValueError(f"got {b} point clouds but {len(instructions)} instructions")
        else:
            if scene_index.dim() != 1 or len(scene_index) != len(instructions):
                raise ValueError(
                    f"scene_index must be (Q,), one entry per instruction "
                    f"({len(instructions)}), got {tuple(scene_index.shape)}"
                )
            if len(scene_index) and (int(scene_index.min()) < 0 or int(scene_index.max()) >= b):
                raise ValueError(f"scene_index values must lie in [0, {b}), got {scene_index}")
        scene = self.encode_scene(points)
        if scene_index is not None:
            scene = scene.select(scene_index.to(points.device))
        return self.decode(scene, instructions, answers, labels_text=labels_text)
