"""The training entry point on the tiny preset: all stages, exact resume, two-process DDP."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from voxafford_core.checkpoint import load_checkpoint
from voxafford_core.data.affordances import CATEGORY_AFFORDANCES
from voxafford_core.data.grammar import contains_open_name, normalize
from voxafford_core.data.instructions import (
    as_instruction,
    names_an_object,
    object_phrase,
    unname_object,
    with_category,
)
from voxafford_core.predictor import AffordancePredictor
from voxafford_core.training import train as train_module
from voxafford_core.training.config import StageConfig, load_config
from voxafford_core.training.data import stage2_hold_out
from voxafford_core.training.train import (
    PART_PROMPTS_FILE,
    PartPrompts,
    load_part_prompts,
    prompt_targets,
    run,
    save_part_prompts,
    text_fit_targets,
)

REPO = Path(__file__).resolve().parents[3]
HELDOUT = REPO / "voxafford_core" / "data" / "heldout"


def _variant(cfg, out, stage: int, **changes):
    """``cfg`` writing to ``out``, with ``changes`` to stage ``stage``'s options."""
    name = f"stage{stage}"
    stage_cfg = dataclasses.replace(getattr(cfg, name), **changes)
    return dataclasses.replace(cfg, output_dir=str(out), **{name: stage_cfg})


def _cfg(data, out, *extra):
    return load_config(
        None,
        [
            "preset=tiny",
            f"data_dir={data}",
            f"output_dir={out}",
            "log_every=1",
            "save_every=2",
            "stage0.vqvae_steps=2",
            "stage0.vqvae_batch_size=1",
            "stage0.pointbert_steps=2",
            "stage0.pointbert_batch_size=4",
            "stage1.steps=2",
            "stage1.batch_size=2",
            "stage2.steps=4",
            "stage2.batch_size=2",
            "stage2.warmup_steps=1",
            "stage2.query_lr_scale=0.25",
            *extra,
        ],
    )


def _with_stage0_of(run: Path, run_dir: Path) -> Path:
    """``run_dir`` holding a copy of ``run``'s finished stage 0, so a run there starts at 1."""
    (run_dir / "stage0").mkdir(parents=True)
    shutil.copytree(run / "stage0" / "model", run_dir / "stage0" / "model")
    return run_dir


def _weights(directory: Path) -> dict[str, torch.Tensor]:
    return load_file(str(directory / "model.safetensors"))


