"""The language model: a Hugging Face causal LM with LoRA and K affordance tokens.

Prompt layout (so the scene part can be cached and shared by every query)::

    [preamble][scene tokens (inputs_embeds)] | [query text][answer with <AFF_0> ... <AFF_{K-1}>]
    '------------- prefix: once per scene -------' '------------ suffix: per query ---------------'

The last-layer hidden states at the ``<AFF_j>`` positions are the affordance tokens ``t_j``.
The affordance tokens' input embeddings and output logits rows are small trainable tensors of
this module (``aff_embed``, ``aff_out``), so the LLM's own embedding matrix stays frozen and a
checkpoint holds only ``K x hidden`` values for them.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from voxafford_core.modeling.config import LanguageModelConfig

IGNORE_INDEX = -100


def aff_token_names(num_tokens: int) -> list[str]:
    """``['<AFF_0>', ..., '<AFF_{K-1}>']``."""
    return [f"<AFF_{j}>" for j in range(num_tokens)]


def default_answer(num_tokens: int = 3, template: str = "Sure, {tokens}.") -> str:
    """The fixed answer the model is trained to produce, containing the K affordance tokens."""
    return template.format(tokens="".join(aff_token_names(num_tokens)))


DEFAULT_ANSWER = default_answer(3)


@dataclass
class SuffixBatch:
    """A right-padded batch of per-query token ids.

    ``ids (Q, L)``, ``mask (Q, L)`` (1 = real token), ``aff_positions (Q, K)`` index into ``L``,
    ``labels (Q, L)`` (next-token targets for the answer part, ``IGNORE_INDEX`` elsewhere).
    """

    ids: torch.Tensor
    mask: torch.Tensor
    aff_positions: torch.Tensor
    labels: torch.Tensor


class AffordanceLanguageModel(nn.Module):
    """Wraps a PEFT-LoRA causal LM; see the module docstring for the prompt layout."""

    def __init__(
        self, *, config: LanguageModelConfig, causal_lm: nn.Module, tokenizer, num_aff_tokens: int
    ) -> None:
        super().__init__()
        from peft import LoraConfig, get_peft_model

        self.config = config
        self.tokenizer = tokenizer
        self.num_aff_tokens = num_aff_tokens
        names = aff_token_names(num_aff_tokens)
        tokenizer.add_tokens(names, special_tokens=True)
        self.aff_ids: list[int] = tokenizer.convert_tokens_to_ids(names)
        if tokenizer.pad_token_id is None:
            tokenizer.pad_token = tokenizer.eos_token
        vocab = causal_lm.get_input_embeddings().weight.shape[0]
        if max(self.aff_ids) >= vocab:
            causal_lm.resize_token_embeddings(len(tokenizer), mean_resizing=False)
        if config.max_layers and config.max_layers < causal_lm.config.num_hidden_layers:
            _truncate_layers(causal_lm, config.max_layers)
        for p in causal_lm.parameters():
            p.requires_grad_(False)
        emb = causal_lm.get_input_embeddings().weight
        hidden = emb.shape[1]
        mean = emb.detach().float().mean(0)
        std = emb.detach().float().std(0).mean().item()
        gen = torch.Generator().manual_seed(0)
        init = mean + std * torch.randn(num_aff_tokens, hidden, generator=gen)
        self.aff_embed = nn.Parameter(init.to(emb.dtype).clone())
        self.aff_out = nn.Parameter(init.to(emb.dtype).clone())
        lora = LoraConfig(
            r=config.lora_r,
            lora_alpha=config.lora_alpha,
            lora_dropout=config.lora_dropout,
            target_modules=list(config.lora_targets),
            bias="none",
        )
        try:
            self.llm = get_peft_model(causal_lm, lora)
        except ValueError as err:
            raise ValueError(
                f"LoRA targets {config.lora_targets} not found in {type(causal_lm).__name__}; "
                f"set language_model.lora_targets (Llama/Qwen3: q_proj, k_proj, v_proj, o_proj; "
                f"Phi-3/4: qkv_proj, o_proj): {err}"
            ) from err
        params = inspect.signature(self.backbone.forward).parameters
        self._cache_kw = "cache" if "cache" in params else "past_key_values"
        self._preamble_ids = self.encode(config.preamble)

    # ----------------------------------------------------------------------------- plumbing
    @property
    def backbone(self) -> nn.Module:
        """The decoder stack (no LM head), with LoRA layers in place."""
        return self.llm.get_base_model().get_decoder()

    @property
    def lm_head(self) -> nn.Module:
        return self.llm.get_base_model().get_output_embeddings()

    @property
    def hidden_size(self) -> int:
        return int(self.aff_embed.shape[1])

    def encode(self, text: str) -> list[int]:
        return list(self.tokenizer(text, add_special_tokens=False)["input_ids"])

    def embed(self, ids: torch.Tensor) -> torch.Tensor:
        """Input embeddings ``(B, L, H)`` of ``ids (B, L)``; affordance tokens use ``aff_embed``."""
        table = self.llm.get_base_model().get_input_embeddings()
        out = table(ids)
        for j, tid in enumerate(self.aff_ids):
            hit = (ids == tid).unsqueeze(-1)
            out = torch.where(hit, self.aff_embed[j].to(out.dtype), out)
        return out

    def _run(self, embeds: torch.Tensor, mask: torch.Tensor, cache=None, use_cache: bool = False):
        kwargs = {"inputs_embeds": embeds, "attention_mask": mask, "use_cache": use_cache}
        if cache is not None:
            kwargs[self._cache_kw] = cache
        out = self.backbone(**kwargs)
        new_cache = None
        if use_cache:
            new_cache = out["cache"] if "cache" in out else out["past_key_values"]
        return out.last_hidden_state, new_cache

    # ----------------------------------------------------------------------------- prompt
    def prefix_embeds(self, scene_tokens: torch.Tensor) -> torch.Tensor:
        """``[preamble][scene tokens]`` as embeddings ``(B, P, H)``; ``scene_tokens (B, S, H)``."""
        b = scene_tokens.shape[0]
        ids = torch.tensor(self._preamble_ids, dtype=torch.long, device=scene_tokens.device)
        pre = self.embed(ids.unsqueeze(0)).expand(b, -1, -1)
        return torch.cat([pre, scene_tokens.to(pre.dtype)], dim=1)

    def suffix_batch(
        self,
        queries: Sequence[str],
        answers: Sequence[str] | None = None,
        *,
        truncate_after_aff: bool = False,
        device: torch.device | str = "cpu",
    ) -> SuffixBatch:
        """Tokenise ``query_template`` + answer per query, right-padded.

        With ``truncate_after_aff`` the suffix stops at ``<AFF_{K-1}>`` (inference: causal
        attention makes later tokens irrelevant to the affordance states). Otherwise the EOS
        token is appended so the LM loss also teaches the model to stop.
        """
        if answers is None:
            answers = [default_answer(self.num_aff_tokens, self.config.answer_template)] * len(
                queries
            )
        if len(answers) != len(queries):
            raise ValueError(f"got {len(queries)} instructions but {len(answers)} answers")
        rows, label_rows, aff_rows = [], [], []
        eos = self.tokenizer.eos_token_id
        for q, a in zip(queries, answers):
            if not isinstance(q, str) or not q.strip():
                raise ValueError(f"instruction must be a non-empty string, got {q!r}")
            q_ids = self.encode(self.config.query_template.format(query=q))
            a_ids = self.encode(a)
            pos = []
            for j, tid in enumerate(self.aff_ids):
                if tid not in a_ids:
                    raise ValueError(
                        f"answer {a!r} lacks <AFF_{j}>; use default_answer() or include all K"
                    )
                pos.append(len(q_ids) + a_ids.index(tid))
            if truncate_after_aff:
                a_ids = a_ids[: max(pos) - len(q_ids) + 1]
            elif eos is not None:
                a_ids = [*a_ids, eos]
            ids = q_ids + a_ids
            labels = [IGNORE_INDEX] * len(ids)
            # Position i predicts token i + 1: the last query token predicts the first answer token.
            for i in range(len(q_ids) - 1, len(ids) - 1):
                labels[i] = ids[i + 1]
            rows.append(ids)
            label_rows.append(labels)
            aff_rows.append(pos)
        length = max(len(r) for r in rows)
        pad = self.tokenizer.pad_token_id
        ids = torch.full((len(rows), length), pad, dtype=torch.long)
        mask = torch.zeros(len(rows), length, dtype=torch.long)
        labels = torch.full((len(rows), length), IGNORE_INDEX, dtype=torch.long)
        for i, (r, lab) in enumerate(zip(rows, label_rows)):
            ids[i, : len(r)] = torch.tensor(r)
            mask[i, : len(r)] = 1
            labels[i, : len(lab)] = torch.tensor(lab)
        return SuffixBatch(
            ids=ids.to(device),
            mask=mask.to(device),
            aff_positions=torch.tensor(aff_rows, device=device),
            labels=labels.to(device),
        )

    # ----------------------------------------------------------------------------- passes
    def forward_full(self, prefix: torch.Tensor, suffix: SuffixBatch) -> torch.Tensor:
        """One pass over ``[prefix (B, P, H)][suffix]`` -> suffix hidden states ``(B, L, H)``."""
        b, p = prefix.shape[:2]
        embeds = torch.cat([prefix, self.embed(suffix.ids)], dim=1)
        mask = torch.cat(
            [torch.ones(b, p, dtype=suffix.mask.dtype, device=prefix.device), suffix.mask], dim=1
        )
        hidden, _ = self._run(embeds, mask)
        return hidden[:, p:]

    @torch.no_grad()
    def cache_prefix(self, prefix: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Run the prefix ``(1, P, H)`` once; per-layer ``(keys, values)`` shared by all queries."""
        mask = torch.ones(prefix.shape[:2], dtype=torch.long, device=prefix.device)
        _, cache = self._run(prefix, mask, use_cache=True)
        return [(layer.keys, layer.values) for layer in cache.layers]

    def _expand_cache(self, kv: list[tuple[torch.Tensor, torch.Tensor]], batch: int):
        from transformers import DynamicCache

        # expand() is a view; the cache concatenates new keys into fresh tensors, so the shared
        # prefix is never written to.
        data = [(k.expand(batch, -1, -1, -1), v.expand(batch, -1, -1, -1)) for k, v in kv]
        return DynamicCache(ddp_cache_data=data, config=self.llm.get_base_model().config)

    def forward_cached(
        self, kv: list[tuple[torch.Tensor, torch.Tensor]], suffix: SuffixBatch
    ) -> torch.Tensor:
        """Run only the suffix over a cached prefix -> suffix hidden states ``(Q, L, H)``."""
        q = suffix.ids.shape[0]
        p = kv[0][0].shape[-2]
        cache = self._expand_cache(kv, q)
        mask = torch.cat(
            [torch.ones(q, p, dtype=suffix.mask.dtype, device=suffix.ids.device), suffix.mask],
            dim=1,
        )
        hidden, _ = self._run(self.embed(suffix.ids), mask, cache=cache, use_cache=True)
        return hidden

    @staticmethod
    def gather_aff(hidden: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """Hidden states ``(B, K, H)`` at ``positions (B, K)`` of ``hidden (B, L, H)``."""
        return torch.gather(hidden, 1, positions.unsqueeze(-1).expand(-1, -1, hidden.shape[-1]))

    def logits(self, hidden: torch.Tensor) -> torch.Tensor:
        """Vocabulary logits ``(..., V)`` with the affordance tokens' columns from ``aff_out``."""
        out = self.lm_head(hidden)
        aff = hidden @ self.aff_out.to(hidden.dtype).t()
        idx = torch.tensor(self.aff_ids, device=hidden.device)
        return out.index_copy(-1, idx, aff.to(out.dtype))

    def lm_loss(self, hidden: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Cross-entropy of the answer tokens; only labelled positions go through the LM head."""
        sel = labels != IGNORE_INDEX
        if not sel.any():
            return hidden.sum() * 0.0
        logits = self.logits(hidden[sel])
        return F.cross_entropy(logits.float(), labels[sel])

    @torch.no_grad()
    def generate(
        self,
        kv: list[tuple[torch.Tensor, torch.Tensor]],
        query: str,
        *,
        max_new_tokens: int = 32,
        logits_processor: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    ) -> tuple[list[int], torch.Tensor | None]:
        """Greedy token-by-token generation after the cached prefix.

        Returns the generated ids and the affordance states ``(K, H)``: the last-layer hidden
        state of each ``<AFF_j>`` when it is fed back as input (the same state a single pass
        over the finished answer gives), or ``None`` if not all K tokens were generated.
        ``logits_processor(input_ids (1, L), scores (1, V)) -> scores`` as in Hugging Face.
        """
        device = kv[0][0].device
        q_ids = self.encode(self.config.query_template.format(query=query))
        ids = torch.tensor([q_ids], device=device)
        cache = self._expand_cache(kv, 1)
        p = kv[0][0].shape[-2]
        seen: list[int] = []
        states: dict[int, torch.Tensor] = {}
        step_in = ids
        eos = self.tokenizer.eos_token_id
        for _ in range(max_new_tokens + 1):
            mask = torch.ones(1, p + len(q_ids) + len(seen), dtype=torch.long, device=device)
            hidden, cache = self._run(self.embed(step_in), mask, cache=cache, use_cache=True)
            if seen and seen[-1] in self.aff_ids:
                states[self.aff_ids.index(seen[-1])] = hidden[0, -1]
            if len(states) == self.num_aff_tokens or len(seen) >= max_new_tokens:
                break
            scores = self.logits(hidden[:, -1])
            if logits_processor is not None:
                scores = logits_processor(torch.tensor([q_ids + seen], device=device), scores)
            nxt = int(scores.argmax(-1))
            if eos is not None and nxt == eos:
                break
            seen.append(nxt)
            step_in = torch.tensor([[nxt]], device=device)
        if len(states) < self.num_aff_tokens:
            return seen, None
        return seen, torch.stack([states[j] for j in range(self.num_aff_tokens)])


def _truncate_layers(causal_lm: nn.Module, keep: int) -> None:
    decoder = causal_lm.get_decoder()
    decoder.layers = decoder.layers[:keep]
    cfg = causal_lm.config
    cfg.num_hidden_layers = keep
    if isinstance(getattr(cfg, "layer_types", None), list):
        cfg.layer_types = cfg.layer_types[:keep]


# --------------------------------------------------------------------------------- inference
def _merged_weight(module: nn.Module) -> torch.Tensor:
    """The effective ``(out, in)`` weight of a linear layer, with any active LoRA merged."""
    base = getattr(module, "base_layer", None)
    if base is None:
        if getattr(module, "bias", None) is not None:
            raise ValueError(f"{type(module).__name__} has a bias; the fused decoder expects none")
        return module.weight.detach().float().clone()
    if getattr(base, "bias", None) is not None:
        raise ValueError("LoRA base layer has a bias; the fused decoder expects none")
    if any(getattr(module, "use_dora", {}).values()):
        raise ValueError("DoRA adapters are not supported by the fused decoder")
    weight = base.weight.detach().float().clone()
    if not getattr(module, "merged", False):
        for name in module.active_adapters:
            if name in module.lora_A:
                weight += module.get_delta_weight(name).detach().float()
    return weight


def _linear(weight: torch.Tensor) -> nn.Linear:
    out = nn.Linear(weight.shape[1], weight.shape[0], bias=False)
    out.weight = nn.Parameter(weight, requires_grad=False)
    return out


def _rms_norm(x: torch.Tensor, weight: torch.Tensor, eps: float) -> torch.Tensor:
    if x.dtype == torch.float32:
        return F.rms_norm(x, weight.shape, weight, eps)
    h = x.float()
    h = h * torch.rsqrt(h.pow(2).mean(-1, keepdim=True) + eps)
    return (weight * h).to(x.dtype)


def _decoder_layer(attention, mlp, inputs, sizes):
    """One Llama layer of :class:`FusedDecoder` on the 2-D residual stream ``x``: attention
    ``(x, norm_in, qkv, o, norm_post)`` weights, ``mlp`` the ``(gate, up, down)`` weights,
    ``inputs`` the rotary ``cos``/``sin``, the additive ``mask`` and its one-head ``causal`` form,
    the past keys/values (``None``: no prefix) and ``at``, the positions the last layer keeps
    (``None``: every position); ``sizes`` ``(q_len, length, heads, kv_heads, head_dim, eps)``.
    Returns the new stream and this layer's keys and values (past included)."""
    x, norm_in, qkv_w, o_w, norm_post = attention
    gate_w, up_w, down_w = mlp
    cos, sin, mask, causal, pk, pv, at = inputs
    q_len, length, nh, nkv, hd, eps = sizes
    group, half = nh // nkv, hd // 2
    n = length
    qkv = F.linear(_rms_norm(x, norm_in, eps), qkv_w).view(q_len, length, nh + 2 * nkv, hd)
    # Rotary embedding of the query and key heads at once.
    qk = qkv[:, :, : nh + nkv]
    qk = torch.addcmul(qk * cos, torch.cat([-qk[..., half:], qk[..., :half]], -1), sin)
    q = qk[:, :, :nh]
    k = qk[:, :, nh:].transpose(1, 2)
    v = qkv[:, :, nh + nkv :].transpose(1, 2)
    if pk is not None:
        k = torch.cat([pk.to(k.dtype).expand(q_len, -1, -1, -1), k], dim=2)
        v = torch.cat([pv.to(v.dtype).expand(q_len, -1, -1, -1), v], dim=2)
    else:
        k, v = k.contiguous(), v.contiguous()
    if at is not None:
        # The last layer's queries, residual and MLP at the kept positions only.
        n, width = at.shape[1], x.shape[-1]
        q = torch.gather(q, 1, at[:, :, None, None].expand(-1, -1, nh, hd))
        mask = causal[at].repeat_interleave(group, dim=1)[:, None]
        mask = mask.expand(-1, nkv, -1, -1).reshape(q_len * nkv, n * group, -1)
        x = torch.gather(x.view(q_len, length, width), 1, at[:, :, None].expand(-1, -1, width))
        x = x.reshape(q_len * n, width)
    q = q.reshape(q_len, n, nkv, group, hd).permute(0, 2, 1, 3, 4)
    scores = torch.baddbmm(
        mask,
        q.reshape(q_len * nkv, n * group, hd),
        k.view(q_len * nkv, -1, hd).transpose(1, 2),
        alpha=hd**-0.5,
    )
    a = torch.bmm(torch.softmax(scores, dim=-1), v.view(q_len * nkv, -1, hd))
    a = a.view(q_len, nkv, n, group, hd).permute(0, 2, 1, 3, 4).reshape(q_len * n, -1)
    x = torch.addmm(x, a, o_w.t())  # the residual added in the product
    h = _rms_norm(x, norm_post, eps)
    act = F.silu(F.linear(h, gate_w), inplace=True).mul_(F.linear(h, up_w))
    return torch.addmm(x, act, down_w.t()), k, v


class _FusedLayer(nn.Module):
    def __init__(self, layer: nn.Module) -> None:
        super().__init__()
        attn, mlp = layer.self_attn, layer.mlp
        self.qkv = _linear(
            torch.cat([_merged_weight(getattr(attn, n)) for n in ("q_proj", "k_proj", "v_proj")])
        )
        self.o = _linear(_merged_weight(attn.o_proj))
        # gate and up stay two products: one of twice the width ran slower here at ~20 tokens.
        self.gate = _linear(_merged_weight(mlp.gate_proj))
        self.up = _linear(_merged_weight(mlp.up_proj))
        self.down = _linear(_merged_weight(mlp.down_proj))
        self.register_buffer("norm_in", layer.input_layernorm.weight.detach().float().clone())
        self.register_buffer(
            "norm_post", layer.post_attention_layernorm.weight.detach().float().clone()
        )


class FusedDecoder(nn.Module):
    """An inference-only copy of a Llama decoder stack: LoRA merged into the base weights,
    q/k/v fused into one matrix product, rotary embedding applied to queries and keys at once,
    the causal mask built once per pass, no cache objects.

    ``precision``: ``'float32'`` or ``'bfloat16'`` (linear layers and activations in bf16, norms
    in float32 as in Hugging Face). It computes what :meth:`AffordanceLanguageModel.forward_cached`
    computes, to rounding (float32) or to bf16's error; a copy, so later changes to the language
    model's weights do not reach it. :meth:`unsupported_reason` says whether it can stand in.

    ``compile``: the passes after the chat prefix run all layers as one ``torch.compile``d graph
    (inductor's C++ kernels fuse each layer's norms, rotary embedding, softmax and activations,
    some 25 small operations a layer, around the matrix products). The same states to float
    rounding; where compiling fails (no C++ compiler) a warning says so and the layers run
    uncompiled. One layer compiled as a graph and run for each of the 30 layers in turn ran
    slower than not compiling at all (114 against 109 ms a query on the shipped model, 2 cores).

    Dynamic int8 quantisation of these layers (``torch.ao.quantization.quantize_dynamic``,
    per-channel weight scales, one activation scale per tensor) was measured and left out: its
    products ran 3.4x faster, but int8 in any one kind of projection moved the shipped model's
    affordance tokens by 22-155 % of their norm (q/k/v 47 %, or 22 % with SmoothQuant scales
    folded into the norm; o 24 %; gate/up 54 %, 34 % smoothed; down 155 %), the activations'
    outlier channels leaving the other channels a few int8 steps. Weight-only int8 products
    (``aten._weight_int8pack_mm``) ran no faster than float32 on an AVX2 CPU. Attention as one
    ``F.scaled_dot_product_attention`` call (``enable_gqa``) in place of the batched products
    and softmax gave the same states (3.7e-6 relative) in the same time (87.1 against 87.1 ms
    for a query's LLM pass, medians of 40 alternated, 2 threads), so it is not used.
    """

    def __init__(
        self, lm: AffordanceLanguageModel, precision: str = "float32", *, compile: bool = False
    ) -> None:
        super().__init__()
        problem = self.unsupported_reason(lm)
        if problem:
            raise ValueError(f"the fused decoder cannot run this language model: {problem}")
        if precision not in ("float32", "bfloat16"):
            raise ValueError(f"precision must be float32 or bfloat16, got {precision!r}")
        base = lm.llm.get_base_model()
        cfg = base.config
        decoder = base.get_decoder()
        self.precision = precision
        self.dtype = torch.bfloat16 if precision == "bfloat16" else torch.float32
        self.num_heads = cfg.num_attention_heads
        self.num_kv_heads = cfg.num_key_value_heads
        self.head_dim = getattr(cfg, "head_dim", None) or cfg.hidden_size // cfg.num_attention_heads
        self.eps = float(cfg.rms_norm_eps)
        self.layers = nn.ModuleList(
            _FusedLayer(layer) for layer in decoder.layers[: cfg.num_hidden_layers]
        )
        self.register_buffer("norm_out", decoder.norm.weight.detach().float().clone())
        rotary = decoder.rotary_emb
        self.register_buffer("inv_freq", rotary.inv_freq.detach().float().clone())
        self.rope_scale = float(rotary.attention_scaling)
        self.eval()
        if precision == "bfloat16":
            for layer in self.layers:
                for lin in (layer.qkv, layer.o, layer.gate, layer.up, layer.down):
                    lin.to(torch.bfloat16)
        # The passes after the chat prefix (every query) as one compiled graph of all layers;
        # shapes are dynamic, so a query of another length runs the same code (one query and a
        # batch of several are two graphs: torch specialises sizes of 1). The prefix itself runs
        # once per model, uncompiled, so that it costs no compilation of its own.
        self._compiled = torch.compile(self._layers, dynamic=True) if compile else None

    @property
    def compiled(self) -> bool:
        """Whether queries run as compiled code (``compile=True`` and compiling worked)."""
        return self._compiled is not None

    def _run_layers(self, *args):
        if self._compiled is not None and args[1] is not None:
            try:
                return self._compiled(*args)
            except Exception as exc:  # no C++ compiler, or a build the compiler cannot serve
                warnings.warn(
                    f"compiling the LLM layers failed, running them uncompiled: {exc}",
                    RuntimeWarning,
                    stacklevel=3,
                )
                self._compiled = None
        return self._layers(*args)

    def _layers(self, x, past, keep, rope_mask, sizes, return_cache):
        """Every layer on the residual stream ``x``; returns it, the per-layer keys/values
        (with ``return_cache``) and the positions per row left."""
        cos, sin, mask, causal = rope_mask
        length = sizes[1]
        cache: list[tuple[torch.Tensor, torch.Tensor]] = []
        n = length  # query positions per row of the batch
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            pk, pv = past[i] if past is not None else (None, None)
            at = keep if i == last else None
            x, k, v = _decoder_layer(
                (x, layer.norm_in, layer.qkv.weight, layer.o.weight, layer.norm_post),
                (layer.gate.weight, layer.up.weight, layer.down.weight),
                (cos, sin, mask, causal, pk, pv, at),
                sizes,
            )
            if return_cache:
                cache.append((k, v))
            if at is not None:
                n = at.shape[1]
        return x, cache, n

    @staticmethod
    def unsupported_reason(lm: AffordanceLanguageModel) -> str:
        """Why the fused decoder cannot stand in for ``lm`` (``''``: it can)."""
        try:
            base = lm.llm.get_base_model()
            cfg = base.config
            decoder = base.get_decoder()
        except AttributeError as err:
            return f"not a Hugging Face causal LM ({err})"
        if getattr(cfg, "model_type", "") != "llama":
            return f"model type {getattr(cfg, 'model_type', '?')!r} (only llama)"
        if getattr(cfg, "attention_bias", False) or getattr(cfg, "mlp_bias", False):
            return "biased attention or MLP projections"
        if getattr(cfg, "hidden_act", "silu") != "silu":
            return f"activation {cfg.hidden_act!r}"
        rope = getattr(cfg, "rope_parameters", None) or {}
        if rope.get("rope_type", "default") != "default":
            return f"rope type {rope.get('rope_type')!r}"
        if not hasattr(decoder, "rotary_emb") or not hasattr(decoder, "norm"):
            return "no rotary embedding or final norm on the decoder"
        return ""

    def _norm(self, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        return _rms_norm(x, weight, self.eps)

    def forward(
        self,
        embeds: torch.Tensor,
        past: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
        *,
        return_cache: bool = False,
        keep: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]] | None]:
        """Causal pass over ``embeds (Q, L, H)`` after ``past`` (per layer ``(keys, values)``,
        ``(1 or Q, kv_heads, P, head_dim)``, rotated; ``None``: no prefix).

        Returns the final-norm hidden states ``(Q, L, H)`` (float32) and, with
        ``return_cache``, the per-layer keys/values of ``past`` plus these positions. Rows may be
        right-padded: causal attention keeps padding out of every real position. With ``keep
        (Q, K)`` (positions into ``L``), only the states at those positions ``(Q, K, H)``: the
        last layer's attention, output projection and MLP run for them alone (the keys and
        values of every position are still computed).
        """
        if keep is not None and return_cache:
            raise ValueError("keep returns some positions only; it cannot build a cache")
        q_len, length = embeds.shape[0], embeds.shape[1]
        p = 0 if past is None else past[0][0].shape[-2]
        nh, nkv, hd = self.num_heads, self.num_kv_heads, self.head_dim
        group, rows = nh // nkv, q_len * length
        pos = torch.arange(p, p + length, device=embeds.device, dtype=torch.float32)
        freqs = pos[:, None] * self.inv_freq[None, :]
        emb = torch.cat([freqs, freqs], dim=-1)[:, None, :]  # (L, 1, hd): every head alike
        cos = (emb.cos() * self.rope_scale).to(self.dtype)
        sin = (emb.sin() * self.rope_scale).to(self.dtype)
        # Attention runs per key/value head over its group of query heads, the rows ordered
        # (position, head in group); the causal mask is additive and built once per pass.
        keys = torch.arange(p + length, device=embeds.device)
        hidden_key = keys[None, :] > keys[p:, None]  # (L, P + L): key j after query i
        causal = torch.zeros(hidden_key.shape, dtype=self.dtype, device=embeds.device)
        causal = causal.masked_fill_(hidden_key, float("-inf"))
        mask = causal.repeat_interleave(group, dim=0).expand(q_len * nkv, -1, -1).contiguous()
        x = embeds.reshape(rows, -1).to(self.dtype, copy=True)  # the residual stream, 2-D
        x, cache, n = self._run_layers(
            x,
            past,
            keep.to(x.device) if keep is not None else None,
            (cos, sin, mask, causal),
            (q_len, length, nh, nkv, hd, self.eps),
            return_cache,
        )
        out = self._norm(x, self.norm_out).float().view(q_len, n, -1)
        return out, (cache if return_cache else None)
