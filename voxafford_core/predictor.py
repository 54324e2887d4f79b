"""Stateful inference: set the scene once, query it many times (segment-anything's predictor).

``set_scene`` does everything independent of the query: resampling to the model's point
count, normalisation, voxelisation, voxel features, point features, point tokens and the LLM's
key/value cache over the prompt prefix. ``query`` then runs the LLM over the query's own few
tokens, the fusion, propagation and decoder, and maps the scores back to the original points.

The LLM runs on a fused inference copy of its decoder (:class:`FusedDecoder`: LoRA merged,
fused projections) in the precision chosen at load from what the CPU offers
(:mod:`voxafford_core.cpu`: bf16 where it runs in hardware, float32 elsewhere; ``llm_precision``
or ``$VOXAFFORD_LLM_PRECISION`` force one, ``'plain'`` the Hugging Face modules as trained). When
the LLM reads no scene tokens (the shipped model), its prompt prefix is cached once per model,
not per scene, and the affordance tokens of recent instructions are kept
(``token_cache_size``): they are the same over every scene, so a repeated instruction costs only
the decoder. Both caches follow the weights: a tensor changed in place or replaced is noticed
at the next call (a change of the modules themselves, such as an adapter added, needs a new
predictor).

A checkpoint with a presence head (:class:`voxafford_core.modeling.presence.PresenceHead`, the
shipped model) also says whether the object affords a request at all:
``query(..., return_presence=True)`` returns that probability beside the scores (which it leaves
as the mask decoder gives them), and :meth:`scene_category` the category the head sees.
A request that names no object ("grasp it by the handle") is told that category
(``category_hint``, on by default; :func:`~voxafford_core.data.instructions.with_category`):
the LLM reads the instruction only, so without it such a request cannot tell a mug's handle
from a pan's (docs/results.md, "The category hint").

With ``samplings=K > 1`` the scene is encoded K times, farthest-point sampling starting at K
points spread over the input, and ``query`` averages the K score maps, at K times the cost of
the scene encoding and the decoder (and of the LLM when it reads scene tokens). It steadies a
model whose LLM reads point tokens (``llm_input='point'``): on this CPU budget their small
changes with the sampling could move a pan's grasp mask from its handle to its rim
(docs/results.md). The shipped model reads the instruction only and changes little with K.
"""

from __future__ import annotations

import os
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from voxafford_core import DEFAULT_CHECKPOINT
from voxafford_core.cpu import compiler_missing, resolve_llm_compile, resolve_llm_precision
from voxafford_core.data.instructions import names_an_object, told_instruction
from voxafford_core.modeling.language_model import FusedDecoder
from voxafford_core.modeling.llm_source import default_cache_dir
from voxafford_core.modeling.presence import PresenceHead, request_features
from voxafford_core.modeling.voxafford import SceneEncoding, VoxAfford
from voxafford_core.perception.categories import QUERY_WORDS, find_category
from voxafford_core.point_ops import farthest_point_sample, nearest_neighbor_map


