"""Train VoxAfford in stages: ``python -m voxafford_core.training.train --config FILE``.

    python -m voxafford_core.training.train --config configs/small.yaml [--stage 0|1|2|all]
        [--resume DIR] [--output DIR] [key=value ...]

- stage 0: pretrain the encoders without pretrained weights here (VQVAE: occupancy
  reconstruction; PointBERT: category classification), then freeze them;
- stage 1: part-segmentation pretraining of f_PB and f_AFD, with the adapters that carry a
  part query to them (LoRA, projections, prompt); LLM backbone, encoders and fusion frozen;
- stage 2: affordance training of LoRA, fusion, propagation, f_PB and f_AFD with
  λ1 CE + λ2 BCE + λ3 Dice.

Each finished stage writes a loadable checkpoint ``OUTPUT/stage{k}/model``; a later stage run
on its own starts from the newest earlier one. ``OUTPUT/model`` is the final checkpoint.
``--resume DIR`` continues the run in ``DIR`` from its last saved state. Multi-process:
``accelerate launch --num_processes 2 --cpu -m voxafford_core.training.train ...``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from voxafford_core.config import to_dict
from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES
from voxafford_core.data.instructions import (
    as_instruction,
    names_an_object,
    told_instruction,
    training_instruction,
    unname_object,
)
from voxafford_core.data.shapes import CATEGORIES
from voxafford_core.modeling.llm_source import default_cache_dir
from voxafford_core.point_ops import normalize_unit_sphere, voxelize
from voxafford_core.training import fits
from voxafford_core.training.config import STAGES, StageConfig, TrainConfig, load_config
from voxafford_core.training.data import (
    affordance_groups,
    batch_indices,
    group_items,
    stage0_clouds,
    stage1_items,
    stage2_dataset,
    stage2_hold_out,
    subsample,
)
from voxafford_core.training.losses import mask_losses
from voxafford_core.training.pretrain import (
    PartPromptSegmenter,
    PointCategoryClassifier,
    VoxelReconstruction,
    reconstruction_loss,
)
from voxafford_core.training.trainer import STATE_DIR, JsonLog, StageSpec, run_stage

MODEL_DIR = "model"
PART_PROMPTS_FILE = "part_prompts.safetensors"  # stage 1's learned part prompts (part_embedding)
# The groups that carry a query to f_AFD. At the same learning rate as f_PB / f_AFD they learn
# first to make every query's prompt alike (a prompt the decoder cannot read yet only adds
# noise), within about 25 steps, after which the decoder has nothing left to read.
# The query path trains at stage.query_lr_scale x lr; the feature injection (its own group) at
# stage.injection_lr_scale x lr, by default the query path's too.
QUERY_PATH = ("lora", "aff_tokens", "scene_projector", "token_projection", "propagation")
PROMPT_FIT_SHAPES = 480  # shapes whose queries fit the prompt head (stage2.fit_prompt_head)
CALIBRATION_SHAPES = 16  # shapes whose queries calibrate the token projection (TokenProjection)


def make_accelerator(cfg: TrainConfig):
    """An ``accelerate.Accelerator`` for ``cfg``; DDP tolerates parameters left unused."""
    from accelerate import Accelerator, DistributedDataParallelKwargs

    return Accelerator(
        cpu=cfg.cpu,
        mixed_precision=cfg.mixed_precision,
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
    )


def _tensor_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v for k, v in module.state_dict().items()}


def _load_module_state(
    module: torch.nn.Module, state: dict[str, torch.Tensor], source: str
) -> None:
    from voxafford_core.checkpoint import load_state_strict

    load_state_strict(module, state, source=source)


def _trim(items: list, max_samples: int) -> list:
    return items[:max_samples] if max_samples else items


def stretch_cloud(points: np.ndarray, stretch: float, generator: torch.Generator) -> np.ndarray:
    """``points (N, 3)`` stretched along each axis by a factor log-uniform in
    ``[1/(1+stretch), 1+stretch]``, then centred on their centroid with the largest norm 1, as
    every cloud the model reads (``stretch`` 0: unchanged)."""
    if stretch <= 0:
        return points
    span = math.log1p(stretch)
    factors = torch.exp((torch.rand(3, generator=generator) * 2 - 1) * span)
    stretched = torch.from_numpy(np.asarray(points, dtype=np.float32)) * factors
    return normalize_unit_sphere(stretched[None])[0][0].numpy()


def _stack_points(
    clouds: Sequence[np.ndarray], num: int, generator: torch.Generator, method: str = "random"
) -> tuple[torch.Tensor, list]:
    out, picks = [], []
    for pts in clouds:
        t = torch.from_numpy(np.asarray(pts, dtype=np.float32))
        idx = subsample(t, num, generator, method=method)
        out.append(t[idx])
        picks.append(idx)
    return torch.stack(out), picks


# ------------------------------------------------------------------------------------ stage 0


def _pretrain_spec(
    name: str, index: int, module, steps: int, batch_size: int, lr: float, compute
) -> StageSpec:
    """A stage-0 pretraining run of ``module`` (no language-model loss, 10 warm-up steps)."""
    return StageSpec(
        name=name,
        index=index,
        module=module,
        params=list(module.parameters()),
        config=StageConfig(
            steps=steps, batch_size=batch_size, lr=lr, warmup_steps=10, lambda_ce=0.0
        ),
        compute=compute,
        state=lambda: _tensor_state(module),
        load_state=lambda d: _load_module_state(module, d, f"{name} state"),
    )


def stage0_specs(cfg: TrainConfig, model, accelerator) -> list[StageSpec]:
    """The VQVAE and PointBERT pretraining stages (either can be switched off by 0 steps)."""
    s0 = cfg.stage0
    clouds = _trim(
        stage0_clouds(cfg.data_dir, include_partial=cfg.include_partial), cfg.max_samples
    )
    rank, world = accelerator.process_index, accelerator.num_processes
    specs = []
    if s0.vqvae_steps:
        recon = VoxelReconstruction(encoder=model.voxel_encoder)

        def vq_compute(module, step, gen):
            idx = batch_indices(
                len(clouds),
                s0.vqvae_batch_size,
                step,
                seed=cfg.seed,
                stage=0,
                rank=rank,
                world=world,
            )
            pts = torch.stack([torch.from_numpy(clouds[i].points) for i in idx]).to(
                accelerator.device
            )
            occ = voxelize(normalize_unit_sphere(pts)[0] * 0.5, 64)
            logits = module(occ)
            loss = reconstruction_loss(logits, occ, s0.vqvae_pos_weight)
            with torch.no_grad():
                pred = logits > 0
                iou = (pred & (occ > 0.5)).sum() / (pred | (occ > 0.5)).sum().clamp_min(1)
            return loss, {"occ_iou": float(iou)}

        specs.append(
            _pretrain_spec(
                "stage0_vqvae",
                0,
                recon,
                s0.vqvae_steps,
                s0.vqvae_batch_size,
                s0.vqvae_lr,
                vq_compute,
            )
        )
    if s0.pointbert_steps:
        clf = PointCategoryClassifier(encoder=model.point_encoder, num_classes=len(CATEGORIES))
        num = model.config.num_points

        def pb_compute(module, step, gen):
            idx = batch_indices(
                len(clouds),
                s0.pointbert_batch_size,
                step,
                seed=cfg.seed,
                stage=10,
                rank=rank,
                world=world,
            )
            pts, _ = _stack_points([clouds[i].points for i in idx], num, gen)
            pts = normalize_unit_sphere(pts.to(accelerator.device))[0]
            labels = torch.tensor([clouds[i].label for i in idx], device=accelerator.device)
            logits = module(pts)
            loss = F.cross_entropy(logits.float(), labels)
            return loss, {"acc": float((logits.argmax(-1) == labels).float().mean())}

        specs.append(
            _pretrain_spec(
                "stage0_pointbert",
                10,
                clf,
                s0.pointbert_steps,
                s0.pointbert_batch_size,
                s0.pointbert_lr,
                pb_compute,
            )
        )
    return specs


# ------------------------------------------------------------------------------------ stages 1-2
def _mask_objective(
    logits: torch.Tensor, target: torch.Tensor, sc: StageConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    """λ2 BCE + λ3 Dice of ``logits (Q, N)`` against ``target``, with the logged values
    (``bce``, ``dice`` and the training IoU at score 0.4)."""
    losses = mask_losses(logits, target, sc.pos_weight)
    loss = sc.lambda_bce * losses["bce"] + sc.lambda_dice * losses["dice"]
    logs = {k: float(v.detach()) for k, v in losses.items()}
    with torch.no_grad():
        pred = torch.sigmoid(logits.float()) > 0.4
        gt = target > 0.5
        inter, union = (pred & gt).sum(-1).float(), (pred | gt).sum(-1).float()
        logs["iou"] = float((inter / union.clamp_min(1)).mean())
    return loss, logs


def prompt_targets(
    part_prompts: dict[str, torch.Tensor], keys: Sequence[tuple[str, str]]
) -> tuple[torch.Tensor, torch.Tensor]:
    """The alignment target of each ``(category, affordance)`` in ``keys``: the mean stage-1
    prompt of the parts that carry the affordance (``CATEGORY_AFFORDANCES``), as ``targets
    (M, D)`` and ``valid (M,)`` (False where no such part has a prompt)."""
    if not part_prompts:
        raise ValueError("the part-prompt table is empty")
    dim = next(iter(part_prompts.values())).shape[-1]
    cache: dict[tuple[str, str], torch.Tensor | None] = {}
    targets, valid = torch.zeros(len(keys), dim), torch.zeros(len(keys), dtype=torch.bool)
    for i, key in enumerate(keys):
        if key not in cache:
            category, affordance = key
            parts = CATEGORY_AFFORDANCES.get(category, {}).get(affordance, ())
            rows = [
                part_prompts[f"{category}/{p}"] for p in parts if f"{category}/{p}" in part_prompts
            ]
            cache[key] = torch.stack(rows).float().mean(0) if rows else None
        if cache[key] is not None:
            targets[i], valid[i] = cache[key], True
    if not bool(valid.any()):
        raise ValueError(
            "no training item's affordance maps to a part with a stage-1 prompt; "
            "prompt alignment (lambda_align) needs CATEGORY_AFFORDANCES categories"
        )
    return targets, valid


def _fit_prompt_head(cfg, model, accelerator, data, part_prompts, raw_targets, teachers):
    """The prompt head's start: with ``stage2.text_fit_instructions`` the whole token projection
    trained on that many instructions, text only (:func:`_fit_token_projection_on_text`), else
    its last layer by least squares on PROMPT_FIT_SHAPES shapes' queries (the same in every
    process; :func:`fits.fit_prompt_head`); with ``stage2.fit_fusion`` then the fusion's on
    those shapes' queries (:func:`_fit_fusion`)."""
    text_fit = cfg.stage2.text_fit_instructions > 0
    if text_fit:
        _fit_token_projection_on_text(cfg, model, accelerator, data, part_prompts)
        if not cfg.stage2.fit_fusion:
            return
    groups, draw = data.groups, data.draw
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    order = np.random.default_rng([cfg.seed, 98]).permutation(len(groups))[:PROMPT_FIT_SHAPES]
    dev = accelerator.device
    was_training = model.training
    model.eval()
    features, targets, picked, counts, batches = [], [], [], [], []
    chunks = range(0, len(order), 16)
    desc = "[stage2] queries of the fusion fit" if text_fit else "[stage2] fitting the prompt head"
    for start in tqdm(chunks, desc=desc, disable=not accelerator.is_main_process):
        pts, instructions, _, scene_index, chosen = draw(order[start : start + 16], gen)
        per_token = fits.prompt_head_features(
            model, pts.to(dev), instructions, scene_index.to(dev), per_token=True
        )
        features.append(per_token.mean(dim=1))
        targets.append(raw_targets[chosen])
        picked.extend(chosen)
        counts.extend(int((scene_index == j).sum()) for j in range(len(pts)))
        if cfg.stage2.fit_fusion:
            batches.append((pts, scene_index, per_token.cpu()))
    valid = teachers[1][torch.tensor(picked, device=dev)].cpu()
    features, targets = torch.cat(features).cpu()[valid], torch.cat(targets).cpu()[valid]
    shape_of = torch.tensor([j for j, f in enumerate(counts) for _ in range(f)])[valid]
    if text_fit:
        last = model.token_projection.mlp.layers[-1]
        with torch.no_grad():
            fit = part_prompts.normalise(last(features.to(dev)).cpu())
        alignment = float((fit - part_prompts.normalise(targets.float())).pow(2).mean())
        accelerator.print(
            f"[stage2] text-fitted prompt head on {len(targets)} shape queries: alignment "
            f"{alignment:.3f}"
        )
        _fit_fusion(cfg, model, accelerator, batches, valid, targets, shape_of, part_prompts)
        model.train(was_training)
        return
    ridge, table = fits.choose_ridge(features, targets, shape_of, part_prompts)
    residual = fits.fit_prompt_head(
        model,
        features.to(dev),
        targets.to(dev),
        part_prompts.norm_weight,
        part_prompts.norm_bias,
        ridge=ridge,
        aggregation_share=cfg.stage2.prompt_mean_share,
    )
    accelerator.print(
        f"[stage2] prompt head fitted to {len(targets)} queries: held-out alignment by ridge "
        f"{table}; chose {ridge:g}; relative residual {residual:.3f}"
    )
    if cfg.stage2.fit_fusion:
        _fit_fusion(cfg, model, accelerator, batches, valid, targets, shape_of, part_prompts)
    model.train(was_training)


