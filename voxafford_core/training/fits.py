"""Least-squares starts of the query path, fitted on training queries before stage 2.

Data-dependent initialisations, as a linear probe before fine-tuning (LP-FT): the token
projection's standardisation (:func:`calibrate_token_projection`), the prompt head
(:func:`fit_prompt_head` on :func:`prompt_head_features`) and the fusion's W_j
(:func:`fit_fusion` on :func:`fusion_fit_features`), each ridge chosen on held-out shapes
(:func:`choose_ridge`). Every function takes the model and changes only its parameters and
buffers; the model's forward pass is that of paper Fig. 2 either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from voxafford_core.modeling.voxafford import VoxAfford

RIDGES = (1e-3, 1e-2, 1e-1, 1.0, 10.0)  # candidate ridges of the prompt-head fit, relative


def ridge_regression(
    features: torch.Tensor, targets: torch.Tensor, ridge: float, *, intercept: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """``weight (D, F)``, ``bias (D,)`` (float64) minimising ``|f W^T + b - y|^2 + λ|W|^2`` for
    ``features (Q, F)`` and ``targets (Q, D)``, with ``λ = ridge`` x the mean feature variance
    (without ``intercept``: b = 0 and the mean square in place of the variance)."""
    f, y = features.double(), targets.to(features.device).double()
    f_mean, y_mean = f.mean(0), y.mean(0)
    if not intercept:
        f_mean, y_mean = torch.zeros_like(f_mean), torch.zeros_like(y_mean)
    fc, yc = f - f_mean, y - y_mean
    gram = fc.T @ fc
    eye = torch.eye(gram.shape[0], dtype=gram.dtype, device=gram.device)
    gram += ridge * gram.diagonal().mean().clamp_min(1e-12) * eye
    weight = torch.linalg.solve(gram, fc.T @ yc).T
    return weight, y_mean - weight @ f_mean


def choose_ridge(
    features, targets, shape_of, part_prompts, *, base=None, intercept=True
) -> tuple[float, dict]:
    """The ridge of RIDGES with the lowest alignment on held-out shapes (a fifth of them), for
    prompts ``base + f W^T (+ b)`` fitted to ``targets`` (``base``: what the fit adds to, 0 by
    default). With a ``base`` the table also holds ``"none"``, its alignment alone."""
    held = shape_of % 5 == 0
    if held.all() or not held.any():
        return RIDGES[len(RIDGES) // 2], {}
    target_prompts = part_prompts.normalise(targets[held].float())

    def alignment(fit):
        return round(float((part_prompts.normalise(fit) - target_prompts).pow(2).mean()), 3)

    table = {}
    if base is None:
        base = torch.zeros_like(targets, dtype=torch.float32)
    else:
        base = base.float()
        table["none"] = alignment(base[held])

    residuals = targets.float() - base
    for ridge in RIDGES:
        weight, bias = ridge_regression(
            features[~held], residuals[~held], ridge, intercept=intercept
        )
        table[ridge] = alignment(base[held] + (features[held].double() @ weight.T + bias).float())
    return min((r for r in table if r != "none"), key=table.get), table


@torch.no_grad()
def calibrate_token_projection(
    model: VoxAfford, points: torch.Tensor, instructions: Sequence[str], scene_index: torch.Tensor
) -> bool:
    """Measure the standardisation of the model's ``TokenProjection`` on training queries
    (``points (B, N, 3)``, one scene index per instruction), once; returns whether it ran."""
    if bool(model.token_projection.calibrated):
        return False
    scene = model.encode_scene(points).select(scene_index.to(points.device))
    suffix = model.language_model.suffix_batch(
        list(instructions), truncate_after_aff=True, device=points.device
    )
    hidden, _ = model.affordance_tokens(scene, suffix)
    model.token_projection.calibrate(model.language_model.gather_aff(hidden, suffix.aff_positions))
    return True


@torch.no_grad()
def prompt_head_features(
    model: VoxAfford,
    points: torch.Tensor,
    instructions: Sequence[str],
    scene_index: torch.Tensor,
    *,
    per_token: bool = False,
) -> torch.Tensor:
    """The token projection's hidden features of each query, averaged over its K tokens
    ``(Q, hidden)``: ``mean_j T_j`` is an affine map of them (see :func:`fit_prompt_head`).
    With ``per_token`` each token's ``(Q, K, hidden)``: the projection's last layer maps
    them to T."""
    scene = model.encode_scene(points).select(scene_index.to(points.device))
    suffix = model.language_model.suffix_batch(
        list(instructions), truncate_after_aff=True, device=points.device
    )
    hidden, _ = model.affordance_tokens(scene, suffix)
    states = model.language_model.gather_aff(hidden, suffix.aff_positions)
    features = model.token_projection.hidden_features(states)
    return features if per_token else features.mean(dim=1)


@torch.no_grad()
def fit_prompt_head(
    model: VoxAfford,
    features: torch.Tensor,
    targets: torch.Tensor,
    norm_weight: torch.Tensor,
    norm_bias: torch.Tensor,
    *,
    ridge: float = 1e-2,
    aggregation_share: float = 0.0,
) -> float:
    """Initialise the prompt head by least squares so that each query's p_aff starts near
    ``LayerNorm(target)`` (a linear probe fitted before fine-tuning, as LP-FT does).

    ``features (Q, hidden)`` come from :func:`prompt_head_features`; ``targets (Q, D)`` are
    pre-normalisation prompts (stage 1's part prompts) and ``norm_weight`` / ``norm_bias
    (D,)`` the affine part of their LayerNorm. The token projection's last layer becomes
    the ridge solution from the features to the targets (``ridge`` relative to the mean
    feature variance); the prompt's ``f_q`` and token aggregation are reset so that
    ``p_aff = LayerNorm(mean_j T_j)`` while the fusion is the identity, the aggregation
    carrying ``aggregation_share`` of it (:meth:`AffordancePrompt.reset_to_identity`; 0: a
    zero aggregation). Returns the relative residual of the fit on these queries.
    """
    dim = model.config.decoder.dim
    if features.dim() != 2 or targets.shape != (features.shape[0], dim):
        raise ValueError(
            f"need features (Q, hidden) and targets (Q, {dim}), got "
            f"{tuple(features.shape)} and {tuple(targets.shape)}"
        )
    if features.shape[0] < 2 or not (
        torch.isfinite(features).all() and torch.isfinite(targets).all()
    ):
        raise ValueError("fit_prompt_head needs at least two finite queries")
    weight, bias = ridge_regression(features, targets, ridge)
    last = model.token_projection.mlp.layers[-1]
    last.weight.copy_(weight.to(last.weight))
    last.bias.copy_(bias.to(last.bias))
    model.prompt.reset_to_identity(norm_weight, norm_bias, share=aggregation_share)
    y = targets.to(weight)
    fit = features.to(weight) @ weight.T + bias
    return float((fit - y).norm() / (y - y.mean(0)).norm().clamp_min(1e-12))


@torch.no_grad()
def fusion_fit_features(
    model: VoxAfford, points: torch.Tensor, tokens: torch.Tensor, scene_index: torch.Tensor
) -> torch.Tensor:
    """``alpha_j g_j / K`` ``(Q, K, D)`` for tokens T ``(Q, K, D)`` over ``points (B, N,
    3)``: times the aggregation share and W_j, what the fusion adds to the prompt while the
    prompt is at its reset (:func:`fit_prompt_head`, :func:`fit_fusion`)."""
    memory = model.encode_scene(points).memory.select(scene_index.to(points.device))
    retrieved = model.fusion.retrieve(tokens, memory)
    alpha = model.fusion.gate_values(tokens, retrieved)
    return alpha.unsqueeze(-1) * retrieved / tokens.shape[1]


@torch.no_grad()
def fit_fusion(
    model: VoxAfford,
    features: torch.Tensor,
    residuals: torch.Tensor,
    *,
    share: float,
    ridge: float = 1e-1,
) -> float:
    """Initialise the fusion's ``W_j`` by least squares so that what it adds to the prompt
    starts at ``residuals (Q, D)``, each query's target minus its fitted prompt before
    normalisation (:func:`fit_prompt_head`, whose token aggregation must carry ``share >
    0``: with the prompt at that reset, p_aff = LayerNorm(mean_j T_j + share sum_j
    features_j W_j^T)). ``features (Q, K, D)`` from :func:`fusion_fit_features`. Returns
    the relative residual of the fit on these queries.
    """
    ab = model.config.ablation
    if not ab.use_fusion or ab.prompt_tokens != "enhanced":
        raise ValueError("fit_fusion needs the fusion on and the prompt built from T_hat")
    if not 0.0 < share < 1.0:
        raise ValueError(f"fit_fusion needs a token-aggregation share in (0, 1), got {share}")
    q, k, d = features.shape
    if k != len(model.fusion.W) or residuals.shape != (q, d) or q < 2:
        raise ValueError(
            f"need features (Q >= 2, {len(model.fusion.W)}, D) and residuals (Q, D), got "
            f"{tuple(features.shape)} and {tuple(residuals.shape)}"
        )
    x = share * features.reshape(q, k * d)
    weight, _ = ridge_regression(x, residuals, ridge, intercept=False)
    for j, w in enumerate(model.fusion.W):
        w.weight.copy_(weight[:, j * d : (j + 1) * d].to(w.weight))
    y = residuals.to(weight)
    return float((x.to(weight) @ weight.T - y).norm() / y.norm().clamp_min(1e-12))


def fit_token_projection(
    model: VoxAfford,
    states: torch.Tensor,
    target_index: torch.Tensor,
    targets: torch.Tensor,
    group_of: torch.Tensor,
    norm_weight: torch.Tensor,
    norm_bias: torch.Tensor,
    *,
    steps: int,
    lr: float = 1e-3,
    batch_size: int = 128,
    weight_decay: float = 1e-4,
    aggregation_share: float = 0.0,
    seed: int = 0,
    progress=None,
) -> dict[str, float]:
    """Train the token projection (both layers of its MLP) on many training instructions'
    affordance-token states, text only, so that each instruction's prompt starts at the
    stage-1 prompt of its affordance's parts; then reset the prompt as :func:`fit_prompt_head`
    does (``p_aff = LayerNorm(mean_j T_j)`` while the fusion is the identity, the token
    aggregation carrying ``aggregation_share`` of it).

    ``states (Q, K, H)`` are the LLM's states at the K affordance tokens of Q instructions
    (they depend on the instruction alone when the LLM reads no point tokens);
    ``target_index (Q,)`` each one's row of ``targets (M, D)``, the raw (pre-LayerNorm)
    prompts, one per distinct part set; ``group_of (M,)`` each target's category. The loss
    is the mean squared error of ``mean_j T_j`` to its target, relative to the targets'
    variance, minimised by AdamW with a cosine schedule (a cross-entropy among the category's
    targets added to it gave the same nearest-target accuracy on other draws of the grammar
    and prompts farther from their targets). Returns ``{"loss", "accuracy"}``: the final
    loss and the share of the instructions whose prompt, after the LayerNorm, is nearest
    their own target among their category's.
    """
    q = states.shape[0]
    shapes_ok = states.dim() == 3 and target_index.shape == (q,) and targets.dim() == 2
    if not shapes_ok or group_of.shape != targets.shape[:1]:
        raise ValueError(
            f"need states (Q, K, H), target_index (Q,), targets (M, D) and group_of (M,), got "
            f"{tuple(states.shape)}, {tuple(target_index.shape)}, {tuple(targets.shape)}, "
            f"{tuple(group_of.shape)}"
        )
    if q < 2 or steps < 1:
        raise ValueError(f"fit_token_projection needs Q >= 2 instructions and steps >= 1, got {q}")
    if not (torch.isfinite(states).all() and torch.isfinite(targets).all()):
        raise ValueError("fit_token_projection needs finite states and targets")
    projection = model.token_projection
    dev = projection.mean.device
    states, target_index = states.to(dev).float(), target_index.to(dev)
    targets, group_of = targets.to(dev).float(), group_of.to(dev)
    norm = (norm_weight.to(dev).float(), norm_bias.to(dev).float())

    def normalise(x):
        return torch.nn.functional.layer_norm(x, (x.shape[-1],), *norm)

    target_prompts = normalise(targets)
    scale = targets.var(0).mean().clamp_min(1e-12)

    def prompts(rows):
        return projection(states[rows]).mean(dim=1)

    params = list(projection.mlp.parameters())
    was = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(True)
    train_prompt_projection(
        prompts,
        params,
        target_index,
        targets,
        steps=steps,
        lr=lr,
        batch_size=batch_size,
        weight_decay=weight_decay,
        seed=seed,
        progress=progress,
    )
    for p, w in zip(params, was):
        p.requires_grad_(w)
    with torch.no_grad():
        losses, hits = [], 0
        for start in range(0, q, 1024):
            rows = torch.arange(start, min(start + 1024, q), device=dev)
            raw = prompts(rows)
            losses.append(float(prompt_loss(raw, targets[target_index[rows]], scale)) * len(rows))
            nearest = nearest_own_target(
                normalise(raw), target_index[rows], target_prompts, group_of
            )
            hits += int(nearest.sum())
        model.prompt.reset_to_identity(norm_weight, norm_bias, share=aggregation_share)
    return {"loss": sum(losses) / q, "accuracy": hits / q}


def prompt_loss(raw: torch.Tensor, target: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """The text fit's loss: the squared error of raw prompts to their targets, relative to
    ``scale`` (the targets' variance)."""
    return (raw - target).pow(2).mean() / scale


def train_prompt_projection(
    prompts,
    params: Sequence[torch.nn.Parameter],
    target_index: torch.Tensor,
    targets: torch.Tensor,
    *,
    steps: int,
    lr: float = 1e-3,
    batch_size: int = 128,
    weight_decay: float = 1e-4,
    seed: int = 0,
    progress=None,
) -> None:
    """The text fit's optimisation: ``params`` by AdamW with a cosine schedule to zero so that
    ``prompts(rows)``, the raw prompts ``(B, D)`` of instructions ``rows``, approach their
    targets ``targets[target_index[rows]]`` (:func:`prompt_loss`), on random batches of
    ``batch_size`` of the ``len(target_index)`` instructions (``seed``)."""
    q, dev = len(target_index), target_index.device
    scale = targets.var(0).mean().clamp_min(1e-12)
    optimiser = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    gen = torch.Generator().manual_seed(seed)
    for step in range(steps):
        lr_now = lr * 0.5 * (1.0 + math.cos(math.pi * step / steps))  # cosine to zero
        for group in optimiser.param_groups:
            group["lr"] = lr_now
        rows = torch.randint(q, (min(batch_size, q),), generator=gen).to(dev)
        loss = prompt_loss(prompts(rows), targets[target_index[rows]], scale)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        if progress is not None:
            progress(step, float(loss.detach()))


def nearest_own_target(
    prompts: torch.Tensor, target_index: torch.Tensor, targets: torch.Tensor, group_of: torch.Tensor
) -> torch.Tensor:
    """Whether each of ``prompts (Q, D)`` is nearest its own target ``targets[target_index]``
    among the targets ``(M, D)`` of its category (``group_of (M,)``), as ``(Q,)`` booleans;
    prompts and targets as the decoder reads them (after the LayerNorm)."""
    dist = torch.cdist(prompts, targets)
    other = group_of[None, :] != group_of[target_index][:, None]
    return dist.masked_fill(other, float("inf")).argmin(dim=1) == target_index
