"""The training loop shared by every stage: Accelerate, resumable state, logs, seeds.

A stage's resumable state lives in ``OUTPUT/stage{k}/state/``: ``weights.safetensors`` (what
the stage changes), ``optimizer.pt`` (``torch.save`` of the optimizer's state dict, read back
with ``weights_only=True``) and ``state.json`` (the step). The learning rate is a function of
the step and every step reseeds torch from ``(seed, stage, step, rank)``, so stopping and
resuming gives the same weights as an uninterrupted run.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from voxafford_core.training.config import StageConfig

STATE_DIR = "state"
WEIGHTS_FILE = "weights.safetensors"
OPTIMIZER_FILE = "optimizer.pt"
STATE_FILE = "state.json"


def lr_at(step: int, *, lr: float, steps: int, warmup: int, min_ratio: float) -> float:
    """Linear warm-up for ``warmup`` steps, then cosine decay to ``lr * min_ratio`` at ``steps``."""
    if warmup and step < warmup:
        return lr * (step + 1) / warmup
    span = max(1, steps - warmup)
    progress = min(1.0, (step - warmup) / span)
    return lr * (min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress)))


def step_seed(seed: int, stage: int, step: int, rank: int) -> int:
    """The torch seed of one step of one process (dropout, point subsampling)."""
    return (((seed * 1_000_003 + stage) * 1_000_033 + step) * 1_009 + rank) % (2**63 - 1)


@dataclass
class StageSpec:
    """One stage for :func:`run_stage`.

    ``compute(module, step, generator)`` returns ``(loss, logs)``; ``module`` is the prepared
    (possibly DDP-wrapped) ``module``. ``state()`` / ``load_state(d)`` give and restore what
    the stage changes, as a flat tensor dict. ``lr_scales`` optionally maps some of ``params``
    (by identity) to a factor on the stage's learning rate. ``on_finish(stage_dir)``, if
    given, writes what else the finished stage leaves behind (main process only).
    """

    name: str
    index: int
    module: nn.Module
    params: list[nn.Parameter]
    config: StageConfig
    compute: Callable[[nn.Module, int, torch.Generator], tuple[torch.Tensor, dict[str, float]]]
    state: Callable[[], dict[str, torch.Tensor]]
    load_state: Callable[[dict[str, torch.Tensor]], None]
    lr_scales: dict[int, float] = field(default_factory=dict)
    on_finish: Callable[[Path], None] | None = None

    def param_groups(self) -> list[dict]:
        """AdamW parameter groups, one per learning-rate factor, in a fixed order."""
        by_scale: dict[float, list[nn.Parameter]] = {}
        for p in self.params:
            by_scale.setdefault(self.lr_scales.get(id(p), 1.0), []).append(p)
        return [{"params": ps, "lr_scale": s} for s, ps in sorted(by_scale.items())]


class JsonLog:
    """Appends one JSON object per line to ``path`` (main process only)."""

    def __init__(self, path: Path, enabled: bool) -> None:
        self.path, self.enabled = path, enabled
        if enabled:
            path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, record: dict) -> None:
        if self.enabled:
            with self.path.open("a") as f:
                f.write(json.dumps(record) + "\n")


def save_state(
    directory: Path, step: int, weights: dict[str, torch.Tensor], optimizer: torch.optim.Optimizer
) -> None:
    """Write a resumable state (weights, optimizer, step) atomically enough: JSON goes last."""
    from safetensors.torch import save_file

    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in weights.items()}
    save_file(tensors, str(directory / WEIGHTS_FILE))
    torch.save(optimizer.state_dict(), directory / OPTIMIZER_FILE)
    (directory / STATE_FILE).write_text(json.dumps({"step": step}) + "\n")


def load_state(directory: Path) -> tuple[int, dict[str, torch.Tensor], dict] | None:
    """``(step, weights, optimizer state)`` from :func:`save_state`, or ``None`` if absent."""
    from safetensors.torch import load_file

    if not (directory / STATE_FILE).is_file():
        return None
    step = int(json.loads((directory / STATE_FILE).read_text())["step"])
    weights = load_file(str(directory / WEIGHTS_FILE))
    optim = torch.load(directory / OPTIMIZER_FILE, map_location="cpu", weights_only=True)
    return step, weights, optim


def run_stage(
    spec: StageSpec,
    *,
    accelerator,
    stage_dir: Path,
    seed: int,
    log_every: int,
    save_every: int,
    log: JsonLog,
    progress: bool = True,
    max_steps: int = 0,
) -> bool:
    """Optimise ``spec`` for ``spec.config.steps`` steps, resuming from ``stage_dir/state``.

    With ``max_steps`` it stops (after saving its state) once it has done that many steps in
    this call. Returns whether the stage is finished.
    """
    from tqdm import tqdm

    cfg = spec.config
    optimizer = torch.optim.AdamW(spec.param_groups(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start = 0
    resumed = load_state(stage_dir / STATE_DIR)
    if resumed is not None:
        start, weights, optim_state = resumed
        spec.load_state(weights)
        optimizer.load_state_dict(optim_state)
        accelerator.print(f"[{spec.name}] resuming at step {start} from {stage_dir / STATE_DIR}")
    if start >= cfg.steps:
        return True
    stop = min(cfg.steps, start + max_steps) if max_steps else cfg.steps
    module, optimizer = accelerator.prepare(spec.module, optimizer)
    rank = accelerator.process_index
    bar = tqdm(
        total=cfg.steps,
        initial=start,
        desc=spec.name,
        disable=not (progress and accelerator.is_main_process),
        dynamic_ncols=True,
    )
    window: dict[str, list[float]] = {}
    t0 = time.time()
    for step in range(start, stop):
        seed_now = step_seed(seed, spec.index, step, rank)
        torch.manual_seed(seed_now)
        generator = torch.Generator().manual_seed(seed_now)
        lr = lr_at(
            step, lr=cfg.lr, steps=cfg.steps, warmup=cfg.warmup_steps, min_ratio=cfg.lr_min_ratio
        )
        for group in optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        module.train()
        loss, logs = spec.compute(module, step, generator)
        accelerator.backward(loss)
        if cfg.grad_clip > 0:
            accelerator.clip_grad_norm_(spec.params, cfg.grad_clip)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        logs = {"loss": float(loss.detach()), **logs}
        for k, v in logs.items():
            window.setdefault(k, []).append(v)
        bar.update(1)
        bar.set_postfix(loss=f"{logs['loss']:.4f}")
        done = step + 1
        if done % log_every == 0 or done == cfg.steps:
            means = {k: sum(v) / len(v) for k, v in window.items()}
            record = {
                "stage": spec.name,
                "step": done,
                "lr": lr,
                "elapsed_s": round(time.time() - t0, 1),
                **means,
            }
            log.write(record)
            accelerator.print(json.dumps(record))
            window = {}
        if done % save_every == 0 or done == stop:
            accelerator.wait_for_everyone()
            if accelerator.is_main_process:
                save_state(
                    stage_dir / STATE_DIR,
                    done,
                    spec.state(),
                    optimizer.optimizer if hasattr(optimizer, "optimizer") else optimizer,
                )
            accelerator.wait_for_everyone()
    bar.close()
    return stop == cfg.steps
