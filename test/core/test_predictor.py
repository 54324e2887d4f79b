"""The stateful predictor: set the scene once, query many times."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from voxafford_core.checkpoint import save_checkpoint
from voxafford_core.predictor import AffordancePredictor


@pytest.fixture(scope="module")
def predictor():
    pred = AffordancePredictor.from_preset("tiny", seed=0, llm_precision="float32")
    gen = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for name, p in pred.model.named_parameters():
            if name.startswith(("fusion.W.", "injection.f_zero.")) or "lora_B" in name:
                p.copy_(0.3 * torch.randn(p.shape, generator=gen))
    return pred


def _cloud(n, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32) * 0.1 + 1.0


def test_query_scores_every_input_point(predictor):
    pts = _cloud(700)
    predictor.set_scene(pts)
    s = predictor.query("grasp the mug by its handle")
    assert s.shape == (700,) and s.dtype == np.float32
    assert (s >= 0).all() and (s <= 1).all() and s.std() > 0


def test_batched_queries_match_single_ones(predictor):
    predictor.set_scene(_cloud(300))
    texts = ["grasp", "pour the water out of it", "lift"]
    batch = predictor.query(texts)
    assert batch.shape == (3, 300)
    for i, t in enumerate(texts):
        np.testing.assert_allclose(batch[i], predictor.query(t), atol=1e-5)
    assert not np.allclose(batch[0], batch[1])


def test_queries_are_read_in_the_training_form(predictor):
    predictor.set_scene(_cloud(300))
    plain = predictor.query("grasp the mug  by its handle")
    np.testing.assert_array_equal(plain, predictor.query("Grasp the mug by its handle."))
    # ... and the form is the model's input: the raw text gives other scores.
    ((scene, back_index),) = predictor._scenes
    with torch.inference_mode():
        raw = predictor.model.decode(scene, ["grasp the mug  by its handle"]).logits
    assert not np.allclose(torch.sigmoid(raw)[0, back_index].numpy(), plain)


def test_a_query_naming_no_object_is_told_the_category(predictor):
    predictor.set_scene(_cloud(300))
    told = predictor.query("Grasp it by the handle (the object is a mug).")
    np.testing.assert_array_equal(predictor.query("grasp it by the handle", category="mug"), told)
    assert predictor.hint("grasp it by the handle", "mug") == "mug"
    # A query that names its object is asked as it is; this preset has no presence head, so
    # without a category given there is nothing to tell.
    assert predictor.hint("grasp the pan by its handle", "mug") is None
    assert predictor.hint("grasp it by the handle") is None
    # Another word for a known object tells its category (the word affordance_node chooses
    # the object by); a category given still comes first.
    assert predictor.hint("where do i hold this spoon") == "ladle"
    assert predictor.hint("drink from the glass") == "cup"
    assert predictor.hint("where do i hold this spoon", "knife") == "knife"
    assert predictor.hint("pick up the thing on the table") is None
    np.testing.assert_array_equal(
        predictor.query("hold the spoon"), predictor.query("hold the spoon", category="ladle")
    )
    plain = predictor.query("grasp it by the handle")
    assert not np.allclose(plain, told)
    predictor.category_hint = False
    try:
        assert predictor.hint("grasp it by the handle", "mug") is None
        np.testing.assert_array_equal(
            predictor.query("grasp it", category="mug"), predictor.query("grasp it")
        )
    finally:
        predictor.category_hint = True


@pytest.mark.parametrize("n", [1, 5, 256, 1000])
def test_any_number_of_points(predictor, n):
    predictor.set_scene(_cloud(n, seed=n))
    assert predictor.query("grasp").shape == (n,)


def test_scores_do_not_depend_on_frame_or_unit(predictor):
    pts = _cloud(256)
    predictor.set_scene(pts)
    a = predictor.query("grasp")
    predictor.set_scene(pts * 1000.0 - 3.0)  # millimetres, shifted
    np.testing.assert_allclose(predictor.query("grasp"), a, atol=1e-4)


def test_bad_inputs_are_explained():
    pred = AffordancePredictor.from_preset("tiny")
    with pytest.raises(ValueError, match="set_scene"):
        pred.query("grasp")
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        pred.set_scene(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="empty"):
        pred.set_scene(np.zeros((0, 3)))
    bad = _cloud(10)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pred.set_scene(bad)
    pred.set_scene(_cloud(10))
    with pytest.raises(ValueError, match="non-empty"):
        pred.query("  ")
    with pytest.raises(ValueError, match="at least one"):
        pred.query([])


def test_from_checkpoint(tmp_path, predictor):
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        AffordancePredictor.from_checkpoint(tmp_path / "none")
    save_checkpoint(predictor.model, tmp_path)
    loaded = AffordancePredictor.from_checkpoint(tmp_path, llm_precision=predictor.llm_precision)
    pts = _cloud(200)
    predictor.set_scene(pts)
    loaded.set_scene(pts)
    np.testing.assert_array_equal(loaded.query("grasp"), predictor.query("grasp"))


def test_dtype_is_selectable():
    pred = AffordancePredictor.from_preset("tiny", dtype=torch.bfloat16)
    assert pred.model.decoder.mask_token.weight.dtype == torch.bfloat16
    pred.set_scene(_cloud(100))
    s = pred.query("grasp")
    assert s.dtype == np.float32 and s.shape == (100,)


def test_dense_clouds_are_subsampled_and_mapped_back(predictor):
    pts = _cloud(5000, seed=4)
    predictor.set_scene(pts)
    s = predictor.query("grasp")
    assert s.shape == (5000,)
    # Every score is the score of some sampled point (nearest-neighbour copy).
    assert len(np.unique(s)) <= predictor.model.config.num_points


def test_samplings_average_the_score_maps_of_spread_fps_starts(predictor):
    n = 900
    assert n > predictor.model.config.num_points
    pts = _cloud(n, seed=6)
    ensemble = AffordancePredictor(predictor.model, samplings=3, llm_precision="float32")
    ensemble.set_scene(pts)
    assert len(ensemble._scenes) == 3
    texts = ["grasp", "lift"]
    got = ensemble.query(texts)
    # Sampling k starts FPS at point k*n/3: the same as a one-sampling predictor on the cloud
    # rolled to put that point first, with its scores rolled back.
    singles = []
    for k in range(3):
        shift = (k * n) // 3
        predictor.set_scene(np.roll(pts, -shift, axis=0))
        singles.append(np.roll(predictor.query(texts), shift, axis=-1))
    np.testing.assert_allclose(got, np.mean(singles, axis=0), atol=1e-5)
    assert not np.allclose(singles[0], singles[1], atol=1e-3)  # the starts do differ
    # A cloud no larger than the model's point count has one sampling only.
    ensemble.set_scene(_cloud(100))
    assert len(ensemble._scenes) == 1


@pytest.mark.parametrize("llm_input", ["point", "none"])
def test_samplings_run_the_llm_once_when_it_reads_no_scene(llm_input, monkeypatch):
    pred = AffordancePredictor.from_preset(
        "tiny", seed=0, ablation={"llm_input": llm_input}, llm_precision="float32"
    )
    pts = _cloud(900, seed=6)
    pred.set_scene(pts)
    single = pred.query(["grasp", "lift"])
    ensemble = AffordancePredictor(pred.model, samplings=3, llm_precision="float32")
    ensemble.set_scene(pts)
    calls = []
    real = ensemble._run_llm
    monkeypatch.setattr(ensemble, "_run_llm", lambda *a: calls.append(1) or real(*a))
    got = ensemble.query(["grasp", "lift"])
    assert len(calls) == (3 if llm_input == "point" else 1)
    assert got.shape == single.shape and np.isfinite(got).all()
    # The shared pass gives what three separate passes give.
    separate = []
    for scene, back in ensemble._scenes:
        with torch.inference_mode():
            logits = pred.model.decode(scene, ["Grasp.", "Lift."]).logits
        separate.append(torch.sigmoid(logits.float())[:, back].numpy())
    np.testing.assert_allclose(got, np.mean(separate, axis=0), atol=1e-5)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_samplings_must_be_a_positive_integer(predictor, bad):
    with pytest.raises(ValueError, match="samplings"):
        AffordancePredictor(predictor.model, samplings=bad)


# ------------------------------------------------------------------------ fast inference paths
def _perturbed(llm_input: str = "none", precision: str = "float32") -> AffordancePredictor:
    pred = AffordancePredictor.from_preset(
        "tiny", seed=0, ablation={"llm_input": llm_input}, llm_precision=precision
    )
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for name, p in pred.model.named_parameters():
            if name.startswith(("fusion.W.", "injection.f_zero.")) or "lora_B" in name:
                p.copy_(0.3 * torch.randn(p.shape, generator=gen))
    return pred


@pytest.mark.parametrize("llm_input", ["none", "point"])
def test_fused_llm_gives_the_plain_scores(llm_input):
    fast = _perturbed(llm_input)
    plain = AffordancePredictor(fast.model, llm_precision="plain", token_cache_size=0)
    assert fast.llm_precision == "float32" and plain.llm_precision == "plain"
    pts = _cloud(700, seed=8)
    texts = ["grasp", "pour the water out of it", "lift"]
    fast.set_scene(pts)
    plain.set_scene(pts)
    got, ref = fast.query(texts), plain.query(texts)
    assert fast._fused is not None and plain._fused is None
    np.testing.assert_allclose(got, ref, atol=2e-5)
    assert np.abs(got[0] - got[1]).max() > 1e-4  # the queries' masks differ beyond the tolerance


def test_bfloat16_llm_scores_stay_near_the_float32_ones():
    fast = _perturbed(precision="bfloat16")
    ref = AffordancePredictor(fast.model, llm_precision="float32")
    pts = _cloud(500, seed=9)
    fast.set_scene(pts)
    ref.set_scene(pts)
    got, want = fast.query(["grasp", "lift"]), ref.query(["grasp", "lift"])
    assert fast._fused.dtype == torch.bfloat16
    assert 0 < np.abs(got - want).max() < 0.05


def test_prefix_cache_is_computed_once_per_model_when_the_llm_reads_no_scene():
    for llm_input, shared in (("none", True), ("point", False)):
        pred = _perturbed(llm_input)
        pred.set_scene(_cloud(300, seed=1))
        first = pred._scenes[0][0].prefix_cache
        pred.set_scene(_cloud(300, seed=2))
        assert (pred._scenes[0][0].prefix_cache is first) == shared


def test_token_cache_serves_repeated_instructions_exactly(monkeypatch):
    pred = _perturbed()
    pred.set_scene(_cloud(400, seed=5))
    calls = []
    real = pred._run_llm
    monkeypatch.setattr(pred, "_run_llm", lambda s, t: calls.append(list(t)) or real(s, t))
    first = pred.query(["grasp", "lift"])
    again = pred.query(["lift", "grasp", "lift", "pour it"])
    assert calls == [["Grasp.", "Lift."], ["Pour it."]]  # only the new instruction ran
    # The cached tokens are the ones computed before (only the decoder's batch size differs).
    np.testing.assert_allclose(again[1], first[0], atol=1e-6)
    np.testing.assert_allclose(again[0], first[1], atol=1e-6)
    uncached = AffordancePredictor(pred.model, llm_precision="float32", token_cache_size=0)
    uncached.set_scene(_cloud(400, seed=5))
    np.testing.assert_allclose(again, uncached.query(["lift", "grasp", "lift", "pour it"]), 2e-5)


def test_caches_follow_a_change_of_the_llm_weights():
    pred = _perturbed()
    pts = _cloud(400, seed=5)
    pred.set_scene(pts)
    before = pred.query("grasp")
    with torch.no_grad():
        for name, p in pred.model.language_model.named_parameters():
            if "lora_B" in name:
                p.mul_(-1.0)
    after = pred.query("grasp")  # no new set_scene: the prefix is refreshed, the cache dropped
    fresh = AffordancePredictor(pred.model, llm_precision="plain", token_cache_size=0)
    fresh.set_scene(pts)
    assert not np.allclose(after, before, atol=1e-4)
    np.testing.assert_allclose(after, fresh.query("grasp"), atol=2e-5)
    # A parameter replaced (not changed in place) is noticed too.
    proj = next(m for m in pred.model.token_projection.modules() if hasattr(m, "weight"))
    proj.weight = torch.nn.Parameter(proj.weight.detach() * 0.5)
    replaced = pred.query("grasp")
    fresh = AffordancePredictor(pred.model, llm_precision="plain", token_cache_size=0)
    fresh.set_scene(pts)
    assert not np.allclose(replaced, after, atol=1e-4)
    np.testing.assert_allclose(replaced, fresh.query("grasp"), atol=2e-5)


def test_llm_precision_comes_from_the_argument_or_the_environment(monkeypatch):
    model = AffordancePredictor.from_preset("tiny", llm_precision="plain").model
    monkeypatch.setenv("VOXAFFORD_LLM_PRECISION", "plain")
    assert AffordancePredictor(model).llm_precision == "plain"
    assert AffordancePredictor(model, llm_precision="float32").llm_precision == "float32"
    monkeypatch.setenv("VOXAFFORD_LLM_PRECISION", "fp8")
    with pytest.raises(ValueError, match="VOXAFFORD_LLM_PRECISION"):
        AffordancePredictor(model)
    monkeypatch.delenv("VOXAFFORD_LLM_PRECISION")
    assert AffordancePredictor(model).llm_precision in ("float32", "bfloat16")
    with pytest.raises(ValueError, match="llm_precision"):
        AffordancePredictor(model, llm_precision="half")
    with pytest.raises(ValueError, match="token_cache_size"):
        AffordancePredictor(model, token_cache_size=-1)


def test_llm_compile_comes_from_the_argument_or_the_environment(monkeypatch):
    from voxafford_core import cpu

    monkeypatch.delenv("VOXAFFORD_LLM_COMPILE", raising=False)
    assert cpu.resolve_llm_compile() is False
    assert cpu.resolve_llm_compile(True) is True
    monkeypatch.setenv("VOXAFFORD_LLM_COMPILE", "1")
    assert cpu.resolve_llm_compile() is True
    assert cpu.resolve_llm_compile(False) is False
    monkeypatch.setenv("VOXAFFORD_LLM_COMPILE", "maybe")
    with pytest.raises(ValueError, match="VOXAFFORD_LLM_COMPILE must be 1 or 0"):
        cpu.resolve_llm_compile()
    # Without a C++ compiler the predictor says so and runs uncompiled.
    monkeypatch.setenv("VOXAFFORD_LLM_COMPILE", "0")
    model = AffordancePredictor.from_preset("tiny", llm_precision="float32").model
    monkeypatch.setenv("PATH", "")
    assert cpu.compiler_missing().startswith("no C++ compiler")
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
        pred = AffordancePredictor(model, llm_precision="float32", llm_compile=True)
    assert pred.llm_compile is False
    # The plain Hugging Face path has nothing to compile.
    assert AffordancePredictor(model, llm_precision="plain", llm_compile=True).llm_compile is False


CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: fpu sse2 avx2 fma avx512f avx512_bf16 amx_bf16 amx_tile amx_int8 avx512_vnni

processor\t: 1
model name\t: other
"""


def test_cpu_detection_picks_bf16_only_where_it_runs_in_hardware():
    from voxafford_core.cpu import CpuInfo, choose_llm_precision, cpu_info, parse_cpuinfo

    name, flags = parse_cpuinfo(CPUINFO)
    assert name == "Intel(R) Xeon(R) Platinum 8480+"
    assert {"amx_bf16", "avx512_bf16", "amx_int8", "avx2"} <= flags and "fpu" not in flags
    amx = CpuInfo(name, flags, "AVX512")
    assert amx.fast_bf16 and choose_llm_precision(amx) == "bfloat16"
    # The instructions without torch kernels that use them, or neither: float32.
    assert choose_llm_precision(CpuInfo(name, flags, "AVX2")) == "float32"
    assert choose_llm_precision(CpuInfo("AMD EPYC", frozenset({"avx2"}), "AVX512")) == "float32"
    here = cpu_info()
    assert here.torch_capability and set(here.as_dict()) >= {"cpu", "amx_bf16", "avx512_bf16"}
