"""The fused inference decoder computes what the Hugging Face LLM with LoRA computes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from modeling_helpers import cloud, perturb_zero_inits, tiny

from voxafford_core.modeling.language_model import FusedDecoder

TEXTS = ["grasp", "pour the hot water out of the kettle", "lift it"]


@pytest.fixture(scope="module")
def model():
    m = tiny(ablation={"llm_input": "point"}).eval()
    perturb_zero_inits(m)
    return m


def _hf_and_fused(model, precision):
    lm = model.language_model
    fused = FusedDecoder(lm, precision)
    with torch.no_grad():
        scene = model.encode_scene(cloud(1), cache_prefix=True)
        suffix = lm.suffix_batch(TEXTS, truncate_after_aff=True)
        ref = lm.forward_cached(scene.prefix_cache, suffix)
        _, kv = fused(scene.prefix.float(), None, return_cache=True)
        got, _ = fused(lm.embed(suffix.ids).float(), kv)
    return ref, got, suffix, scene, kv


def test_fused_float32_matches_the_lora_llm_at_every_real_position(model):
    ref, got, suffix, _, _ = _hf_and_fused(model, "float32")
    assert got.shape == ref.shape
    real = suffix.mask.bool()
    # The LoRA deltas are large here (B ~ 0.3 N(0, 1)), so merging them is a real change ...
    lora_b = [p for n, p in model.language_model.named_parameters() if "lora_B" in n]
    assert lora_b and all(float(p.detach().abs().max()) > 0.1 for p in lora_b)
    # ... and the fused pass still gives the same states to rounding.
    err = (got - ref)[real].abs().max()
    assert float(err) < 1e-4 * float(ref[real].abs().max())
    assert not torch.allclose(got[0, 0], got[1, 0] * 0.5)  # the states are not trivial


def test_fused_prefix_cache_equals_the_hugging_face_cache(model):
    _, _, _, scene, kv = _hf_and_fused(model, "float32")
    assert len(kv) == len(scene.prefix_cache)
    for (k, v), (hk, hv) in zip(kv, scene.prefix_cache):
        assert k.shape == hk.shape and v.shape == hv.shape
        torch.testing.assert_close(k, hk, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(v, hv, atol=1e-5, rtol=1e-5)


def test_fused_pass_without_a_prefix_equals_one_pass_over_the_whole_prompt(model):
    lm = model.language_model
    fused = FusedDecoder(lm, "float32")
    with torch.no_grad():
        scene = model.encode_scene(cloud(1))
        suffix = lm.suffix_batch(TEXTS[:1], truncate_after_aff=True)
        ref = lm.forward_full(scene.prefix, suffix)
        whole = torch.cat([scene.prefix, lm.embed(suffix.ids)], dim=1).float()
        got, _ = fused(whole, None)
    torch.testing.assert_close(got[:, scene.prefix.shape[1] :], ref, atol=1e-4, rtol=1e-4)


def test_fused_decoder_is_a_copy(model):
    lm = model.language_model
    fused = FusedDecoder(lm, "float32")
    before = fused.layers[0].qkv.weight.clone()
    lora_a = next(p for n, p in lm.named_parameters() if "lora_A" in n)
    with torch.no_grad():
        lora_a.add_(1.0)
        try:
            assert torch.equal(fused.layers[0].qkv.weight, before)
            assert not torch.equal(FusedDecoder(lm, "float32").layers[0].qkv.weight, before)
        finally:
            lora_a.sub_(1.0)


def test_bfloat16_stays_close(model):
    ref, got, suffix, _, _ = _hf_and_fused(model, "bfloat16")
    real = suffix.mask.bool()
    rel = (got - ref)[real].norm() / ref[real].norm()
    assert torch.isfinite(got).all() and 1e-6 < float(rel) < 0.05, float(rel)


def test_unknown_precision_and_unsupported_models_are_refused(model):
    with pytest.raises(ValueError, match="precision"):
        FusedDecoder(model.language_model, "int8")
    assert FusedDecoder.unsupported_reason(model.language_model) == ""

    class NotHF(torch.nn.Module):
        llm = None

    assert "not a Hugging Face" in FusedDecoder.unsupported_reason(NotHF())


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_the_last_layer_at_the_kept_positions_gives_those_positions_states(model, precision):
    """``keep``: the affordance tokens' states of a padded batch, the last layer run for them
    alone, equal the full pass's states there."""
    lm = model.language_model
    fused = FusedDecoder(lm, precision)
    with torch.no_grad():
        scene = model.encode_scene(cloud(1))
        _, kv = fused(scene.prefix.float(), None, return_cache=True)
        suffix = lm.suffix_batch(TEXTS, truncate_after_aff=True)
        embeds = lm.embed(suffix.ids).float()
        full, _ = fused(embeds, kv)
        kept, cache = fused(embeds, kv, keep=suffix.aff_positions)
        # Without a prefix too.
        whole, _ = fused(embeds, None)
        whole_kept, _ = fused(embeds, None, keep=suffix.aff_positions)
    assert cache is None and kept.shape == (
        len(TEXTS),
        suffix.aff_positions.shape[1],
        full.shape[-1],
    )
    tol = 1e-5 if precision == "float32" else 2e-2
    scale = float(full.abs().max())
    for a, b in (
        (kept, lm.gather_aff(full, suffix.aff_positions)),
        (whole_kept, lm.gather_aff(whole, suffix.aff_positions)),
    ):
        assert float((a - b).abs().max()) <= tol * scale
    with pytest.raises(ValueError, match="cache"):
        fused(embeds, kv, keep=suffix.aff_positions, return_cache=True)


