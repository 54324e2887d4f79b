"""The composed tiny model: training API, gradients, ablations, single pass vs generate."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from modeling_helpers import cloud, perturb_zero_inits, tiny

from voxafford_core.modeling.language_model import DEFAULT_ANSWER, default_answer
from voxafford_core.training import fits


@pytest.fixture(scope="module")
def model():
    return tiny()


def test_forward_shapes_and_losses(model):
    out = model(cloud(2), ["grasp the mug", "pour the water"], labels_text=True)
    assert out.logits.shape == (2, 256)
    assert out.lm_loss is not None and out.lm_loss.ndim == 0 and torch.isfinite(out.lm_loss)
    assert out.aux["tokens"].shape == (2, 3, 32) and out.aux["gate"].shape == (2, 3)
    assert model(cloud(2), ["a", "b"], labels_text=False).lm_loss is None


def test_default_answer_contains_the_k_tokens():
    assert DEFAULT_ANSWER == "Sure, <AFF_0><AFF_1><AFF_2>."
    assert default_answer(1) == "Sure, <AFF_0>."


def test_answer_without_aff_tokens_is_rejected(model):
    with pytest.raises(ValueError, match="AFF_0"):
        model(cloud(1), ["grasp"], answers=["no tokens here"])


def test_identity_paths_at_init(model):
    out = model(cloud(1), ["grasp"], labels_text=False)
    assert torch.equal(out.aux["enhanced_tokens"], out.aux["tokens"])
    seen = {}
    hook = model.decoder.register_forward_hook(lambda m, args, o: seen.update(features=args[1]))
    try:
        scene = model.encode_scene(cloud(1))
        model.decode(scene, ["grasp"])
    finally:
        hook.remove()
    assert torch.equal(seen["features"], scene.features)


def _grads(model, stage):
    perturb_zero_inits(model)
    model.freeze_for_stage(stage)
    model.zero_grad(set_to_none=True)
    out = model(cloud(2), ["grasp the mug", "pour"], labels_text=True)
    (out.logits.square().mean() + out.lm_loss).backward()
    return {n: p for n, p in model.named_parameters()}


def test_stage2_gradients_reach_every_trainable_part_and_no_frozen_one():
    model = tiny()
    params = _grads(model, 2)
    trainable = [n for n, p in params.items() if p.requires_grad]
    frozen = [n for n, p in params.items() if not p.requires_grad]
    assert any("lora_A" in n for n in trainable) and "language_model.aff_embed" in trainable
    assert not any(n.startswith(("point_encoder.", "voxel_encoder.")) for n in trainable)
    assert all(
        "lora_" in n or n.startswith("language_model.aff") or not n.startswith("language_model.")
        for n in trainable
    )
    for n in trainable:
        g = params[n].grad
        assert g is not None and g.abs().sum() > 0, f"no gradient reached {n}"
    for n in frozen:
        assert params[n].grad is None, f"frozen {n} got a gradient"
    groups = {model._group_of(n) for n in trainable}
    assert groups == {
        "lora",
        "aff_tokens",
        "scene_projector",
        "token_projection",
        "fusion",
        "propagation",
        "injection",
        "point_backbone",
        "decoder",
    }


def test_stage1_trains_backbone_decoder_and_query_adapters_not_fusion_or_backbones():
    model = tiny()
    params = _grads(model, 1)
    groups = {model._group_of(n) for n, p in params.items() if p.requires_grad}
    assert groups == {
        "lora",
        "aff_tokens",
        "scene_projector",
        "token_projection",
        "propagation",
        "injection",
        "point_backbone",
        "decoder",
    }
    for n, p in params.items():
        if model._group_of(n) in groups:
            assert p.grad is not None and p.grad.abs().sum() > 0, f"no gradient reached {n}"
        else:
            assert not p.requires_grad and p.grad is None, n
    assert not any(p.requires_grad for n, p in params.items() if n.startswith("fusion."))
    with pytest.raises(ValueError, match="stage"):
        model.freeze_for_stage(3)


def test_scene_index_runs_many_queries_over_each_scene_as_if_separately():
    model = tiny().eval()
    pts = cloud(2)
    texts = ["grasp the mug", "pour", "cut it", "open"]
    index = torch.tensor([0, 0, 1, 1])
    with torch.no_grad():
        grouped = model(pts, texts, labels_text=False, scene_index=index).logits
        single = model(pts[index], texts, labels_text=False).logits
    assert grouped.shape == (4, pts.shape[1])
    assert torch.allclose(grouped, single, atol=1e-5)
    assert not torch.allclose(grouped[0], grouped[2])
    with pytest.raises(ValueError, match="scene_index"):
        model(pts, texts, labels_text=False, scene_index=torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        model(pts, texts, labels_text=False, scene_index=torch.tensor([0, 1, 2, 0]))


def _run_with_hooks(model, points, text="grasp the mug"):
    seen = {}
    hooks = [
        model.prompt.register_forward_hook(lambda m, a, o: seen.update(prompt_in=a[1])),
        model.injection.register_forward_hook(lambda m, a, o: seen.update(inject_in=a[1], f_hat=o)),
        model.decoder.register_forward_hook(lambda m, a, o: seen.update(decoder_features=a[1])),
    ]
    try:
        with torch.no_grad():
            scene = model.encode_scene(points)
            out = model.decode(scene, [text])
    finally:
        for h in hooks:
            h.remove()
    return scene, out, seen


def test_full_model_routes_enhanced_to_prompt_and_original_to_injection():
    model = tiny()
    perturb_zero_inits(model)
    scene, out, seen = _run_with_hooks(model, cloud(1))
    t, t_hat = out.aux["tokens"], out.aux["enhanced_tokens"]
    assert not torch.allclose(t, t_hat)
    assert torch.equal(seen["prompt_in"], t_hat) and torch.equal(seen["inject_in"], t)
    assert not torch.allclose(seen["decoder_features"], scene.features)


@pytest.mark.parametrize(
    ("switch", "check"),
    [
        (
            {"use_fusion": False},
            lambda s, o, seen: torch.equal(o.aux["enhanced_tokens"], o.aux["tokens"]),
        ),
        (
            {"use_injection": False},
            lambda s, o, seen: (
                torch.equal(seen["decoder_features"], s.features) and "inject_in" not in seen
            ),
        ),
        (
            {"prompt_tokens": "original", "injection_tokens": "enhanced"},
            lambda s, o, seen: (
                torch.equal(seen["prompt_in"], o.aux["tokens"])
                and torch.equal(seen["inject_in"], o.aux["enhanced_tokens"])
            ),
        ),
        (
            {"prompt_tokens": "enhanced", "injection_tokens": "enhanced"},
            lambda s, o, seen: (
                torch.equal(seen["prompt_in"], o.aux["enhanced_tokens"])
                and torch.equal(seen["inject_in"], o.aux["enhanced_tokens"])
            ),
        ),
        (
            {"prompt_tokens": "original", "injection_tokens": "original"},
            lambda s, o, seen: (
                torch.equal(seen["prompt_in"], o.aux["tokens"])
                and torch.equal(seen["inject_in"], o.aux["tokens"])
            ),
        ),
        ({"gate": "direct_add"}, lambda s, o, seen: torch.equal(o.aux["gate"], torch.ones(1, 3))),
    ],
)
def test_ablation_switches(switch, check):
    model = tiny(ablation=switch)
    perturb_zero_inits(model)
    scene, out, seen = _run_with_hooks(model, cloud(1))
    assert check(scene, out, seen)
    assert torch.isfinite(out.logits).all()


def test_concat_aggregation_uses_projection():
    model = tiny(ablation={"aggregation": "concat"})
    assert hasattr(model.prompt, "concat_proj") and not hasattr(model.prompt, "cross_attn")
    assert model(cloud(1), ["grasp"], labels_text=False).logits.shape == (1, 256)


@pytest.mark.parametrize(
    ("scales", "level"), [((16,), 16), ((32,), 32), ((64,), 64), ((32, 32, 32), 32)]
)
def test_scale_ablations_pair_tokens_with_scales(scales, level):
    model = tiny(ablation={"scales": scales})
    k = len(scales)
    assert model.config.num_aff_tokens == k and len(model.language_model.aff_ids) == k
    ch = model.voxel_encoder.scale_channels[level]
    assert all(r.phi.in_features == ch for r in model.fusion.retrieval)
    out = model(cloud(1), ["grasp"], labels_text=True)
    assert out.aux["tokens"].shape == (1, k, 32) and out.logits.shape == (1, 256)


@pytest.mark.parametrize(
    ("llm_input", "extra"), [("point", 17), ("voxel", 16), ("both", 33), ("none", 0)]
)
def test_llm_input_ablation_changes_the_prompt(llm_input, extra):
    model = tiny(ablation={"llm_input": llm_input})
    scene = model.encode_scene(cloud(1))
    pre = len(model.language_model._preamble_ids)
    assert scene.prefix.shape[1] == pre + extra  # point: 1 cls + 16 groups; voxel: 16 group centres
    assert model.decode(scene, ["grasp"]).logits.shape == (1, 256)


def test_cached_prefix_equals_full_pass_and_padding_is_harmless():
    model = tiny().eval()
    perturb_zero_inits(model)
    texts = ["grasp", "pour the hot water out of the kettle"]
    with torch.no_grad():
        scene = model.encode_scene(cloud(1))
        full = model.decode(scene, texts).logits
        cached_scene = model.encode_scene(cloud(1), cache_prefix=True)
        cached = model.decode(cached_scene, texts).logits
        alone = model.decode(cached_scene, texts[:1]).logits
    assert torch.allclose(full, cached, atol=1e-5)
    assert torch.allclose(alone[0], cached[0], atol=1e-5)


def test_single_pass_and_generate_give_the_same_token_states():
    model = tiny().eval()
    perturb_zero_inits(model)
    lm = model.language_model
    query = "grasp the mug"
    answer = lm.encode(DEFAULT_ANSWER)
    n_query = len(lm.encode(lm.config.query_template.format(query=query)))

    def force_answer(input_ids, scores):
        # The random model would not produce the answer by itself; this makes it do so.
        forced = torch.full_like(scores, float("-inf"))
        forced[..., answer[input_ids.shape[1] - n_query]] = 0.0
        return forced

    with torch.no_grad():
        scene = model.encode_scene(cloud(1), cache_prefix=True)
        generated, states = lm.generate(scene.prefix_cache, query, logits_processor=force_answer)
        suffix = lm.suffix_batch([query], truncate_after_aff=True)
        hidden = lm.forward_cached(scene.prefix_cache, suffix)
        single = lm.gather_aff(hidden, suffix.aff_positions)[0]
    assert generated == answer[: len(generated)] and set(lm.aff_ids) <= set(generated)
    assert states is not None and torch.allclose(states, single, atol=1e-5)
    # Unforced, the random model does not emit all K tokens: generate reports that.
    _, none_states = lm.generate(scene.prefix_cache, query, max_new_tokens=4)
    assert none_states is None


def test_token_projection_calibration_standardises_the_states_once():
    model = tiny().eval()
    proj = model.token_projection
    assert not bool(proj.calibrated)
    pts = cloud(2)
    texts = ["grasp the mug", "pour", "cut it", "open"]
    index = torch.tensor([0, 0, 1, 1])
    assert fits.calibrate_token_projection(model, pts, texts, index)
    scene = model.encode_scene(pts).select(index)
    suffix = model.language_model.suffix_batch(texts, truncate_after_aff=True)
    with torch.no_grad():
        hidden, _ = model.affordance_tokens(scene, suffix)
        states = model.language_model.gather_aff(hidden, suffix.aff_positions).flatten(0, 1)
        z = (states - proj.mean) * proj.inv_std
    assert torch.allclose(z.mean(0), torch.zeros_like(z[0]), atol=1e-4)
    assert z.std(0).mean() == pytest.approx(1.0, abs=0.05)
    # Once calibrated it stays, and the statistics travel in the trainable state.
    mean = proj.mean.clone()
    assert not fits.calibrate_token_projection(
        model, pts[:1], ["pour", "grasp"], torch.tensor([0, 0])
    )
    assert torch.equal(proj.mean, mean)
    state = model.trainable_state_dict()
    assert {"token_projection.mean", "token_projection.inv_std"} <= set(state)
    with pytest.raises(ValueError, match="finite"):
        proj.calibrate(torch.full((4, proj.mean.shape[0]), float("nan")))


def test_fitted_prompt_head_makes_each_query_prompt_its_target():
    model = tiny().eval()
    perturb_zero_inits(model)  # the fit must also reset the prompt's aggregation ...
    with torch.no_grad():
        for w in model.fusion.W:  # ... while the fusion is the identity, as stage 1 leaves it
            w.weight.zero_()
    pts = cloud(2)
    texts = ["grasp the mug", "pour", "cut it", "open", "lift the pan", "wrap it"]
    index = torch.tensor([0, 0, 0, 1, 1, 1])
    dim = model.config.decoder.dim
    gen = torch.Generator().manual_seed(5)
    targets = torch.randn(len(texts), dim, generator=gen)
    norm_w, norm_b = (
        1.0 + 0.1 * torch.randn(dim, generator=gen),
        0.1 * torch.randn(dim, generator=gen),
    )
    features = fits.prompt_head_features(model, pts, texts, index)
    assert features.shape == (len(texts), model.token_projection.mlp.layers[-1].in_features)
    expected = torch.nn.functional.layer_norm(targets, (dim,), norm_w, norm_b)
    for share in (0.0, 0.5):
        residual = fits.fit_prompt_head(
            model, features, targets, norm_w, norm_b, ridge=1e-9, aggregation_share=share
        )
        assert residual < 1e-3  # six queries, more features than queries: an exact fit
        with torch.no_grad():
            out = model(pts, texts, labels_text=False, scene_index=index)
        assert torch.allclose(out.aux["prompt"][:, 0], expected, atol=1e-3)
        # With a share of the prompt in the aggregation, the fusion's W_j get gradient from
        # the first step; with a zero aggregation they get none.
        model.zero_grad()
        out = model(pts, texts, labels_text=False, scene_index=index)
        out.aux["prompt"].pow(3).sum().backward()
        grads = [float(w.weight.grad.abs().max()) for w in model.fusion.W]
        assert (min(grads) > 1e-6) if share else (max(grads) == 0.0)
    model.zero_grad()
    # A heavy ridge shrinks the fit towards the mean target: the residual grows.
    assert fits.fit_prompt_head(model, features, targets, norm_w, norm_b, ridge=1e3) > 0.5
    with pytest.raises(ValueError, match="targets"):
        fits.fit_prompt_head(model, features, targets[:, :3], norm_w, norm_b)
    with pytest.raises(ValueError, match="finite"):
        fits.fit_prompt_head(
            model, features, torch.full_like(targets, float("nan")), norm_w, norm_b
        )


def test_token_projection_fitted_on_text_sends_each_query_to_its_own_target():
    model = tiny().eval()
    perturb_zero_inits(model)
    with torch.no_grad():
        for w in model.fusion.W:
            w.weight.zero_()
    pts = cloud(1)
    texts = ["grasp the mug", "pour from the mug", "cut with it", "open the bottle"] * 3
    texts = [f"{t} {tail}" for t, tail in zip(texts, ["now"] * 4 + ["please"] * 4 + ["ok"] * 4)]
    dim = model.config.decoder.dim
    gen = torch.Generator().manual_seed(7)
    targets = 3.0 * torch.randn(3, dim, generator=gen)  # three targets, two categories
    group_of = torch.tensor([0, 0, 1])
    mine = torch.tensor([0, 1, 2, 2] * 3)  # the bottle's "open" shares the knife's category
    norm_w, norm_b = 1.0 + 0.1 * torch.randn(dim, generator=gen), 0.1 * torch.randn(dim)
    scene = model.encode_scene(pts).select(torch.zeros(len(texts), dtype=torch.long))
    suffix = model.language_model.suffix_batch(texts, truncate_after_aff=True)
    hidden, _ = model.affordance_tokens(scene, suffix)
    states = model.language_model.gather_aff(hidden, suffix.aff_positions).detach()
    model.token_projection.calibrate(states)  # as stage 2 does before its fits
    model.token_projection.requires_grad_(False)  # trained all the same, then left as it was
    flags = [p.requires_grad for p in model.token_projection.parameters()]
    losses = []
    result = fits.fit_token_projection(
        model,
        states,
        mine,
        targets,
        group_of,
        norm_w,
        norm_b,
        steps=200,
        lr=1e-2,
        aggregation_share=0.5,
        progress=lambda step, loss: losses.append(loss),
    )
    assert len(losses) == 200 and np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    assert result["accuracy"] == 1.0 and result["loss"] < losses[0]
    # The prompt is reset to LayerNorm(mean_j T_j): each query's prompt lands at its target.
    with torch.no_grad():
        out = model(pts, texts, labels_text=False, scene_index=torch.zeros(12, dtype=torch.long))
    expected = torch.nn.functional.layer_norm(targets, (dim,), norm_w, norm_b)
    prompt = out.aux["prompt"][:, 0]
    dist = torch.cdist(prompt, expected).masked_fill(group_of[None] != group_of[mine][:, None], 1e9)
    assert torch.equal(dist.argmin(dim=1), mine)  # nearest its own target of its category
    assert [p.requires_grad for p in model.token_projection.parameters()] == flags
    with pytest.raises(ValueError, match="target_index"):
        fits.fit_token_projection(
            model, states, mine[:3], targets, group_of, norm_w, norm_b, steps=1
        )
    with pytest.raises(ValueError, match="finite"):
        fits.fit_token_projection(
            model, states * float("nan"), mine, targets, group_of, norm_w, norm_b, steps=1
        )


def test_a_prompt_is_judged_against_its_own_category_targets_only():
    targets = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.9, 0.0]])  # category 0, 0, 1
    group_of = torch.tensor([0, 0, 1])
    prompts = torch.tensor([[0.95, 0.0], [0.95, 0.0], [0.1, 0.0]])
    # The first is nearest target 2 overall, but that is another category's: target 1 wins.
    got = fits.nearest_own_target(prompts, torch.tensor([1, 0, 2]), targets, group_of)
    assert got.tolist() == [True, False, True]


def test_fitted_fusion_carries_what_the_fitted_head_misses():
    # A heavy ridge leaves the head's prompts far from their targets; the fusion's W_j, fitted
    # to those residuals from the geometry each token retrieves, close the gap exactly (six
    # queries, 3 x D features), and only through the enhanced tokens: with W_j at zero the
    # prompts are the head's again.
    model = tiny(ablation={"llm_input": "none"}).eval()
    with torch.no_grad():
        for w in model.fusion.W:
            w.weight.zero_()
    pts = cloud(2)
    texts = ["grasp the mug", "pour", "cut it", "grasp the mug", "pour", "cut it"]
    index = torch.tensor([0, 0, 0, 1, 1, 1])  # the same texts over two scenes
    dim = model.config.decoder.dim
    gen = torch.Generator().manual_seed(7)
    targets = torch.randn(len(texts), dim, generator=gen)
    norm_w, norm_b = torch.ones(dim), torch.zeros(dim)
    per_token = fits.prompt_head_features(model, pts, texts, index, per_token=True)
    assert per_token.shape[:2] == (len(texts), model.config.num_aff_tokens)
    torch.testing.assert_close(
        per_token.mean(1), fits.prompt_head_features(model, pts, texts, index)
    )
    assert (
        fits.fit_prompt_head(
            model, per_token.mean(1), targets, norm_w, norm_b, ridge=1e3, aggregation_share=0.5
        )
        > 0.5
    )
    model.fusion.open_gates()
    with torch.no_grad():
        tokens = model.token_projection.mlp.layers[-1](per_token)
    features = fits.fusion_fit_features(model, pts, tokens, index)
    residuals = targets - tokens.mean(1)
    with torch.no_grad():
        before = model(pts, texts, labels_text=False, scene_index=index).aux
    torch.testing.assert_close(before["gate"], torch.full_like(before["gate"], 0.5))
    # Without scene input the tokens of a text are the same in both scenes: only the
    # retrieved geometry can tell the two targets of one text apart.
    torch.testing.assert_close(before["tokens"][:3], before["tokens"][3:])
    assert fits.fit_fusion(model, features, residuals, share=0.5, ridge=1e-9) < 0.02
    expected = torch.nn.functional.layer_norm(targets, (dim,), norm_w, norm_b)
    with torch.no_grad():
        out = model(pts, texts, labels_text=False, scene_index=index).aux
    assert not torch.allclose(before["prompt"][:, 0], expected, atol=0.1)
    assert float((out["prompt"][:, 0] - expected).abs().max()) < 0.05
    assert float((before["prompt"][:, 0] - expected).abs().max()) > 1.0
    with pytest.raises(ValueError, match="share"):
        fits.fit_fusion(model, features, residuals, share=0.0)
    with pytest.raises(ValueError, match="residuals"):
        fits.fit_fusion(model, features, residuals[:, :3], share=0.5)
    with pytest.raises(ValueError, match="fusion on"):
        fits.fit_fusion(tiny(ablation={"use_fusion": False}), features, residuals, share=0.5)


def test_without_scene_input_only_the_fusion_makes_tokens_depend_on_the_scene():
    # llm_input='none': the LLM reads the instruction alone, so T is the same for any cloud and
    # the enhanced tokens differ between clouds only through the fusion.
    torch.manual_seed(0)
    model = tiny(ablation={"llm_input": "none"}).eval()
    perturb_zero_inits(model)
    a, b = model(cloud(1, seed=1), ["grasp"]).aux, model(cloud(1, seed=2), ["grasp"]).aux
    torch.testing.assert_close(a["tokens"], b["tokens"])
    assert not torch.allclose(a["enhanced_tokens"], b["enhanced_tokens"])
    assert not torch.allclose(
        tiny().eval()(cloud(1, seed=1), ["grasp"]).aux["tokens"],
        tiny().eval()(cloud(1, seed=2), ["grasp"]).aux["tokens"],
    )