def told(text: str, category: str) -> str:
    """``text`` as the predictor's category hint reads a request that names no object: with
    ``category`` stated after it, in the form every query takes (``"Grasp it by the handle
    (the object is a mug)."``); a text that names an object is returned as it is."""
    return text if names_an_object(text) else told_instruction(text, category)


def text_fit_instructions(
    samples: Sequence, count: int, *, seed: int, style: str, told_fraction: float = 0.0
) -> list[tuple[str, str, str]]:
    """``count`` training instructions ``(text, category, affordance)`` for the text-only fit
    of the token projection: each asks for the (category, affordance) of a training item
    drawn uniformly (so pairs come as often as in stage 2's items, and held-out pairs never),
    in ``style`` (:func:`training_instruction`), put in the form every query takes
    (:func:`as_instruction`); with ``told_fraction``, that share of those that name no object
    are :func:`told` their category (the draw is the same as without it otherwise)."""
    rng = np.random.default_rng([seed, 97])
    out = []
    for i in rng.integers(len(samples), size=count):
        s = samples[int(i)]
        text = as_instruction(training_instruction(s.category, s.affordance, rng, style))
        if told_fraction > 0 and not names_an_object(text) and rng.random() < told_fraction:
            text = told(text, s.category)
        out.append((text, s.category, s.affordance))
    return out