COMPILED_CHECK = """
import sys, torch
from modeling_helpers import cloud, perturb_zero_inits, tiny
from voxafford_core.modeling.language_model import FusedDecoder
m = tiny(ablation={"llm_input": "point"}).eval()
perturb_zero_inits(m)
lm = m.language_model
plain, compiled = FusedDecoder(lm, "float32"), FusedDecoder(lm, "float32", compile=True)
worst = 0.0
with torch.no_grad():
    scene = m.encode_scene(cloud(1))
    _, kv = plain(scene.prefix.float(), None, return_cache=True)
    for texts in (sys.argv[1:2], sys.argv[1:]):  # one query and a batch (two compiled graphs)
        embeds = lm.embed(lm.suffix_batch(texts, truncate_after_aff=True).ids).float()
        ref, _ = plain(embeds, kv)
        got, _ = compiled(embeds, kv)
        worst = max(worst, float((got - ref).abs().max() / ref.abs().max()))
print("compiled", compiled.compiled, "worst", worst)
"""


def test_compiled_layers_give_the_uncompiled_states(tmp_path):
    # In a process of its own: the compiler's worker threads and caches stay out of the
    # test session.
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "inductor")}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-c", COMPILED_CHECK, *TEXTS],
        env=env,
        capture_output=True,
        text=True,
        timeout=540,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    words = out.stdout.split()
    assert words[:2] == ["compiled", "True"], out.stdout  # it ran compiled, no fallback
    assert float(words[3]) < 1e-4, out.stdout
    assert any((tmp_path / "inductor").iterdir())  # and kept its kernels where it was told


def test_a_failed_compilation_warns_and_runs_uncompiled(model, monkeypatch):
    def broken(fn, **kwargs):
        def run(*args, **kw):
            raise RuntimeError("no C++ compiler here")

        return run

    monkeypatch.setattr(torch, "compile", broken)
    lm = model.language_model
    fused = FusedDecoder(lm, "float32", compile=True)
    with torch.no_grad():
        scene = model.encode_scene(cloud(1))
        _, kv = fused(scene.prefix.float(), None, return_cache=True)  # the prefix: uncompiled
        assert fused.compiled
        embeds = lm.embed(lm.suffix_batch(TEXTS, truncate_after_aff=True).ids).float()
        with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler here"):
            got, _ = fused(embeds, kv)
        ref, _ = FusedDecoder(lm, "float32")(embeds, kv)
    assert not fused.compiled
    torch.testing.assert_close(got, ref, atol=0, rtol=0)