@pytest.fixture(scope="module")
def full_run(mini_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    final = run(_cfg(mini_data, out), progress=False)
    return out, final


def test_all_stages_write_checkpoints_and_logs(full_run):
    out, final = full_run
    assert final == out / "model"
    for k in (0, 1, 2):
        assert (out / f"stage{k}" / "model" / "model.safetensors").is_file()
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    stages = {r["stage"] for r in records}
    assert stages == {"stage0_vqvae", "stage0_pointbert", "stage1", "stage2"}
    stage2 = [r for r in records if r["stage"] == "stage2"]
    assert [r["step"] for r in stage2] == [1, 2, 3, 4]
    assert all(np.isfinite(r["loss"]) and {"bce", "dice", "ce", "iou"} <= set(r) for r in stage2)


def test_stages_change_what_they_train(full_run):
    out, _ = full_run
    s0, s1, s2 = (_weights(out / f"stage{k}" / "model") for k in (0, 1, 2))
    changed = lambda a, b, prefix: any(  # noqa: E731
        not torch.equal(a[k], b[k]) for k in a if k.startswith(prefix)
    )
    # Stage 1 trains f_PB, f_AFD and the query adapters (LoRA, projections, prompt); the
    # encoders and the voxel-token fusion stay as stage 0 left them.
    assert changed(s0, s1, "point_backbone.") and changed(s0, s1, "decoder.")
    assert changed(s0, s1, "token_projection.") and changed(s0, s1, "prompt.")
    assert any(not torch.equal(s0[k], s1[k]) for k in s0 if "lora_B" in k)
    assert not changed(s0, s1, "voxel_encoder.") and not changed(s0, s1, "point_encoder.")
    assert not changed(s0, s1, "fusion.")
    # Stage 2 adds the fusion; the frozen encoders do not move.
    assert changed(s1, s2, "fusion.") and any(
        not torch.equal(s1[k], s2[k]) for k in s1 if "lora_B" in k
    )
    assert not changed(s1, s2, "voxel_encoder.") and not changed(s1, s2, "point_encoder.")


def test_query_path_groups_get_their_learning_rate_factor(full_run):
    out, _ = full_run
    optim = torch.load(out / "stage2" / "state" / "optimizer.pt", weights_only=True)
    groups = {g["lr_scale"]: g for g in optim["param_groups"]}
    assert set(groups) == {0.25, 1.0}
    assert groups[0.25]["lr"] == pytest.approx(0.25 * groups[1.0]["lr"])
    assert groups[1.0]["lr"] > 0
    # One stage-1 group only: its factor defaults to 1.
    optim1 = torch.load(out / "stage1" / "state" / "optimizer.pt", weights_only=True)
    assert [g["lr_scale"] for g in optim1["param_groups"]] == [1.0]


def test_stage0_pretrains_the_encoders(full_run, mini_data):
    out, _ = full_run
    from voxafford_core.build import build_voxafford

    fresh = build_voxafford("tiny").trainable_state_dict()
    s0 = _weights(out / "stage0" / "model")
    for prefix in ("voxel_encoder.", "point_encoder."):
        assert any(not torch.equal(fresh[k], s0[k]) for k in fresh if k.startswith(prefix))


def test_final_checkpoint_loads_in_the_predictor(full_run):
    _, final = full_run
    model = load_checkpoint(final)
    assert model.config.ablation.use_fusion
    pred = AffordancePredictor.from_checkpoint(final)
    pred.set_scene(np.random.default_rng(0).normal(size=(300, 3)).astype(np.float32))
    scores = pred.query(["grasp the mug", "pour from the bottle"])
    assert scores.shape == (2, 300) and np.isfinite(scores).all()


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(full_run, mini_data, tmp_path):
    out, _ = full_run
    # Both runs start stage 2 from the same stage-1 checkpoint; one stops after 2 of 4 steps.
    resumed = tmp_path / "resumed"
    (resumed / "stage1").mkdir(parents=True)
    for k in (0, 1):
        shutil.copytree(out / f"stage{k}" / "model", resumed / f"stage{k}" / "model")
    partial = run(_cfg(mini_data, resumed, "max_steps_per_run=2"), stages=[2], progress=False)
    assert partial == resumed / "stage2" / "state"
    assert json.loads((partial / "state.json").read_text()) == {"step": 2}
    assert not (resumed / "model").exists()
    final = run(_cfg(mini_data, resumed), stages=[2], progress=False)
    a, b = _weights(out / "model"), _weights(final)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_stage1_with_part_prompts_pretrains_backbone_and_decoder_only(
    full_run, mini_data, tmp_path
):
    out, _ = full_run
    run_dir = _with_stage0_of(out, tmp_path / "parts")
    cfg = _cfg(
        mini_data,
        run_dir,
        "stage1.prompt=part_embedding",
        "stage1.steps=3",
        "stage1.queries_per_shape=3",
    )
    run(cfg, stages=[1], progress=False)
    s0, s1 = _weights(out / "stage0" / "model"), _weights(run_dir / "stage1" / "model")
    moved = {k.split(".", 1)[0] for k in s0 if not torch.equal(s0[k], s1[k])}
    assert moved == {"point_backbone", "decoder"}
    records = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [1, 2, 3]
    assert all(np.isfinite(r["loss"]) and 0.0 <= r["iou"] <= 1.0 for r in records)
    state = load_file(str(run_dir / "stage1" / "state" / "weights.safetensors"))
    assert "part_prompt.weight" in state and "point_backbone.head.weight" in state
    # The finished stage leaves its part prompts by name, with the LayerNorm they pass.
    saved = load_part_prompts(run_dir / "stage1" / PART_PROMPTS_FILE)
    assert "mug/handle" in saved.parts and "knife/edge" in saved.parts
    assert torch.equal(saved.raw, state["part_prompt.weight"])
    assert torch.equal(saved.norm_weight, state["norm.weight"])
    normed = torch.nn.functional.layer_norm(
        saved.raw, saved.norm_weight.shape, saved.norm_weight, saved.norm_bias
    )
    assert torch.allclose(saved.normalise(saved.raw), normed)
    # Stage 2 can keep the pretrained f_PB / f_AFD and fit only the query path to them.
    keep = dataclasses.replace(
        cfg,
        stage2=dataclasses.replace(
            cfg.stage2, steps=2, frozen_groups=("point_backbone", "decoder")
        ),
    )
    run(keep, stages=[2], progress=False)
    s2 = _weights(run_dir / "stage2" / "model")
    moved2 = {k.split(".", 1)[0] for k in s1 if not torch.equal(s1[k], s2[k])}
    assert "point_backbone" not in moved2 and "decoder" not in moved2
    assert {"token_projection", "prompt", "fusion"} <= moved2
    bad = dataclasses.replace(
        cfg, stage2=dataclasses.replace(cfg.stage2, frozen_groups=("backbone",))
    )
    with pytest.raises(ValueError, match="unknown groups"):
        run(dataclasses.replace(bad, output_dir=str(tmp_path / "bad")), stages=[2], progress=False)
    with pytest.raises(ValueError, match="only stage 1"):
        run(
            dataclasses.replace(
                cfg,
                output_dir=str(tmp_path / "bad2"),
                stage2=dataclasses.replace(cfg.stage2, prompt="part_embedding"),
            ),
            stages=[2],
            progress=False,
        )
    with pytest.raises(ValueError, match="prompt"):
        load_config(None, ["stage1.prompt=words"])


def test_stage1_continues_from_an_earlier_stage1(full_run, mini_data, tmp_path):
    out, _ = full_run
    parts = ("stage1.prompt=part_embedding", "stage1.queries_per_shape=3")
    first = _with_stage0_of(out, tmp_path / "first")
    # A large rate, so the earlier run's prompts are far from where a fresh table starts.
    run(
        _cfg(mini_data, first, *parts, "stage1.steps=3", "stage1.lr=0.05", "stage1.warmup_steps=0"),
        stages=[1],
        progress=False,
    )
    earlier = load_part_prompts(first / "stage1" / PART_PROMPTS_FILE)
    # One step at a learning rate of ~0 from the earlier checkpoint and prompts: the same prompts.
    more = [
        f"init_from={first / 'stage1' / 'model'}",
        f"stage1.prompt_teacher={first / 'stage1' / PART_PROMPTS_FILE}",
        "stage1.steps=1",
        "stage1.lr=1e-12",
        "stage1.warmup_steps=0",
    ]
    run(_cfg(mini_data, tmp_path / "again", *parts, *more), stages=[1], progress=False)
    again = load_part_prompts(tmp_path / "again" / "stage1" / PART_PROMPTS_FILE)
    assert again.parts == earlier.parts
    assert torch.allclose(again.raw, earlier.raw, atol=1e-6)
    assert torch.allclose(again.norm_weight, earlier.norm_weight, atol=1e-6)
    w1, w2 = _weights(first / "stage1" / "model"), _weights(tmp_path / "again" / "stage1" / "model")
    assert all(torch.allclose(w1[k], w2[k], atol=1e-6) for k in w1 if k.startswith("decoder."))
    # Without the prompts file the table starts afresh.
    fresh = [m for m in more if not m.startswith("stage1.prompt_teacher")]
    run(_cfg(mini_data, tmp_path / "fresh", *parts, *fresh), stages=[1], progress=False)
    new = load_part_prompts(tmp_path / "fresh" / "stage1" / PART_PROMPTS_FILE)
    assert (new.raw - earlier.raw).abs().max() > 0.05
    # Prompts of another width are refused with the reason.
    narrow = PartPrompts(
        earlier.parts, earlier.raw[:, :4], earlier.norm_weight[:4], earlier.norm_bias[:4]
    )
    save_part_prompts(tmp_path / "narrow.safetensors", narrow)
    bad = [
        m
        if not m.startswith("stage1.prompt_teacher")
        else f"stage1.prompt_teacher={tmp_path / 'narrow.safetensors'}"
        for m in more
    ]
    with pytest.raises(ValueError, match="width 4"):
        run(_cfg(mini_data, tmp_path / "bad", *parts, *bad), stages=[1], progress=False)


def test_prompt_targets_average_the_parts_that_carry_an_affordance(tmp_path):
    handle, body, edge = torch.ones(4), torch.full((4,), 3.0), torch.full((4,), -1.0)
    path = tmp_path / "parts.safetensors"
    prompts = PartPrompts(
        ["mug/handle", "mug/body", "knife/edge"],
        torch.stack([handle, body, edge]),
        torch.ones(4),
        torch.zeros(4),
    )
    save_part_prompts(path, prompts)
    table = load_part_prompts(path).raw_table()
    keys = [("mug", "grasp"), ("mug", "move"), ("knife", "cut"), ("knife", "stab"), ("robot", "x")]
    targets, valid = prompt_targets(table, keys)
    assert valid.tolist() == [True, True, True, False, False]  # knife/tip has no prompt here
    assert torch.equal(targets[0], handle)
    assert torch.equal(targets[1], torch.full((4,), 2.0))  # move: body and handle
    assert torch.equal(targets[2], edge) and torch.equal(targets[3], torch.zeros(4))
    with pytest.raises(ValueError, match="no training item"):
        prompt_targets(table, [("robot", "grasp")])
    with pytest.raises(FileNotFoundError, match="part_embedding"):
        load_part_prompts(tmp_path / "missing.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="not a part-prompt file"):
        load_part_prompts(tmp_path / "bad.safetensors")


def test_prompt_alignment_pulls_the_prompts_to_their_parts(
    full_run, mini_data, tmp_path, monkeypatch, capsys
):
    out, _ = full_run
    run_dir = _with_stage0_of(out, tmp_path / "align")
    cfg = _cfg(mini_data, run_dir, "stage1.prompt=part_embedding", "stage1.steps=2")
    run(cfg, stages=[1], progress=False)
    with pytest.raises(ValueError, match="stage-2 loss"):
        run(_variant(cfg, tmp_path / "bad", 1, lambda_align=1.0), stages=[1], progress=False)
    # Only the alignment loss, on the same few items every step, so it must fall as the query
    # path learns their targets.
    align = load_config(
        None,
        [
            "preset=tiny",
            f"data_dir={mini_data}",
            f"output_dir={run_dir}",
            "log_every=1",
            "max_samples=4",
            "stage2.steps=12",
            "stage2.batch_size=2",
            "stage2.lr=0.01",
            "stage2.warmup_steps=0",
            "stage2.lambda_ce=0",
            "stage2.lambda_bce=0",
            "stage2.lambda_dice=0",
            "stage2.lambda_align=1",
        ],
    )
    run(align, stages=[2], progress=False)
    records = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    values = [r["align"] for r in records if r["stage"] == "stage2"]
    assert len(values) == 12 and all(np.isfinite(values))
    assert np.mean(values[-3:]) < 0.75 * np.mean(values[:3])
    # Fitting the prompt head first starts the fitted queries at their targets (a handful of
    # queries, more features than queries: close to exact), and the first step's queries
    # (the same items, phrased anew) well below where they start without the fit.
    fitted_dir = tmp_path / "fitted"
    shutil.copytree(run_dir / "stage1", fitted_dir / "stage1")
    fitted = _variant(align, fitted_dir, 2, steps=1, lr=1e-12, fit_prompt_head=True)
    capsys.readouterr()
    run(fitted, stages=[2], progress=False)
    residual = re.search(r"relative residual ([0-9.]+)", capsys.readouterr().out)
    assert residual is not None and float(residual.group(1)) < 0.1
    first = json.loads((fitted_dir / "log.jsonl").read_text().splitlines()[0])
    assert first["align"] < 0.6 * values[0]
    # With the fusion fitted after the head (its path open through half the aggregation), the
    # W_j leave zero and the gates open; the prompts still start near their targets.
    fused_dir = tmp_path / "fused"
    shutil.copytree(run_dir / "stage1", fused_dir / "stage1")
    fused = _variant(
        fitted,
        fused_dir,
        2,
        prompt_mean_share=0.5,
        fit_fusion=True,
        unnamed_fraction=1.0,
        told_fraction=1.0,
    )
    # Every instruction of this run (the fits' and the step's) asks about "the object", and
    # is then told its category, as the predictor tells such a request.
    asked, told = [], []

    def unname(text, category):
        asked.append((unname_object(text, category), category))
        return asked[-1][0]

    def tell(text, category):
        told.append((text, category))
        return train_module.as_instruction(with_category(text, category))

    monkeypatch.setattr(train_module, "unname_object", unname)
    monkeypatch.setattr(train_module, "told", tell)
    final = run(fused, stages=[2], progress=False)
    assert len(asked) >= 4
    assert all(
        "object" in t and not re.search(rf"\b{object_phrase(c)}\b", t.lower()) for t, c in asked
    )
    assert told == asked
    weights = _weights(final)
    assert all(float(weights[f"fusion.W.{j}.weight"].norm()) > 0 for j in range(3))
    assert all(
        float(weights[f"fusion.gates.{j}.w.bias"]) == pytest.approx(0, abs=1e-6) for j in range(3)
    )
    fused_first = json.loads((fused_dir / "log.jsonl").read_text().splitlines()[0])
    assert fused_first["align"] < 0.5 * values[0], (fused_first["align"], values[0])
    with pytest.raises(ValueError, match="fit_fusion needs"):
        run(
            _variant(fused, tmp_path / "unfused", 2, prompt_mean_share=0.0),
            stages=[2],
            progress=False,
        )


def test_text_fit_trains_the_token_projection_on_instructions_alone(
    full_run, mini_data, tmp_path, capsys, monkeypatch
):
    monkeypatch.setenv("VOXAFFORD_CACHE", str(tmp_path / "cache"))
    out, _ = full_run
    run_dir = _with_stage0_of(out, tmp_path / "text")
    base = _cfg(mini_data, run_dir, "stage1.prompt=part_embedding", "llm_input=none")
    run(base, stages=[1], progress=False)
    s2 = dict(steps=1, lr=1e-12, lambda_align=1.0, fit_prompt_head=True)
    text = _variant(
        base,
        run_dir,
        2,
        **s2,
        text_fit_instructions=96,
        text_fit_steps=400,
        prompt_mean_share=0.5,
        fit_fusion=True,
    )
    capsys.readouterr()
    final = run(text, stages=[2], progress=False)
    printed = capsys.readouterr().out
    fitted = re.search(r"fitted to 96 instructions \((\d+) targets\): loss ([0-9.]+)", printed)
    # Each instruction's prompt ends nearer its own target than the best constant prompt
    # (the targets' mean: relative squared error 1); an untrained projection is far above.
    assert fitted is not None and int(fitted.group(1)) >= 8, printed
    assert float(fitted.group(2)) < 0.9
    assert "text-fitted prompt head" in printed and "fusion fitted" in printed
    # The instructions' token states were kept, keyed on the LLM and the instructions; a
    # second run reads them (a corrupt file is computed again) and fits the same projection.
    kept = list((tmp_path / "cache" / "token_states").glob("*.pt"))
    assert len(kept) == 1
    again_dir = tmp_path / "again"
    shutil.copytree(run_dir / "stage1", again_dir / "stage1")
    calls = []
    monkeypatch.setattr(
        train_module,
        "affordance_token_states",
        lambda *a, **k: calls.append(1) or torch.zeros(96, 3, 8),
    )
    again = run(dataclasses.replace(text, output_dir=str(again_dir)), stages=[2], progress=False)
    assert not calls
    assert torch.equal(
        _weights(again)["token_projection.mlp.layers.0.weight"],
        _weights(final)["token_projection.mlp.layers.0.weight"],
    )
    monkeypatch.undo()
    kept[0].write_bytes(b"truncated")
    monkeypatch.setenv("VOXAFFORD_CACHE", str(tmp_path / "cache"))
    shutil.rmtree(again_dir / "stage2")
    (again_dir / "model").exists() and shutil.rmtree(again_dir / "model")
    again = run(dataclasses.replace(text, output_dir=str(again_dir)), stages=[2], progress=False)
    assert torch.equal(
        _weights(again)["token_projection.mlp.layers.0.weight"],
        _weights(final)["token_projection.mlp.layers.0.weight"],
    )
    weights, start = _weights(final), _weights(run_dir / "stage1" / "model")
    assert not torch.equal(
        weights["token_projection.mlp.layers.0.weight"],
        start["token_projection.mlp.layers.0.weight"],
    )
    with pytest.raises(ValueError, match="needs llm_input: none"):
        run(
            dataclasses.replace(text, llm_input="point", output_dir=str(tmp_path / "p")),
            stages=[2],
            progress=False,
        )
    with pytest.raises(ValueError, match="needs fit_prompt_head"):
        run(
            _variant(text, tmp_path / "nohead", 2, fit_prompt_head=False, fit_fusion=False),
            stages=[2],
            progress=False,
        )


def test_text_fit_instructions_ask_only_for_the_items_pairs():
    samples = [
        SimpleNamespace(category="mug", affordance="grasp"),
        SimpleNamespace(category="knife", affordance="cut"),
    ]
    items = train_module.text_fit_instructions(samples, 200, seed=0, style="mixed")
    assert len(items) == 200
    assert {(c, a) for _, c, a in items} == {("mug", "grasp"), ("knife", "cut")}
    assert len({t for t, _, _ in items}) > 100  # drawn afresh, not a few repeated phrasings
    assert all(t[0].isupper() and t[-1] in ".?!" for t, _, _ in items)
    again = train_module.text_fit_instructions(samples, 200, seed=0, style="mixed")
    assert again == items


def test_told_text_fit_instructions_state_the_category_as_the_predictor_does():
    samples = [SimpleNamespace(category="mug", affordance="grasp")]
    plain = train_module.text_fit_instructions(samples, 400, seed=0, style="natural")
    items = train_module.text_fit_instructions(
        samples, 400, seed=0, style="natural", told_fraction=0.5
    )
    unnamed = [t for t, _, _ in plain if not names_an_object(t)]
    told = [t for t, _, _ in items if t.endswith("(the object is a mug).")]
    assert len(unnamed) > 40  # the everyday grammar leaves the object unnamed itself
    assert 0.3 < len(told) / len(unnamed) < 0.7
    # Told exactly as AffordancePredictor.query tells such a request.
    assert all(t == as_instruction(with_category(t.split(" (the object")[0], "mug")) for t in told)
    assert not any(names_an_object(t.split(" (the object")[0]) for t in told)
    # Without told_fraction the draw is the one it always was.
    assert (
        train_module.text_fit_instructions(samples, 400, seed=0, style="natural", told_fraction=0.0)
        == plain
    )


def test_text_fit_instructions_never_use_an_open_name_nor_a_held_out_phrasing():
    # The text fit is a training path: over every training pair of the shipped recipe, none
    # of its instructions may hold an OpenAD open-set name or a held-out phrasing.
    pairs = [
        (c, a)
        for c, parts in CATEGORY_AFFORDANCES.items()
        for a in parts
        if (c, a) not in set(stage2_hold_out(True))
    ]
    samples = [SimpleNamespace(category=c, affordance=a) for c, a in pairs]
    items = train_module.text_fit_instructions(samples, 4000, seed=0, style="mixed")
    assert {(c, a) for _, c, a in items} == set(pairs)
    queries = json.loads((HELDOUT / "natural_queries.json").read_text())["queries"]
    held = [f" {normalize(q['text'])} " for q in queries]
    assert [t for t, _, _ in items if contains_open_name(t)] == []
    assert [t for t, _, _ in items if any(h in f" {normalize(t)} " for h in held)] == []


def test_negative_requests_ask_what_the_category_never_carries():
    samples = [
        SimpleNamespace(category="mug", affordance="grasp"),
        SimpleNamespace(category="knife", affordance="cut"),
    ]
    absent = train_module.absent_affordances(samples, [("mug", "pourable")])
    assert set(absent) == {"mug", "knife"}
    for category, asked in absent.items():
        own = {s.affordance for s in samples if s.category == category}
        carried = set(CATEGORY_AFFORDANCES[category]) | own
        assert asked and not set(asked) & carried
        assert asked == [a for a in train_module.AFFORDANCES if a in asked]  # a fixed order
    assert "pourable" not in absent["mug"]  # held out: asked in evaluation, never a negative
    assert "stab" in absent["mug"] and "stab" not in absent["knife"]


def test_negative_requests_never_use_an_open_name_nor_a_held_out_phrasing():
    # A negative request is a training path too: over every (category, absent affordance)
    # pair of the shipped recipe, in its style, no instruction may hold an OpenAD open-set
    # name or a held-out phrasing.
    held_out = stage2_hold_out(True)
    samples = [
        SimpleNamespace(category=c, affordance=a)
        for c, parts in CATEGORY_AFFORDANCES.items()
        for a in parts
        if (c, a) not in set(held_out)
    ]
    absent = train_module.absent_affordances(samples, held_out)
    assert not {(c, a) for c, asked in absent.items() for a in asked} & set(held_out)
    rng = np.random.default_rng(0)
    texts = [
        train_module.training_instruction(c, a, rng, "mixed")
        for c, asked in absent.items()
        for a in asked
        for _ in range(6)
    ]
    queries = json.loads((HELDOUT / "natural_queries.json").read_text())["queries"]
    held = [f" {normalize(q['text'])} " for q in queries]
    assert len(texts) > 1000
    assert [t for t in texts if contains_open_name(t)] == []
    assert [t for t in texts if any(h in f" {normalize(t)} " for h in held)] == []


def test_stage2_with_negative_requests_trains_on_all_zero_targets(
    full_run, mini_data, tmp_path, monkeypatch
):
    out, _ = full_run
    run_dir = _with_stage0_of(out, tmp_path / "neg")
    base = _cfg(mini_data, run_dir, "stage1.prompt=part_embedding")
    run(base, stages=[1], progress=False)
    cfg = _variant(base, run_dir, 2, steps=3, lambda_align=1.0, negative_fraction=1.0)
    data = train_module._StageData(cfg, 2, 64)
    gen = torch.Generator().manual_seed(0)
    picked = [0, 1]
    _, plain, plain_target, _, plain_items = data.draw(picked, torch.Generator().manual_seed(0))
    _, texts, target, scene, items = data.draw(picked, gen, negatives=True)
    # Every shape is asked once more (negative_fraction 1), for nothing: target all zero.
    assert -1 not in plain_items and items.count(-1) == len(picked)
    assert len(texts) == len(plain) + len(picked)
    negative = torch.tensor([i == -1 for i in items])
    assert float(target[negative].abs().sum()) == 0 and float(plain_target.sum()) > 0
    assert sorted(scene[negative].tolist()) == list(range(len(picked)))
    # Stage 2 runs with them, the prompt alignment skipping their rows.
    asked = []
    original = train_module.training_instruction

    def record(category, affordance, rng, style):
        asked.append((category, affordance))
        return original(category, affordance, rng, style)

    monkeypatch.setattr(train_module, "training_instruction", record)
    run(cfg, stages=[2], progress=False)
    assert len(asked) == 3 * cfg.stage2.batch_size
    assert all(a in data.absent[c] for c, a in asked)
    # In the templates' words only, whatever the instructions' style.
    styles = []
    monkeypatch.setattr(
        train_module,
        "training_instruction",
        lambda c, a, rng, style: styles.append(style) or original(c, a, rng, style),
    )
    templated = _variant(cfg, run_dir, 2, negative_style="templates")
    train_module._StageData(dataclasses.replace(templated, instructions="mixed"), 2, 64).draw(
        picked, torch.Generator().manual_seed(0), negatives=True
    )
    assert styles == ["templates"] * len(picked)
    records = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    logged = [r for r in records if r["stage"] == "stage2"]
    assert len(logged) == 3
    assert all(np.isfinite(r["loss"]) and np.isfinite(r["align"]) for r in logged)


def test_ablation_run_starts_from_another_runs_checkpoint(full_run, mini_data, tmp_path):
    out, _ = full_run
    final = run(
        _cfg(
            mini_data,
            tmp_path / "abl",
            "use_fusion=false",
            f"init_from={out}/stage1/model",
            "stage2.steps=1",
        ),
        stages=[2],
        progress=False,
    )
    model = load_checkpoint(final)
    assert not model.config.ablation.use_fusion
    s1, s2 = _weights(out / "stage1" / "model"), _weights(final)
    # Fusion is unused without it, so it keeps its stage-1 values; the decoder trains.
    assert all(torch.equal(s1[k], s2[k]) for k in s1 if k.startswith("fusion."))
    assert any(not torch.equal(s1[k], s2[k]) for k in s1 if k.startswith("decoder."))


def test_a_run_without_scene_input_trains_and_loads(full_run, mini_data, tmp_path):
    out, _ = full_run
    run_dir = _with_stage0_of(out, tmp_path / "blind")
    # It starts from a run with scene input (its scene projector is left out), and its
    # frozen_groups may name the scene projector, which this model has no parameters in.
    cfg = _cfg(
        mini_data,
        run_dir,
        "llm_input=none",
        "stage1.steps=1",
        "stage2.steps=1",
        "stage2.frozen_groups=[scene_projector,lora]",
    )
    model = load_checkpoint(run(cfg, stages=[1, 2], progress=False))
    assert model.config.ablation.llm_input == "none"
    assert not any(k.startswith("scene_projector.") for k in _weights(run_dir / "model"))
    pred = AffordancePredictor(model)
    pred.set_scene(np.random.default_rng(0).normal(size=(300, 3)))
    scores = pred.query("grasp the mug by its handle")
    assert scores.shape == (300,) and np.isfinite(scores).all()


def test_cli_two_process_ddp(mini_data, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "voxafford_core.training.train",
        "--stage",
        "2",
        "--output",
        str(out),
        "preset=tiny",
        f"data_dir={mini_data}",
        "stage2.steps=2",
        "stage2.batch_size=1",
        "log_every=1",
    ]
    # A new session, so a hung run can be stopped with all its worker processes.
    proc = subprocess.Popen(
        cmd,
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    assert proc.returncode == 0, stderr[-3000:]
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [1, 2]
    assert (out / "model" / "model.safetensors").is_file()
    assert '"checkpoint"' in stdout


def test_stretch_changes_proportions_within_its_range_and_keeps_the_unit_sphere():
    rng = np.random.default_rng(0)
    cube = rng.uniform(-1, 1, size=(4000, 3)).astype(np.float32)
    cube /= np.linalg.norm(cube, axis=1).max()
    assert train_module.stretch_cloud(cube, 0.0, torch.Generator()) is cube  # off: untouched
    gen = torch.Generator().manual_seed(3)
    ratios = []
    for _ in range(200):
        out = train_module.stretch_cloud(cube, 0.25, gen)
        assert out.shape == cube.shape and out.dtype == np.float32
        assert np.allclose(out.mean(axis=0), 0.0, atol=1e-5)
        assert np.isclose(np.linalg.norm(out, axis=1).max(), 1.0, atol=1e-5)
        extent = out.max(axis=0) - out.min(axis=0)
        ratios.append(extent[2] / extent[0])  # the cube's z/x proportion, 1 before
    ratios = np.array(ratios)
    # Each axis by [1/1.25, 1.25]: z/x within [0.64, 1.5625], spread over most of it.
    assert ratios.min() >= 0.63 and ratios.max() <= 1.58, (ratios.min(), ratios.max())
    assert ratios.min() < 0.75 and ratios.max() > 1.35
    again = train_module.stretch_cloud(cube, 0.25, torch.Generator().manual_seed(3))
    first = train_module.stretch_cloud(cube, 0.25, torch.Generator().manual_seed(3))
    assert np.array_equal(again, first)  # the training run's generator decides: resumable
    with pytest.raises(ValueError, match="stretch"):
        StageConfig(stretch=-0.1)


def test_the_text_fit_has_one_target_per_category_and_part_set() -> None:
    raw = torch.arange(12, dtype=torch.float32).reshape(3, 4)
    prompts = PartPrompts(
        ["mug/handle", "mug/body", "knife/handle"], raw, torch.ones(4), torch.zeros(4)
    )
    items = [
        ("grab the mug", "mug", "grasp"),  # mug/handle
        ("lift the mug", "mug", "lift"),  # mug/handle too: the same target
        ("hold the mug", "mug", "wrap_grasp"),  # mug/body
        ("move the mug", "mug", "move"),  # body and handle: their mean
        ("fill the mug", "mug", "contain"),  # mug/inner has no prompt: left out
        ("grab the knife", "knife", "grasp"),
    ]
    kept, index, targets, group_of = text_fit_targets(items, prompts)
    assert [t for t, _, _ in kept] == [t for t, _, a in items if a != "contain"]
    assert index[0] == index[1] and len(set(index.tolist())) == 4 and targets.shape == (4, 4)
    assert torch.equal(targets[index[0]], raw[0]) and torch.equal(targets[index[2]], raw[1])
    assert torch.equal(targets[index[3]], raw[:2].mean(0)) and torch.equal(
        targets[index[4]], raw[2]
    )
    assert group_of[index[0]] == group_of[index[2]] != group_of[index[4]]  # mug, mug, knife
