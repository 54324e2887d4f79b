"""The one-command recipe (`make train`): its steps, skipping and resuming, and its tables."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from voxafford_core.cpu import PRECISION_ENV, resolve_llm_precision
from voxafford_core.training import reproduce
from voxafford_core.training.config import load_config


def _arg(step: reproduce.Step, flag: str) -> str:
    return step.argv[step.argv.index(flag) + 1]


def test_recipe_trains_on_seed_1_and_evaluates_on_seed_1000_only(tmp_path):
    steps = reproduce.training_steps(tmp_path, reproduce.CONFIG, ablations=["no_fusion", "lora"])
    train, held_out = steps[0], steps[1]
    assert _arg(train, "--seed") == "1" and _arg(held_out, "--seed") == "1000"
    train_dir = Path(_arg(train, "--out"))
    for step in steps[2:]:
        data = [a for a in step.argv if a.startswith("data_dir=")]
        assert data == [f"data_dir={train_dir}"], step.name
    for step in reproduce.evaluation_steps(tmp_path, tmp_path / reproduce.MODEL, "model"):
        if "--data" in step.argv:
            assert Path(_arg(step, "--data")) == Path(_arg(held_out, "--out"))


def test_the_model_is_evaluated_on_every_cell_an_ablation_on_the_compared_ones(tmp_path):
    every = reproduce.evaluation_steps(tmp_path, tmp_path / reproduce.MODEL, "model")
    some = reproduce.evaluation_steps(tmp_path, tmp_path / "lora", "lora", reproduce.ABLATION_CELLS)
    assert len(every) == len(reproduce.SPLITS) * len(reproduce.VIEWS) + 2 + 1  # + real meshes
    outputs = sorted(s.output.name for s in some)
    assert outputs == sorted(
        [f"lora_{c}.json" for c in reproduce.ABLATION_CELLS] + ["lora_real_handles.json"]
    )
    assert set(reproduce.COMPARED) <= set(reproduce.ABLATION_CELLS)


def test_recipe_continues_stage_1_then_runs_stage_2_and_the_ablation_from_the_same_stage_1(
    tmp_path,
):
    steps = {
        s.name: s
        for s in reproduce.training_steps(
            tmp_path, reproduce.CONFIG, ablations=["no_fusion", "lora", "seed"]
        )
    }
    s1 = tmp_path / "s1" / "stage1"
    cont = steps["stage 1 continued at half the rate"]
    assert f"init_from={s1 / 'model'}" in cont.argv
    assert f"stage1.prompt_teacher={s1 / 'part_prompts.safetensors'}" in cont.argv
    stage2 = steps["stage 2: affordance instructions"]
    assert stage2.output == tmp_path / reproduce.MASKS
    assert _arg(stage2, "--stage") == "2" and Path(_arg(stage2, "--output")) == tmp_path / "s1b"
    # The shipped model: the presence head fitted on that frozen stage-2 model.
    final = steps["stage 3: the presence head"]
    assert "voxafford_core.training.presence" in final.argv
    assert Path(_arg(final, "--checkpoint")) == tmp_path / reproduce.MASKS
    assert final.output == tmp_path / reproduce.MODEL != stage2.output
    assert Path(_arg(final, "--output")) / "model" == final.output
    names = list(steps)
    assert names.index("stage 3: the presence head") == names.index(stage2.name) + 1
    for name, override in [
        ("no_fusion", "use_fusion=false"),
        ("lora", "stage2.frozen_groups=[aff_tokens,scene_projector]"),
        ("seed", "seed=1"),
    ]:
        (ablation,) = [s for k, s in steps.items() if k.startswith(f"ablation {name}:")]
        assert override in ablation.argv
        assert f"init_from={tmp_path / 's1b' / 'stage1' / 'model'}" in ablation.argv
        assert ablation.output == tmp_path / reproduce.ablation_model(name)
        assert _arg(ablation, "--stage") == "2"
    # The seed variant is the model's stage 2 but for its two seeds.
    (seed,) = [s for k, s in steps.items() if k.startswith("ablation seed:")]
    extra = set(seed.argv) - set(stage2.argv)
    assert {"seed=1", "model_seed=1"} <= extra
    assert all(a.startswith(("seed=", "model_seed=", "init_from=", "stage2.prompt_teacher="))
               or Path(a) == tmp_path / "seed" for a in extra)  # fmt: skip
    # The budget is the model's: no ablation overrides a step count or a learning rate.
    for _, overrides in reproduce.ABLATIONS.values():
        assert not any("steps" in o or "lr" in o.split("=")[0] for o in overrides)
    assert not any(
        k.startswith("ablation") for k in
        (s.name for s in reproduce.training_steps(tmp_path, reproduce.CONFIG))
    )  # fmt: skip


def test_every_training_step_parses_as_train_reads_it(tmp_path):
    from voxafford_core.training.train import _parse

    steps = reproduce.training_steps(
        tmp_path, reproduce.CONFIG, ablations=list(reproduce.ABLATIONS)
    )
    for step in steps:
        if "voxafford_core.training.train" not in step.argv:
            continue
        cfg, stages = _parse(list(step.argv[3:]))
        assert Path(cfg.output_dir).parent == tmp_path, step.name
        assert cfg.data_dir == str(tmp_path / "data" / "train")
        assert stages == [int(_arg(step, "--stage"))]
        if step.name.startswith("stage 1 continued"):
            assert cfg.stage1.lr == 0.0005 and cfg.init_from.endswith("s1/stage1/model")
        if step.name.startswith("ablation lora"):
            assert "lora" not in cfg.stage2.frozen_groups
        if step.name.startswith("ablation no_fusion"):
            assert not cfg.use_fusion and not cfg.stage2.fit_fusion


def test_the_presence_step_parses_as_the_fit_reads_it(tmp_path):
    from voxafford_core.training.presence import _parse

    (step,) = [
        s for s in reproduce.training_steps(tmp_path, reproduce.CONFIG) if "presence" in s.name
    ]
    (tmp_path / reproduce.MASKS).mkdir(parents=True)
    (tmp_path / reproduce.MASKS / "config.json").write_text("{}")
    cfg, _ = _parse(list(step.argv[3:]))
    assert cfg.data_dir == str(tmp_path / "data" / "train")
    assert cfg == load_config(reproduce.CONFIG, [f"data_dir={cfg.data_dir}"])


def test_a_head_is_fitted_again_on_the_model_s_stage_2_reading_its_input(tmp_path):
    from voxafford_core.training.presence import _parse

    steps = reproduce.training_steps(tmp_path, reproduce.CONFIG, heads=["llm_states", "sentence"])
    heads = [s for s in steps if s.name.startswith("head_")]
    assert [s.output for s in heads] == [
        tmp_path / "head_llm_states" / "model",
        tmp_path / "head_sentence" / "model",
    ]
    (tmp_path / reproduce.MASKS).mkdir(parents=True)
    (tmp_path / reproduce.MASKS / "config.json").write_text("{}")
    (shipped,) = [s for s in steps if s.name.startswith("stage 3")]
    shipped_cfg, _ = _parse(list(shipped.argv[3:]))
    for step, presence_input in zip(heads, ("llm_states", "sentence"), strict=True):
        # After stage 2, from the same stage-2 model as the shipped head, one setting changed.
        assert steps.index(step) > steps.index(shipped)
        cfg, args = _parse(list(step.argv[3:]))
        assert Path(args.checkpoint) == tmp_path / reproduce.MASKS
        assert cfg.presence.affordance_input == presence_input
        assert cfg == load_config(
            reproduce.CONFIG,
            [f"data_dir={cfg.data_dir}", f"presence.affordance_input={presence_input}"],
        )
        assert cfg.stage2 == shipped_cfg.stage2 and cfg.presence != shipped_cfg.presence


def test_make_train_evaluates_each_head_on_every_cell(tmp_path, monkeypatch):
    planned = []

    def record(steps, timings):
        planned.extend(steps)
        if any(s.name.startswith("evaluate") for s in steps):
            raise SystemExit("planned")

    monkeypatch.setattr(reproduce, "run_steps", record)
    with pytest.raises(SystemExit, match="planned"):
        reproduce.main(["--work", str(tmp_path), "--heads", "llm_states"])
    evaluated = {s.output.name for s in planned if s.name.startswith("evaluate head_")}
    cells = [f"{s}_{v}" for s in reproduce.SPLITS for v in reproduce.VIEWS]
    cells += [f"natural_{v}" for v in reproduce.VIEWS]
    assert evaluated == {f"head_llm_states_{c}.json" for c in cells} | {
        "head_llm_states_real_handles.json"
    }
    with pytest.raises(SystemExit):
        reproduce.main(["--work", str(tmp_path), "--heads", "T"])  # not an input


def test_comparisons_pair_the_model_with_its_masks_and_the_masks_with_each_ablation():
    assert reproduce.comparisons(["no_fusion", "lora"]) == [
        ("model", "masks"),
        ("masks", "no_fusion"),
        ("masks", "lora"),
    ]


def test_the_natural_recipe_differs_from_the_shipped_one_in_stage_2_only():
    shipped = load_config(reproduce.CONFIG)
    natural = load_config(reproduce.CONFIG.parent / "small_natural.yaml")
    assert shipped.instructions == "mixed" and shipped.hold_out_ood
    assert natural.instructions == "natural" and natural.hold_out_ood
    assert natural.stage1 == shipped.stage1 and natural.stage0 == shipped.stage0
    assert natural.stage2.steps == shipped.stage2.steps and natural.stage2.lr == shipped.stage2.lr


def test_a_work_directory_keeps_to_its_recipe(tmp_path):
    reproduce.check_recipe(tmp_path, reproduce.CONFIG)
    reproduce.check_recipe(tmp_path, reproduce.CONFIG)  # the same again: fine
    with pytest.raises(SystemExit, match=r"another configuration \(differs in \['instructions'"):
        reproduce.check_recipe(tmp_path, reproduce.CONFIG.parent / "small_natural.yaml")


def test_every_step_runs_the_llm_in_float32_whatever_the_cpu_offers(tmp_path, monkeypatch):
    # The steps are subprocesses: they inherit the environment the recipe sets.
    monkeypatch.setenv(PRECISION_ENV, "bfloat16")
    seen = []

    def first_step_only(steps, timings):
        seen.append(os.environ[PRECISION_ENV])
        raise SystemExit("stopped")

    monkeypatch.setattr(reproduce, "run_steps", first_step_only)
    with pytest.raises(SystemExit, match="stopped"):
        reproduce.main(["--work", str(tmp_path)])
    assert seen == ["float32"]
    assert resolve_llm_precision() == "float32"


def _writer(path: Path, code: int = 0) -> tuple[str, ...]:
    script = (
        f"import pathlib; pathlib.Path({str(path)!r}).write_text('x'); raise SystemExit({code})"
    )
    return (sys.executable, "-c", script)


def test_run_steps_skips_finished_steps_and_keeps_time_over_interruptions(tmp_path, capsys):
    done, todo = tmp_path / "done", tmp_path / "todo"
    done.write_text("earlier")
    timings = tmp_path / "timings.json"
    timings.write_text(json.dumps({"b": 10.0}))
    steps = [reproduce.Step("a", done, _writer(done)), reproduce.Step("b", todo, _writer(todo))]
    reproduce.run_steps(steps, timings)
    assert done.read_text() == "earlier"  # not run again
    assert todo.read_text() == "x"
    spent = json.loads(timings.read_text())
    assert set(spent) == {"b"} and spent["b"] > 10.0
    assert "[1/2] a: done" in capsys.readouterr().out


def test_a_failed_step_stops_the_recipe_with_how_to_continue(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    steps = [
        reproduce.Step("fails", first, _writer(first, code=3)),
        reproduce.Step("never", second, _writer(second)),
    ]
    with pytest.raises(SystemExit, match=r"'fails' failed \(exit 3\).*run the same command again"):
        reproduce.run_steps(steps, tmp_path / "timings.json")
    assert not second.exists()
    assert "fails" in json.loads((tmp_path / "timings.json").read_text())


def _metrics(model_i: float, base_i: float, model_c: float, base_c: float) -> dict:
    return {
        "instance": {"mIoU": model_i},
        "class": {"mIoU": model_c},
        "all_positive": {"instance": {"mIoU": base_i}, "class": {"mIoU": base_c}},
    }


def test_summary_puts_every_figure_beside_the_all_positive_baseline(tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    cells = [f"{s}_{v}" for s in reproduce.SPLITS for v in reproduce.VIEWS]
    cells += [f"natural_{v}" for v in reproduce.VIEWS]
    real = {"mean_iou": 0.5, "all_positive_iou": 0.25, "meshes": [{}, {}, {}]}
    for name in ("model", "lora"):
        for k, cell in enumerate(cells):
            if name == "lora" and cell not in reproduce.ABLATION_CELLS:
                continue  # an ablation is evaluated on fewer cells
            metrics = _metrics(40.0 + k, 30.0, 10.0 + k, 5.0)
            if name == "model" and cell == "closed_full":
                metrics["class_present_only"] = {"mIoU": 33.5}
                metrics["class_masks_only"] = {"mIoU": 7.25}
            (out / f"{name}_{cell}.json").write_text(json.dumps(metrics))
        (out / f"{name}_real_handles.json").write_text(json.dumps(real))
    (tmp_path / "timings.json").write_text(json.dumps({"stage 1": 600.0, "stage 2": 1200.0}))
    row = {"group": "all", "instances": 20, "clouds": 10, "a": 45.0, "b": 41.5, "diff": 3.5,
           "low": 1.25, "high": 5.5, "p_not_ahead": 0.001}  # fmt: skip
    (out / "compare_lora.json").write_text(json.dumps([row]))
    summary = reproduce.summarise(tmp_path, ["model", "lora"])
    assert summary["model"]["natural_partial"] == {
        "mIoU_i": 40.0 + len(cells) - 1,
        "all_positive_mIoU_i": 30.0,
        "mIoU_c": 10.0 + len(cells) - 1,
        "all_positive_mIoU_c": 5.0,
    }
    assert set(summary["lora"]) == {*reproduce.ABLATION_CELLS, "real_handles"}
    table = (tmp_path / "results.md").read_text()
    assert "| open-set, full view | 40.00 | 30.00 | +10.00 | 10.00 | 5.00 | - | - |" in table
    assert (
        "| closed-set, full view | 42.00 | 30.00 | +12.00 | 12.00 | 5.00 | 7.25 | 33.50 |" in table
    )
    assert summary["model"]["closed_full"]["mIoU_c_absent_scored_0"] == 33.5
    assert summary["model"]["closed_full"]["mIoU_c_masks_alone"] == 7.25
    assert "| natural-language queries, partial view | 47.00 | 30.00 | +17.00 |" in table
    assert "mean IoU 0.500 over 3 meshes (all-positive 0.250)" in table
    assert "| all | 30.0 |" in table
    assert "| all | 20 | 45.00 | 41.50 | +3.50 | [+1.25, +5.50] |" in table
    assert json.loads((tmp_path / "results.json").read_text())["wall_time_s"]["stage 2"] == 1200