def _states_key(model, instructions: Sequence[str]) -> str:
    """A digest of what the affordance-token states depend on (llm_input none): the language
    model's configuration and every tensor of it (base weights, LoRA, the <AFF_j> rows), and
    the instructions."""
    lm = model.language_model
    digest = hashlib.sha256(json.dumps(to_dict(lm.config), sort_keys=True).encode())
    for name, tensor in sorted(lm.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy())
    for text in instructions:
        digest.update(text.encode() + b"\0")
    return digest.hexdigest()[:32]


def cached_token_states(model, points, instructions, *, progress=True) -> torch.Tensor:
    """:func:`affordance_token_states`, kept in ``$VOXAFFORD_CACHE/token_states`` under a digest
    of the language model's weights and the instructions (:func:`_states_key`), so that a
    resumed stage 2 and the ablations from the same stage 1 compute them once. A file that
    does not load, or holds other shapes, is computed again."""
    path = default_cache_dir() / "token_states" / f"{_states_key(model, instructions)}.pt"
    if path.is_file():
        try:
            states = torch.load(path, map_location="cpu", weights_only=True)
            if isinstance(states, torch.Tensor) and states.dim() == 3:
                if states.shape[0] == len(instructions) and torch.isfinite(states).all():
                    return states
        except Exception:  # a partial or corrupt file: compute it again
            pass
    states = affordance_token_states(model, points, instructions, progress=progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    torch.save(states, tmp)
    os.replace(tmp, path)
    return states


@torch.no_grad()
def affordance_token_states(
    model, points: torch.Tensor, instructions: Sequence[str], *, batch: int = 64, progress=True
) -> torch.Tensor:
    """The LLM's states at the K affordance tokens of each instruction ``(Q, K, H)``, with the
    prefix of the scene ``points (1, N, 3)``. Instructions go in batches of similar token
    length (less padding), the result in the given order."""
    lm = model.language_model
    lengths = [len(lm.encode(lm.config.query_template.format(query=t))) for t in instructions]
    order = np.argsort(lengths, kind="stable")
    scene = model.encode_scene(points)
    states = torch.empty(0)
    chunks = range(0, len(order), batch)
    for start in tqdm(chunks, desc="[stage2] token states of the text fit", disable=not progress):
        rows = order[start : start + batch]
        suffix = lm.suffix_batch(
            [instructions[i] for i in rows], truncate_after_aff=True, device=points.device
        )
        hidden, _ = model.affordance_tokens(
            scene.select(torch.zeros(len(rows), dtype=torch.long, device=points.device)), suffix
        )
        got = lm.gather_aff(hidden, suffix.aff_positions).float().cpu()
        if not len(states):
            states = torch.empty(len(order), *got.shape[1:])
        states[torch.from_numpy(rows)] = got
    return states


def text_fit_targets(
    items: Sequence[tuple[str, str, str]], part_prompts: PartPrompts
) -> tuple[list[tuple[str, str, str]], torch.Tensor, torch.Tensor, torch.Tensor]:
    """The text fit's targets for instructions ``(text, category, affordance)``: one raw
    stage-1 prompt per category and distinct part set (:func:`prompt_targets`). Returns the
    instructions that have one, each one's row ``target_index (Q,)`` of ``targets (M, D)``, and
    each target's category index ``group_of (M,)``."""
    keys = sorted({(c, a) for _, c, a in items})
    raw, valid = prompt_targets(part_prompts.raw_table(), keys)
    row_of, rows, group_names = {}, [], []
    for key, ok, target in zip(keys, valid, raw):
        if not ok:
            continue
        parts = (key[0], frozenset(CATEGORY_AFFORDANCES[key[0]][key[1]]))
        if parts not in row_of:
            row_of[parts] = len(rows)
            rows.append(target)
            group_names.append(key[0])
        row_of[key] = row_of[parts]
    kept = [it for it in items if (it[1], it[2]) in row_of]
    categories = sorted(set(group_names))
    return (
        kept,
        torch.tensor([row_of[(c, a)] for _, c, a in kept], dtype=torch.long),
        torch.stack(rows),
        torch.tensor([categories.index(c) for c in group_names], dtype=torch.long),
    )


def _fit_token_projection_on_text(cfg, model, accelerator, data, part_prompts) -> None:
    """``stage2.text_fit_instructions``: the token projection trained on that many training
    instructions' affordance-token states toward their parts' stage-1 prompts
    (:func:`fits.fit_token_projection`), one target per category and distinct part set."""
    sc = cfg.stage2
    items = text_fit_instructions(
        data.dataset.samples,
        sc.text_fit_instructions,
        seed=cfg.seed,
        style=cfg.instructions,
        told_fraction=sc.told_fraction,
    )
    items, target_index, targets, group_of = text_fit_targets(items, part_prompts)
    dev = accelerator.device
    was_training = model.training
    model.eval()
    pts = data.draw([0], torch.Generator().manual_seed(cfg.seed))[0].to(dev)
    states = cached_token_states(
        model, pts, [t for t, _, _ in items], progress=accelerator.is_main_process
    )
    bar = tqdm(
        total=sc.text_fit_steps,
        desc="[stage2] fitting the token projection to text",
        disable=not accelerator.is_main_process,
    )
    result = fits.fit_token_projection(
        model,
        states.to(dev),
        target_index,
        targets,
        group_of,
        part_prompts.norm_weight,
        part_prompts.norm_bias,
        steps=sc.text_fit_steps,
        aggregation_share=sc.prompt_mean_share,
        seed=cfg.seed,
        progress=lambda step, loss: bar.update(1),
    )
    bar.close()
    model.train(was_training)
    accelerator.print(
        f"[stage2] token projection fitted to {len(items)} instructions ({len(targets)} targets): "
        f"loss {result['loss']:.3f}, nearest target their own {result['accuracy']:.3f}"
    )


def _fit_fusion(cfg, model, accelerator, batches, valid, targets, shape_of, part_prompts):
    """Least-squares start of the fusion's W_j (``stage2.fit_fusion``) on the prompt head's
    queries, after its fit: the gates open to 0.5 and each query's enhanced tokens start to
    carry what its fitted prompt misses of its target, from the geometry they retrieve
    (:func:`fits.fit_fusion`). The ridge is chosen on held-out shapes, as the head's."""
    dev = accelerator.device
    last = model.token_projection.mlp.layers[-1]
    model.fusion.open_gates()
    share = cfg.stage2.prompt_mean_share
    fusion_features, means = [], []
    with torch.no_grad():
        for pts, scene_index, per_token in tqdm(
            batches, desc="[stage2] fitting the fusion", disable=not accelerator.is_main_process
        ):
            tokens = last(per_token.to(dev))
            fusion_features.append(
                fits.fusion_fit_features(model, pts.to(dev), tokens, scene_index)
            )
            means.append(tokens.mean(dim=1))
    x = torch.cat(fusion_features).cpu()[valid]
    base = torch.cat(means).cpu()[valid]
    residuals = targets.float() - base
    ridge, table = fits.choose_ridge(
        share * x.reshape(len(x), -1), targets, shape_of, part_prompts, base=base, intercept=False
    )
    relative = fits.fit_fusion(model, x.to(dev), residuals.to(dev), share=share, ridge=ridge)
    accelerator.print(
        f"[stage2] fusion fitted to {len(x)} queries' residuals: held-out alignment (none: "
        f"without the fusion) by ridge {table}; chose {ridge:g}; relative residual "
        f"{relative:.3f}"
    )


def absent_affordances(
    samples: Sequence, held_out: Sequence[tuple[str, str]] = ()
) -> dict[str, list[str]]:
    """Per category of ``samples``, the affordances (of :data:`AFFORDANCES`, in that order)
    that none of its samples carries, that the shape generator does not give it
    (``CATEGORY_AFFORDANCES``) and that are not ``held_out`` for it: what a negative request
    may ask of its shapes."""
    present: dict[str, set[str]] = {}
    for s in samples:
        present.setdefault(s.category, set(CATEGORY_AFFORDANCES.get(s.category, {})))
        present[s.category].add(s.affordance)
    held = {tuple(p) for p in held_out}
    return {
        c: [a for a in AFFORDANCES if a not in have and (c, a) not in held]
        for c, have in sorted(present.items())
    }


def _alignment(prompt: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean squared distance of ``prompt (Q, D)`` to ``target (Q, D)`` over the ``valid`` rows."""
    if not bool(valid.any()):
        return prompt.sum() * 0.0
    return (prompt[valid].float() - target[valid]).pow(2).mean()


class _StageData:
    """A training stage's items grouped by shape, and the draw of one step's batch from them.

    ``groups[g]`` lists the items of shape ``g``; :meth:`draw` takes ``queries_per_shape`` of
    each picked shape's items, the shape's cloud sampled to the model's ``num_points``.
    """

    def __init__(self, cfg: TrainConfig, stage: int, num_points: int):
        self.stage, self.num_points = stage, num_points
        self.sc = cfg.stage1 if stage == 1 else cfg.stage2
        self.items: list = []
        self.dataset = None
        if stage == 1:
            self.items = _trim(stage1_items(cfg.data_dir, seed=cfg.seed), cfg.max_samples)
            self.groups = group_items([it.group for it in self.items])
        else:
            held_out = stage2_hold_out(cfg.hold_out_ood)
            self.dataset = stage2_dataset(
                cfg.data_dir,
                include_partial=cfg.include_partial,
                seed=cfg.seed,
                instructions=cfg.instructions,
                hold_out=held_out,
            )
            self.absent = absent_affordances(self.dataset.samples, held_out)
            if cfg.max_samples:
                self.dataset.samples = self.dataset.samples[: cfg.max_samples]
            self.groups = affordance_groups(self.dataset)
        self.unnamed = stage == 2 and self.sc.unnamed_fraction > 0
        self.told = stage == 2 and self.sc.told_fraction > 0

    def fetch(self, i: int) -> tuple[np.ndarray, str, np.ndarray]:
        """Item ``i``'s points ``(N, 3)``, instruction and per-point target ``(N,)``."""
        if self.stage == 1:
            it = self.items[i]
            return it.points, it.instruction, it.target
        it = self.dataset[i]
        return it["points"].numpy(), it["instruction"], it["target"].numpy()

    def draw(self, picked, gen: torch.Generator, *, negatives: bool = False):
        """Points ``(B, num, 3)``, instructions, targets ``(Q, num)``, scene index ``(Q,)``
        and the items drawn (-1 for a negative request), for the shapes ``picked``; with
        ``negatives``, each shape is also asked, with chance ``negative_fraction``, for an
        affordance its category never carries (:func:`absent_affordances`), target all zero."""
        sc = self.sc
        clouds, instructions, targets, scene_index, chosen = [], [], [], [], []
        for j, g in enumerate(picked):
            members = self.groups[int(g)]
            order = torch.randperm(len(members), generator=gen)[: sc.queries_per_shape]
            chosen.extend(int(members[int(k)]) for k in order)
            rows = [self.fetch(int(members[int(k)])) for k in order]
            clouds.append(stretch_cloud(rows[0][0], sc.stretch, gen))
            for k, r in zip(order, rows):
                text = r[1]
                if self.unnamed and float(torch.rand((), generator=gen)) < sc.unnamed_fraction:
                    text = unname_object(text, self.dataset.samples[int(members[int(k)])].category)
                if self.told and not names_an_object(text):
                    if float(torch.rand((), generator=gen)) < sc.told_fraction:
                        text = told(text, self.dataset.samples[int(members[int(k)])].category)
                instructions.append(text)
                targets.append(np.asarray(r[2], dtype=np.float32))
                scene_index.append(j)
            if negatives and sc.negative_fraction > 0:
                category = self.dataset.samples[int(members[0])].category
                absent = self.absent.get(category, ())
                if absent and float(torch.rand((), generator=gen)) < sc.negative_fraction:
                    affordance = absent[int(torch.randint(len(absent), (), generator=gen))]
                    rng = np.random.default_rng(int(torch.randint(2**31 - 1, (), generator=gen)))
                    style = self.dataset.style if sc.negative_style == "same" else "templates"
                    text = training_instruction(category, affordance, rng, style)
                    instructions.append(as_instruction(text))
                    targets.append(np.zeros(len(rows[0][0]), dtype=np.float32))
                    scene_index.append(j)
                    chosen.append(-1)
        pts, picks = _stack_points(clouds, self.num_points, gen, sc.sampling)
        target = torch.stack([torch.from_numpy(t)[picks[j]] for t, j in zip(targets, scene_index)])
        return pts, instructions, target, torch.tensor(scene_index), chosen


class _MaskStep:
    """One optimiser step's loss for the model's own query path (``compute`` of a
    :class:`StageSpec`): ``batch_size`` point clouds, and up to ``queries_per_shape`` of each
    one's queries (its parts or its affordances), so one shape is asked several things."""

    def __init__(self, cfg: TrainConfig, data: _StageData, accelerator, teachers):
        self.cfg, self.data, self.accelerator, self.teachers = cfg, data, accelerator, teachers
        self.sc = data.sc
        self.score_text = data.stage == 2 and self.sc.lambda_ce > 0

    def __call__(self, module, step: int, gen: torch.Generator):
        sc, data, acc = self.sc, self.data, self.accelerator
        picked = batch_indices(
            len(data.groups),
            sc.batch_size,
            step,
            seed=self.cfg.seed,
            stage=data.stage,
            rank=acc.process_index,
            world=acc.num_processes,
        )
        pts, instructions, target, scene_index, chosen = data.draw(picked, gen, negatives=True)
        dev = acc.device
        target = target.to(dev)
        out = module(
            pts.to(dev),
            instructions,
            None,
            labels_text=self.score_text,
            scene_index=scene_index.to(dev),
        )
        loss, logs = _mask_objective(out.logits, target, sc)
        if self.score_text and out.lm_loss is not None:
            loss = loss + sc.lambda_ce * out.lm_loss
            logs["ce"] = float(out.lm_loss.detach())
        if sc.lambda_align > 0:
            rows = torch.tensor(chosen, device=dev)
            teacher, valid = self.teachers
            item = rows.clamp(min=0)  # a negative request (-1) has no parts to align with
            align = _alignment(out.aux["prompt"][:, 0], teacher[item], valid[item] & (rows >= 0))
            loss = loss + sc.lambda_align * align
            logs["align"] = float(align.detach())
        return loss, logs


def _stage2_teachers(cfg: TrainConfig, data: _StageData, accelerator):
    """Stage 1's part prompts, each stage-2 item's raw target prompt among them, and the
    normalised teachers ``(targets (Q, D), valid (Q,))`` on the device; ``None`` each when
    stage 2 neither aligns nor fits the prompt head."""
    sc = cfg.stage2
    if not (sc.lambda_align > 0 or sc.fit_prompt_head):
        return None, None, None
    path = sc.prompt_teacher or Path(cfg.output_dir) / "stage1" / PART_PROMPTS_FILE
    part_prompts = load_part_prompts(path)
    raw_targets, valid = prompt_targets(
        part_prompts.raw_table(), [(s.category, s.affordance) for s in data.dataset.samples]
    )
    dev = accelerator.device
    teachers = (part_prompts.normalise(raw_targets).to(dev), valid.to(dev))
    accelerator.print(
        f"[stage2] part prompts from {path}: {int(valid.sum())} of "
        f"{len(data.dataset)} items have a target"
    )
    return part_prompts, raw_targets, teachers


def _calibrate_token_projection(cfg: TrainConfig, model, accelerator, data: _StageData) -> None:
    """The token projection's standardisation, measured once on the same training queries in
    every process (a resumed run then restores the measured one with its state)."""
    if bool(model.token_projection.calibrated):
        return
    gen = torch.Generator().manual_seed(cfg.seed)
    calib = np.random.default_rng([cfg.seed, 99]).permutation(len(data.groups))
    pts, instructions, _, scene_index, _ = data.draw(calib[:CALIBRATION_SHAPES], gen)
    was_training = model.training
    model.eval()
    fits.calibrate_token_projection(model, pts.to(accelerator.device), instructions, scene_index)
    model.train(was_training)
    accelerator.print(
        f"[stage{data.stage}] token projection calibrated: {len(instructions)} queries"
    )


def _check_frozen_groups(model, stage: int, frozen: Sequence[str]) -> None:
    """Refuse a frozen group that no stage knows (checked before the minutes-long head fit).
    A group this model has no parameters in (the scene projector with llm_input='none') is
    known, and freezing it does nothing."""
    from voxafford_core.modeling.voxafford import STAGE_GROUPS

    known = set(model.parameter_groups()) | set(STAGE_GROUPS[1]) | set(STAGE_GROUPS[2])
    unknown = sorted(set(frozen) - known)
    if unknown:
        raise ValueError(
            f"stage{stage}.frozen_groups has unknown groups {unknown}; known: {sorted(known)}"
        )


def _trainable(model, stage: int, sc: StageConfig) -> tuple[list, dict[int, float]]:
    """Freeze what ``stage`` and ``sc.frozen_groups`` keep fixed; the parameters left to train
    and the learning-rate scale of those on the query path and the injection."""
    model.freeze_for_stage(stage)
    groups_now = model.parameter_groups()
    for name in sc.frozen_groups:
        for _, p in groups_now.get(name, ()):
            p.requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad]
    scales = dict.fromkeys(QUERY_PATH, sc.query_lr_scale)
    scales["injection"] = sc.injection_lr_scale or sc.query_lr_scale
    lr_scales = {
        id(p): scales[group]
        for group, named in groups_now.items()
        if group in scales
        for _, p in named
        if p.requires_grad
    }
    return params, lr_scales


def _model_spec(cfg: TrainConfig, model, accelerator, stage: int) -> StageSpec:
    """Stage 1 or 2 of the model: its data, its starting fits and what it trains."""
    data = _StageData(cfg, stage, model.config.num_points)
    sc = data.sc
    part_prompts = raw_targets = teachers = None
    if stage == 2:
        part_prompts, raw_targets, teachers = _stage2_teachers(cfg, data, accelerator)
    if stage == 1 and sc.prompt == "part_embedding":
        return _part_prompt_spec(cfg, model, accelerator, sc, data.items, data.groups, data.draw)
    if sc.prompt != "llm":
        raise ValueError(f"stage{stage}.prompt must be 'llm' (only stage 1 takes part_embedding)")
    _calibrate_token_projection(cfg, model, accelerator, data)
    _check_frozen_groups(model, stage, sc.frozen_groups)
    if stage == 2 and sc.fit_prompt_head:
        _fit_prompt_head(cfg, model, accelerator, data, part_prompts, raw_targets, teachers)
    params, lr_scales = _trainable(model, stage, sc)

    def load(d):
        model.load_trainable_state_dict(d, source=f"stage{stage} state")

    return StageSpec(
        name=f"stage{stage}",
        index=stage,
        module=model,
        params=params,
        config=sc,
        compute=_MaskStep(cfg, data, accelerator, teachers),
        state=model.trainable_state_dict,
        load_state=load,
        lr_scales=lr_scales,
    )


def _part_prompt_spec(cfg, model, accelerator, sc, items, groups, draw) -> StageSpec:
    """Stage 1 with a learned prompt per part (``stage1.prompt = part_embedding``)."""
    parts = sorted({it.part for it in items})
    part_index = {p: i for i, p in enumerate(parts)}
    model.freeze_for_stage(1)
    seg = PartPromptSegmenter(
        point_backbone=model.point_backbone,
        decoder=model.decoder,
        num_parts=len(parts),
        dim=model.config.decoder.dim,
    )
    if sc.prompt_teacher:
        _start_part_prompts(seg, parts, load_part_prompts(sc.prompt_teacher))
    rank, world = accelerator.process_index, accelerator.num_processes

    def compute(module, step, gen):
        picked = batch_indices(
            len(groups), sc.batch_size, step, seed=cfg.seed, stage=1, rank=rank, world=world
        )
        pts, _, target, scene_index, chosen = draw(picked, gen)
        dev = accelerator.device
        ids = torch.tensor([part_index[items[i].part] for i in chosen], device=dev)
        target = target.to(dev)
        return _mask_objective(module(pts.to(dev), ids, scene_index.to(dev)), target, sc)

    return StageSpec(
        name="stage1",
        index=1,
        module=seg,
        params=list(seg.parameters()),
        config=sc,
        compute=compute,
        state=lambda: _tensor_state(seg),
        load_state=lambda d: _load_module_state(seg, d, "stage1 state"),
        on_finish=lambda stage_dir: save_part_prompts(
            stage_dir / PART_PROMPTS_FILE,
            PartPrompts(parts, seg.part_prompt.weight, seg.norm.weight, seg.norm.bias),
        ),
    )


def _start_part_prompts(seg, parts: list[str], start: PartPrompts) -> None:
    """Continue an earlier stage 1: its prompts (and LayerNorm) for the parts both runs know;
    a part it did not have keeps its fresh start."""
    if seg.norm.weight.shape != start.norm_weight.shape:
        raise ValueError(
            f"stage1.prompt_teacher: prompts of width {start.norm_weight.shape[0]}, "
            f"the decoder takes {seg.norm.weight.shape[0]}"
        )
    table = start.raw_table()
    with torch.no_grad():
        for i, name in enumerate(parts):
            if name in table:
                seg.part_prompt.weight[i].copy_(table[name])
        seg.norm.weight.copy_(start.norm_weight)
        seg.norm.bias.copy_(start.norm_bias)


@dataclasses.dataclass
class PartPrompts:
    """Stage 1's learned part prompts: ``raw (P, D)`` rows before the LayerNorm whose affine
    parameters are ``norm_weight`` / ``norm_bias (D,)``, one row per name in ``parts``."""

    parts: list[str]
    raw: torch.Tensor
    norm_weight: torch.Tensor
    norm_bias: torch.Tensor

    def raw_table(self) -> dict[str, torch.Tensor]:
        return {name: self.raw[i] for i, name in enumerate(self.parts)}

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        """Prompts as the decoder received them in stage 1: ``LayerNorm(x)``."""
        return F.layer_norm(x, self.norm_weight.shape, self.norm_weight, self.norm_bias)


def save_part_prompts(path: Path, prompts: PartPrompts) -> None:
    """Write stage 1's part prompts (:class:`PartPrompts`) to a safetensors file."""
    from safetensors.torch import save_file

    if prompts.raw.dim() != 2 or prompts.raw.shape[0] != len(prompts.parts):
        raise ValueError(f"{len(prompts.parts)} part names for prompts {tuple(prompts.raw.shape)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {
        k: getattr(prompts, k).detach().float().cpu().contiguous()
        for k in ("raw", "norm_weight", "norm_bias")
    }
    save_file(tensors, str(path), metadata={"parts": json.dumps(list(prompts.parts))})


def load_part_prompts(path: str | Path) -> PartPrompts:
    """The part prompts :func:`save_part_prompts` wrote."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} does not exist; it is written by stage 1 with prompt: part_embedding"
        )
    try:
        with safe_open(str(path), framework="pt") as f:
            parts = json.loads((f.metadata() or {})["parts"])
            raw, w, b = (f.get_tensor(k) for k in ("raw", "norm_weight", "norm_bias"))
    except Exception as exc:  # a corrupt file of any kind gets one clear error
        raise ValueError(f"{path} is not a part-prompt file: {exc}") from exc
    if raw.dim() != 2 or raw.shape[0] != len(parts) or not w.shape == b.shape == raw.shape[1:]:
        raise ValueError(
            f"{path}: {len(parts)} part names, prompts {tuple(raw.shape)}, norm {tuple(w.shape)}"
        )
    return PartPrompts(list(parts), raw, w, b)


# ------------------------------------------------------------------------------------ driver


def _stage_done(out: Path, stage: int) -> bool:
    return (out / f"stage{stage}" / MODEL_DIR / "model.safetensors").is_file()


def _load_checkpoint_weights(model, directory: Path) -> None:
    from safetensors.torch import load_file

    path = directory / "model.safetensors"
    state = load_file(str(path))
    if not list(model.scene_projector.parameters()):
        # A run with llm_input='none' may start from one with scene input (its stage 1, say):
        # the scene projector it has no use for is left out.
        state = {k: v for k, v in state.items() if not k.startswith("scene_projector.")}
    model.load_trainable_state_dict(state, source=str(path))


def run(cfg: TrainConfig, stages: Sequence[int] = STAGES, *, progress: bool = True) -> Path:
    """Run ``stages`` of ``cfg``; returns the directory of the final checkpoint."""
    from voxafford_core.build import build_voxafford
    from voxafford_core.checkpoint import save_checkpoint

    stages = sorted(set(stages))
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise ValueError(f"stages must be among {STAGES}, got {bad}")
    accelerator = make_accelerator(cfg)
    out = Path(cfg.output_dir)
    if accelerator.is_main_process:
        out.mkdir(parents=True, exist_ok=True)
        (out / "train_config.json").write_text(json.dumps(to_dict(cfg), indent=2) + "\n")
    log = JsonLog(out / "log.jsonl", accelerator.is_main_process)
    model = build_voxafford(cfg.preset, **cfg.model_overrides())
    torch.manual_seed(cfg.seed)  # the stage-0 heads are initialised from the global generator
    start_dir = None
    for j in range(stages[0] - 1, -1, -1):
        if _stage_done(out, j):
            start_dir = out / f"stage{j}" / MODEL_DIR
            break
    if start_dir is None and cfg.init_from:
        start_dir = Path(cfg.init_from)
    if start_dir is not None:
        accelerator.print(f"initialising from {start_dir}")
        _load_checkpoint_weights(model, start_dir)
    model.to(accelerator.device)
    common = dict(
        accelerator=accelerator,
        seed=cfg.seed,
        log_every=cfg.log_every,
        save_every=cfg.save_every,
        log=log,
        progress=progress,
        max_steps=cfg.max_steps_per_run,
    )
    for stage in stages:
        stage_dir = out / f"stage{stage}"
        if _stage_done(out, stage):
            accelerator.print(f"stage {stage} already finished in {stage_dir}; loading it")
            _load_checkpoint_weights(model, stage_dir / MODEL_DIR)
            continue
        if stage == 0:
            for enc in (model.voxel_encoder, model.point_encoder):
                enc.requires_grad_(True)
            finished = True
            for spec in stage0_specs(cfg, model, accelerator):
                spec.module.train()
                finished = finished and run_stage(spec, stage_dir=stage_dir / spec.name, **common)
            for enc in (model.voxel_encoder, model.point_encoder):
                enc.requires_grad_(False)
                enc.eval()
            model.freeze_for_stage(2)
        else:
            spec = _model_spec(cfg, model, accelerator, stage)
            finished = run_stage(spec, stage_dir=stage_dir, **common) if spec.config.steps else True
            model.freeze_for_stage(2)
        if not finished:
            accelerator.print(
                f"stage {stage} stopped after max_steps_per_run; resume with --resume {out}"
            )
            accelerator.end_training()
            return stage_dir / STATE_DIR
        accelerator.wait_for_everyone()
        if accelerator.is_main_process:
            save_checkpoint(model, stage_dir / MODEL_DIR)
            if stage != 0 and spec.on_finish is not None:
                spec.on_finish(stage_dir)
        accelerator.wait_for_everyone()
    final = out / MODEL_DIR
    if accelerator.is_main_process:
        save_checkpoint(model.eval(), final)
    accelerator.wait_for_everyone()
    accelerator.end_training()
    return final


def _parse(argv: Sequence[str] | None) -> tuple[TrainConfig, list[int]]:
    parser = argparse.ArgumentParser(
        prog="python -m voxafford_core.training.train", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--config", help="YAML or JSON file of TrainConfig fields (configs/small.yaml)"
    )
    parser.add_argument(
        "--stage", default="all", choices=["0", "1", "2", "all"], help="which stage(s) to run"
    )
    parser.add_argument(
        "--resume", help="continue the run in this output directory from its last state"
    )
    parser.add_argument("--output", help="output directory (overrides output_dir)")
    parser.add_argument(
        "overrides", nargs="*", help="key=value overrides, dotted for nested: stage2.steps=50"
    )
    args = parser.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    if args.resume and args.output and Path(args.resume) != Path(args.output):
        parser.error(
            "--resume continues in its own directory; do not also pass a different --output"
        )
    if args.resume:
        if not Path(args.resume).is_dir():
            parser.error(f"--resume {args.resume}: no such run directory")
        cfg = dataclasses.replace(cfg, output_dir=args.resume)
    elif args.output:
        cfg = dataclasses.replace(cfg, output_dir=args.output)
    if not cfg.data_dir:
        parser.error("data_dir is not set; put it in the config or pass data_dir=DIR")
    stages = list(STAGES) if args.stage == "all" else [int(args.stage)]
    return cfg, stages


def main(argv: Sequence[str] | None = None) -> None:
    cfg, stages = _parse(argv)
    final = run(cfg, stages)
    print(json.dumps({"checkpoint": str(final)}))


if __name__ == "__main__":
    main()