class AffordancePredictor:
    """``AffordancePredictor(model, device='cpu', dtype=torch.float32, samplings=1,
    llm_precision=None, token_cache_size=256, category_hint=True)``.

    ``category_hint``: whether a request that names no object is told the object's category
    (the one given to :meth:`query`, else the presence head's; :meth:`hint`).

    ``llm_precision``: one of :data:`voxafford_core.cpu.LLM_PRECISIONS`; ``None`` reads
    ``$VOXAFFORD_LLM_PRECISION`` (default ``'auto'``). The precision in use is
    :attr:`llm_precision` (``'plain'`` where the fused decoder does not support the LLM).

    ``llm_compile``: compile the fused decoder's layers with ``torch.compile`` (one graph for
    all of them; the same scores to float rounding); ``None`` reads ``$VOXAFFORD_LLM_COMPILE``
    (default no). A query then runs 5-15 % faster (`make bench-model`), but the first one
    in a process waits for the compilation: 1-2 min on a 2-core CPU, about 27 s when the
    kernels are in ``$VOXAFFORD_CACHE/inductor`` from an earlier run. It needs a C++ compiler
    (``make setup`` installs g++); without one, or where compiling fails, the layers run
    uncompiled with a warning. :attr:`llm_compile` says what was asked and could be tried.
    """

    def __init__(
        self,
        model: VoxAfford,
        *,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        samplings: int = 1,
        llm_precision: str | None = None,
        token_cache_size: int = 256,
        category_hint: bool = True,
        llm_compile: bool | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.category_hint = bool(category_hint)
        self.dtype = dtype
        self.samplings = samplings
        self.model = model.to(device=self.device, dtype=dtype).eval()
        precision = resolve_llm_precision(llm_precision)
        if precision != "plain" and FusedDecoder.unsupported_reason(self.model.language_model):
            precision = "plain"
        self.llm_precision = precision
        self.llm_compile = resolve_llm_compile(llm_compile) and precision != "plain"
        if self.llm_compile and compiler_missing():
            warnings.warn(
                f"llm_compile: {compiler_missing()}; the LLM layers run uncompiled",
                RuntimeWarning,
                stacklevel=2,
            )
            self.llm_compile = False
        if self.llm_compile:
            _keep_compiled_kernels()
        if isinstance(token_cache_size, bool) or not isinstance(token_cache_size, int):
            raise ValueError(f"token_cache_size must be an integer >= 0, got {token_cache_size!r}")
        if token_cache_size < 0:
            raise ValueError(f"token_cache_size must be an integer >= 0, got {token_cache_size}")
        self.token_cache_size = token_cache_size
        # One (encoding, back index) per sampling of the current scene.
        self._scenes: list[tuple[SceneEncoding, torch.Tensor]] = []
        # The presence head's category probabilities of the current scene (C,).
        self._category_probs: torch.Tensor | None = None
        # Built lazily and rebuilt when the weights change (see _sync).
        self._fingerprint: tuple | None = None
        self._llm_modules: list[dict] = []  # the LLM side's non-empty parameter/buffer tables
        self._fused: FusedDecoder | None = None
        self._shared_prefix: list[tuple[torch.Tensor, torch.Tensor]] | None = None
        # Per instruction: its tokens T (K, D) and the LLM states they come from (K, H).
        self._token_cache: OrderedDict[str, tuple[torch.Tensor, torch.Tensor]] = OrderedDict()

    # ----------------------------------------------------------------------------- constructors
    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path | None = None,
        *,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        samplings: int = 1,
        llm_precision: str | None = None,
        token_cache_size: int = 256,
        category_hint: bool = True,
        llm_compile: bool | None = None,
    ) -> AffordancePredictor:
        """Load a checkpoint directory; ``None``: ``voxafford_core/checkpoints/small``."""
        from voxafford_core.checkpoint import load_checkpoint

        path = Path(path) if path is not None else DEFAULT_CHECKPOINT
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"no VoxAfford checkpoint at {path} (expected config.json and model.safetensors); "
                "train one or pass the path of an existing checkpoint directory"
            )
        return cls(
            load_checkpoint(path),
            device=device,
            dtype=dtype,
            samplings=samplings,
            llm_precision=llm_precision,
            token_cache_size=token_cache_size,
            category_hint=category_hint,
            llm_compile=llm_compile,
        )

    @classmethod
    def from_preset(
        cls,
        preset: str = "tiny",
        *,
        seed: int = 0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        samplings: int = 1,
        llm_precision: str | None = None,
        token_cache_size: int = 256,
        category_hint: bool = True,
        llm_compile: bool | None = None,
        **overrides,
    ) -> AffordancePredictor:
        """An untrained model of a preset (random parts seeded with ``seed``)."""
        from voxafford_core.build import build_voxafford

        model = build_voxafford(preset, seed=seed, **overrides)
        return cls(
            model,
            device=device,
            dtype=dtype,
            samplings=samplings,
            llm_precision=llm_precision,
            token_cache_size=token_cache_size,
            category_hint=category_hint,
            llm_compile=llm_compile,
        )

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

    @property
    def has_presence(self) -> bool:
        """Whether the model has a presence head (whether ``query`` can say that the object
        does not afford a request)."""
        return self.model.presence is not None

    # ----------------------------------------------------------------------------- scene
    @property
    def has_scene(self) -> bool:
        return bool(self._scenes)

    def set_scene(self, points: np.ndarray, *, categories: Sequence[str] | None = None) -> None:
        """Encode the object ``points (N, 3)`` (any N >= 1, in any frame and unit).

        ``categories``: what else is known of the object, the categories it can be (say, those
        its metric size fits; the model sees its shape at unit scale only): the presence head's
        category probabilities are restricted to them and renormalised, for the presence, the
        category hint and :meth:`scene_category`. Names the head does not know are ignored; if
        it knows none of them, nothing is restricted."""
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
            self._sync()
            full = torch.as_tensor(pts, dtype=torch.float32, device=self.device)
            # A cloud of at most num_points points has one sampling only: itself (padded).
            count = self.samplings if full.shape[0] > self.model.config.num_points else 1
            for k in range(count):
                sampled = self._resample(full, k, count)
                scene = self.model.encode_scene(sampled.unsqueeze(0).to(self.dtype))
                self._attach_prefix(scene)
                # Map every input point to its nearest sampled point; scores come from there.
                scenes.append((scene, nearest_neighbor_map(full, sampled)))
            probs = None
            head = self.model.presence
            if head is not None:
                features = torch.cat([sc.features for sc, _ in scenes])
                probs = head.category_probs(head.shape_features(features)).mean(dim=0)
                if isinstance(categories, str):
                    categories = [categories]
                known = [head.categories.index(c) for c in categories or () if c in head.categories]
                if known:
                    keep = torch.zeros_like(probs)
                    keep[known] = 1.0
                    kept = probs * keep
                    if float(kept.sum()) > 0.0:  # else the head gives them nothing: unrestricted
                        probs = kept / kept.sum()
        self._scenes = scenes
        self._category_probs = probs

    def category_probabilities(self) -> dict[str, float] | None:
        """The presence head's probability of each category for the current scene, most
        probable first (``None`` without a presence head)."""
        if not self._scenes:
            raise ValueError("no scene set; call set_scene(points) first")
        if self._category_probs is None:
            return None
        cats = self.model.presence.categories
        order = torch.argsort(self._category_probs, descending=True).tolist()
        return {cats[i]: float(self._category_probs[i]) for i in order}

    def scene_category(self) -> tuple[str, float] | None:
        """The presence head's most probable category of the current scene and its probability
        (``None`` without a presence head)."""
        if not self._scenes:
            raise ValueError("no scene set; call set_scene(points) first")
        if self._category_probs is None:
            return None
        k = int(self._category_probs.argmax())
        return self.model.presence.categories[k], float(self._category_probs[k])

    # ----------------------------------------------------------------------------- LLM state
    def _sync(self) -> bool:
        """Rebuild the fused decoder and drop the caches when the LLM-side weights changed
        (in place or replaced) since they were built; returns whether they had."""
        fingerprint = self._llm_fingerprint()
        if fingerprint == self._fingerprint:
            return False
        self._fingerprint = fingerprint
        self._shared_prefix = None
        self._token_cache.clear()
        self._fused = None
        if self.llm_precision != "plain":
            self._fused = FusedDecoder(
                self.model.language_model, self.llm_precision, compile=self.llm_compile
            ).to(self.device)
        return True

    def _llm_fingerprint(self) -> tuple:
        """Address, version and dtype of every LLM-side parameter and buffer, read from each
        module's own tables: a tensor changed in place or replaced shows. The non-empty tables are
        listed once (walking ``parameters()`` through the ~1600 modules of the LoRA-wrapped LLM
        cost 10 ms per call); a model whose modules change (adapters added or removed) needs a
        new predictor."""
        if not self._llm_modules:
            parts = (self.model.language_model, self.model.token_projection)
            self._llm_modules = [
                table
                for part in parts
                for m in part.modules()
                for table in (m._parameters, m._buffers)
                if table
            ]
        return tuple(
            (t.data_ptr(), _version(t), t.dtype)
            for table in self._llm_modules
            for t in table.values()
            if t is not None
        )

    def _attach_prefix(self, scene: SceneEncoding) -> None:
        """Set ``scene.prefix_cache``: the shared one when the LLM reads no scene tokens,
        else this scene's own."""
        if not self.model.tokens_depend_on_scene:
            scene.prefix_cache = self._prefix_cache(scene.prefix)
        elif self._fused is not None:
            scene.prefix_cache = self._fused(scene.prefix.float(), None, return_cache=True)[1]
        else:
            scene.prefix_cache = self.model.language_model.cache_prefix(scene.prefix)

    def _prefix_cache(self, prefix: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The per-layer keys/values of the scene-free prompt prefix ``(1, P, H)``, computed
        once per model (the LLM reads no scene tokens, so every scene has this prefix)."""
        if self._shared_prefix is None:
            if self._fused is not None:
                self._shared_prefix = self._fused(prefix.float(), None, return_cache=True)[1]
            else:
                self._shared_prefix = self.model.language_model.cache_prefix(prefix)
        return self._shared_prefix

    def _run_llm(
        self, scene: SceneEncoding, instructions: list[str]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One LLM pass over ``scene`` (whose ``prefix_cache`` is set): the affordance tokens T
        ``(Q, K, D)`` of ``instructions`` and the LLM's states ``(Q, K, H)`` they come from."""
        dtype = self.model.decoder.mask_token.weight.dtype
        if self._fused is None:
            states = self.model.instruction_states(scene, instructions)
        else:
            lm = self.model.language_model
            suffix = lm.suffix_batch(instructions, truncate_after_aff=True, device=self.device)
            # Only the affordance tokens' states are read: the last layer runs for them alone.
            states, _ = self._fused(
                lm.embed(suffix.ids).float(), scene.prefix_cache, keep=suffix.aff_positions
            )
        states = states.to(dtype)
        return self.model.token_projection(states), states

    def _tokens(
        self, scene: SceneEncoding, instructions: list[str]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_run_llm` through the per-instruction cache where tokens do not depend on
        the scene: only the instructions not seen recently go through the LLM, in one batch."""
        if self.model.tokens_depend_on_scene or self.token_cache_size == 0:
            return self._run_llm(scene, instructions)
        cache = self._token_cache
        missing = list(dict.fromkeys(t for t in instructions if t not in cache))
        if missing:
            tokens, states = self._run_llm(scene, missing)
            for text, t, h in zip(missing, tokens, states):
                cache[text] = (t, h)
        rows = []
        for text in instructions:
            cache.move_to_end(text)
            rows.append(cache[text])
        while len(cache) > self.token_cache_size:
            cache.popitem(last=False)
        return torch.stack([t for t, _ in rows]), torch.stack([h for _, h in rows])

    def _request_features(
        self, instructions: Sequence[str], tokens: torch.Tensor, states: torch.Tensor
    ) -> torch.Tensor:
        """What the presence head's affordance classifier reads of the requests ``(Q, F)``
        (``config.presence_input``, :func:`~voxafford_core.modeling.presence.request_features`)."""
        return request_features(self.model.config.presence_input, instructions, tokens, states)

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
        self._category_probs = None

    # ----------------------------------------------------------------------------- query
    def hint(self, text: str, category: str | None = None) -> str | None:
        """The category a request that names no object of the training grammar is told
        (:meth:`query`): ``category`` if given (``""``: tell none), else the category of an
        other word for a tabletop object in ``text`` (``"where do i hold this spoon"``: a
        ladle; :data:`~voxafford_core.perception.categories.QUERY_WORDS`, the words
        ``affordance_node`` chooses the object by), else the presence head's most probable one
        for the current scene; ``None`` where ``text`` names an object (:func:`names_an_object`),
        ``category_hint`` is off, or there is no category to tell (no presence head and none
        given)."""
        if not self.category_hint or names_an_object(text):
            return None
        if category is not None:
            return str(category).strip() or None
        named = find_category(text, QUERY_WORDS)
        if named is not None:
            return named[1]
        guess = self.scene_category() if self._scenes else None
        return guess[0] if guess is not None else None

    def _instructions(self, texts: Sequence[str], category: str | None) -> list[str]:
        return [told_instruction(t, self.hint(t, category)) for t in texts]

    def query(
        self,
        text: str | Sequence[str],
        *,
        return_presence: bool = False,
        category: str | None = None,
    ):
        """Per-point scores in [0, 1]: ``(N,)`` for a text, ``(Q, N)`` for a list of Q; with
        ``return_presence`` also the presence head's probability that the object affords each
        request (a float for a text, ``(Q,)`` for a list; ``None`` without a presence head).

        Each text is put in the training instructions' form first (:func:`as_instruction`:
        capitalised, ending in a full stop), so ``"grasp the mug by its handle"`` and
        ``"Grasp the mug by its handle."`` get the same mask. A text that names no object is
        told the object's category first (:meth:`hint`; ``category``: what the caller knows
        it to be, e.g. from perception; default: the presence head's guess), so ``"grasp it
        by the handle"`` reads ``"Grasp it by the handle (the object is a mug)."``."""
        if not self._scenes:
            raise ValueError("no scene set; call set_scene(points) before query()")
        single = isinstance(text, str)
        texts = [text] if single else list(text)
        if not texts:
            raise ValueError("query needs at least one text")
        for t in texts:
            if not isinstance(t, str) or not t.strip():
                raise ValueError(f"query text must be a non-empty string, got {t!r}")
        instructions = self._instructions(texts, category)
        total, tokens, presence = None, None, None
        with torch.inference_mode():
            if self._sync():
                # The LLM changed since set_scene: its prefix keys/values are stale.
                for scene, _ in self._scenes:
                    self._attach_prefix(scene)
            for scene, back_index in self._scenes:
                # Without scene tokens in the LLM, one LLM pass serves every sampling.
                if tokens is None or self.model.tokens_depend_on_scene:
                    tokens, states = self._tokens(scene, instructions)
                logits, _ = self.model.decode_tokens(scene, tokens)
                scores = torch.sigmoid(logits.float())[:, back_index]
                total = scores if total is None else total + scores
            if return_presence and self._category_probs is not None:
                head = self.model.presence
                features = self._request_features(instructions, tokens, states)
                p = head(self._category_probs, features)
                presence = p.cpu().numpy().astype(np.float32)
        out = (total / len(self._scenes)).cpu().numpy().astype(np.float32)
        out = out[0] if single else out
        if not return_presence:
            return out
        if presence is None:
            return out, None
        return out, (float(presence[0]) if single else presence)

    def presence_inputs(self, text: str | Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """The presence head's inputs for the current scene: the shape features ``(S, F)``, one
        row per sampling, and what its affordance classifier reads of the requests ``(Q, F)``
        (their tokens T, LLM states or sentence embeddings, ``config.presence_input``), what
        :mod:`voxafford_core.training.presence` fits the head on."""
        if not self._scenes:
            raise ValueError("no scene set; call set_scene(points) before presence_inputs()")
        texts = [text] if isinstance(text, str) else list(text)
        instructions = self._instructions(texts, None)
        with torch.inference_mode():
            if self._sync():
                for scene, _ in self._scenes:
                    self._attach_prefix(scene)
            scene = self._scenes[0][0]
            shape = torch.cat(
                [PresenceHead.shape_features(sc.features) for sc, _ in self._scenes]
            ).clone()
            if not instructions:
                return shape, torch.empty(0)
            tokens, states = self._tokens(scene, instructions)
            request = self._request_features(instructions, tokens, states).clone()
        return shape, request


def _keep_compiled_kernels() -> None:
    """Point torch's compiled-kernel cache at ``$VOXAFFORD_CACHE/inductor`` (with the
    project's other caches, kept across reboots) unless the user chose a directory."""
    from torch._inductor.runtime.cache_dir_utils import default_cache_dir as inductor_default

    chosen = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    if chosen is None or os.path.abspath(chosen) == os.path.abspath(inductor_default()):
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(default_cache_dir() / "inductor")


def _version(t: torch.Tensor) -> int:
    """The in-place modification counter of ``t`` (-1 for inference tensors, which have none
    and cannot be modified in place outside inference mode)."""
    try:
        return int(t._version)
    except RuntimeError:
        return -1
