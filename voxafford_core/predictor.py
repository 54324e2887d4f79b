"""Stateful inference: set the scene once, query it many times (segment-anything's predictor).

``set_scene`` does everything independent of the query: resampling to the model's point
count, normalisation, voxelisation, voxel features, point features, point tokens and the LLM's
key/value cache over the prompt prefix. ``query`` then runs the LLM over the query's own few
tokens, the fusion, propagation and decoder, and maps the scores back to the original points.

With ``samplings=K > 1`` the scene is encoded K times, farthest-point sampling starting at K
points spread over the input, and ``query`` averages the K score maps, at K times the cost of
the scene encoding and the decoder (and of the LLM when it reads scene tokens). It steadies a
model whose LLM reads point tokens (``llm_input='point'``): on this CPU budget their small
changes with the sampling could move a pan's grasp mask from its handle to its rim
(docs/results.md). The shipped model reads the instruction only and changes little with K.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from voxafford_core import DEFAULT_CHECKPOINT
from voxafford_core.data.instructions import as_instruction
from voxafford_core.modeling.voxafford import SceneEncoding, VoxAfford
from voxafford_core.point_ops import farthest_point_sample, nearest_neighbor_map


class AffordancePredictor:
    """``AffordancePredictor(model, device='cpu', dtype=torch.float32, samplings=1)``."""

    def __init__(
        self,
        model: VoxAfford,
        *,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        samplings: int = 1,
    ) -> None:
        self.device = torch.device(device)
        self.dtype = dtype
        self.samplings = samplings
        self.model = model.to(device=self.device, dtype=dtype).eval()
        # One (encoding, back index) per sampling of the current scene.
        self._scenes: list[tuple[SceneEncoding, torch.Tensor]] = []

    # ----------------------------------------------------------------------------- constructors
    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path | None = None,
        *,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        samplings: int = 1,
    ) -> AffordancePredictor:
        """Load a checkpoint directory; ``None``: ``voxafford_core/checkpoints/small``."""
        from voxafford_core.checkpoint import load_checkpoint

        path = Path(path) if path is not None else DEFAULT_CHECKPOINT
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"no VoxAfford checkpoint at {path} (expected config.json and model.safetensors); "
                "train one or pass the path of an existing checkpoint directory"
            )
        return cls(load_checkpoint(path), device=device, dtype=dtype, samplings=samplings)

    @classmethod
    def from_preset(
        cls,
        preset: str = "tiny",
        *,
        seed: int = 0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        samplings: int = 1,
        **overrides,
    ) -> AffordancePredictor:
        """An untrained model of a preset (random parts seeded with ``seed``)."""
        from voxafford_core.build import build_voxafford

        model = build_voxafford(preset, seed=seed, **overrides)
        return cls(model, device=device, dtype=dtype, samplings=samplings)

    @property
    def samplings(self) -> int:
        """FPS samplings per scene whose scores ``query`` averages; a change applies from the
        next ``set_scene``."""
        return self._samplings

    @samplings.setter
    def samplings(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"samplings must be an integer >= 1, got {value!r}")
        self._samplings = value

    # ----------------------------------------------------------------------------- scene
    @property
    def has_scene(self) -> bool:
        return bool(self._scenes)

    def set_scene(self, points: np.ndarray) -> None:
        """Encode the object ``points (N, 3)`` (any N >= 1, in any frame and unit)."""
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must be an (N, 3) array, got shape {pts.shape}")
        if pts.shape[0] < 1:
            raise ValueError("points is empty; set_scene needs at least one point")
        if not np.isfinite(pts).all():
            bad = int((~np.isfinite(pts)).any(axis=1).sum())
            raise ValueError(
                f"points has {bad} rows with NaN or infinite coordinates; drop them first"
            )
        scenes = []
        with torch.inference_mode():
            full = torch.as_tensor(pts, dtype=torch.float32, device=self.device)
            # A cloud of at most num_points points has one sampling only: itself (padded).
            count = self.samplings if full.shape[0] > self.model.config.num_points else 1
            for k in range(count):
                sampled = self._resample(full, k, count)
                scene = self.model.encode_scene(
                    sampled.unsqueeze(0).to(self.dtype), cache_prefix=True
                )
                # Map every input point to its nearest sampled point; scores come from there.
                scenes.append((scene, nearest_neighbor_map(full, sampled)))
        self._scenes = scenes

    def _resample(self, pts: torch.Tensor, k: int = 0, count: int = 1) -> torch.Tensor:
        """Sampling ``k`` of ``count``: FPS from the point ``k / count`` of the way through."""
        n, target = pts.shape[0], self.model.config.num_points
        if n == target:
            return pts
        if n > target:
            if n > 4 * target:
                # FPS costs O(n * target); a seeded random pre-subsample keeps dense clouds fast.
                gen = torch.Generator().manual_seed(0)
                pts = pts[torch.randperm(n, generator=gen)[: 4 * target].to(pts.device)]
            start = (k * pts.shape[0]) // count
            return pts[farthest_point_sample(pts.unsqueeze(0), target, start=start)[0]]
        # Fewer points than the model needs: keep all and pad by sampling with replacement.
        gen = torch.Generator().manual_seed(0)
        extra = torch.randint(0, n, (target - n,), generator=gen).to(pts.device)
        return torch.cat([pts, pts[extra]], dim=0)

    def reset_scene(self) -> None:
        self._scenes = []

    # ----------------------------------------------------------------------------- query
    def query(self, text: str | Sequence[str]) -> np.ndarray:
        """Per-point scores in [0, 1]: ``(N,)`` for a text, ``(Q, N)`` for a list of Q.

        Each text is put in the training instructions' form first (:func:`as_instruction`:
        capitalised, ending in a full stop), so ``"grasp the mug by its handle"`` and
        ``"Grasp the mug by its handle."`` get the same mask."""
        if not self._scenes:
            raise ValueError("no scene set; call set_scene(points) before query()")
        single = isinstance(text, str)
        texts = [text] if single else list(text)
        if not texts:
            raise ValueError("query needs at least one text")
        for t in texts:
            if not isinstance(t, str) or not t.strip():
                raise ValueError(f"query text must be a non-empty string, got {t!r}")
        instructions = [as_instruction(t) for t in texts]
        total, tokens = None, None
        with torch.inference_mode():
            for scene, back_index in self._scenes:
                # Without scene tokens in the LLM, one LLM pass serves every sampling.
                if tokens is None or self.model.tokens_depend_on_scene:
                    tokens = self.model.instruction_tokens(scene, instructions)
                logits, _ = self.model.decode_tokens(scene, tokens)
                scores = torch.sigmoid(logits.float())[:, back_index]
                total = scores if total is None else total + scores
        out = (total / len(self._scenes)).cpu().numpy().astype(np.float32)
        return out[0] if single else out
