"""What the voxel-token fusion contributes to a trained model, measured inside that model.

On held-out procedural shapes (generated here; seed 1000 was never used in training), full
view: the compatibility gates alpha_j and how far the fusion moves each affordance token
(|T_hat_j - T_j| / |T_j|), then the instance-level mIoU^i of the same model with its fusion on
and switched off at test time (W_j = 0, so T_hat = T), paired instance by instance with a 95 %
bootstrap over clouds. Both with queries that name the object ("... this mug?") and with "the
object" in its place (``evaluate --unnamed``), where the category has to come from the geometry.
A difference inside its interval means the model does not use what the fusion retrieves.

    PYTHONPATH=. python bench/fusion_probe.py [--checkpoint DIR] [--shapes-per-class 1]
        [--split open] [--threads 2]

Prints a table, then as the last line one JSON object ``{"gate": [...], "token_shift": [...],
"named": {"on", "off", "diff", "low", "high"}, "unnamed": {...}}`` (mIoU^i in percent).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile

import numpy as np
import torch

from voxafford_core.compare import compare, instance_key
from voxafford_core.data.generate import GeneratorConfig, generate
from voxafford_core.evaluate import evaluate, load_clouds, query_texts
from voxafford_core.predictor import AffordancePredictor


@contextlib.contextmanager
def fusion_off(model):
    """The model with its fusion's W_j at zero (T_hat = T) inside the block."""
    saved = [w.weight.detach().clone() for w in model.fusion.W]
    with torch.no_grad():
        for w in model.fusion.W:
            w.weight.zero_()
    try:
        yield model
    finally:
        with torch.no_grad():
            for w, s in zip(model.fusion.W, saved):
                w.weight.copy_(s)


@torch.no_grad()
def fusion_state(model, clouds, split: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean gate alpha_j and relative token shift |T_hat_j - T_j| / |T_j| over every query."""
    alphas, shifts = [], []
    rng = np.random.default_rng(0)
    for cloud in clouds:
        keep = rng.permutation(len(cloud.points))[: model.config.num_points]
        pts = torch.from_numpy(np.asarray(cloud.points[keep], dtype=np.float32))[None]
        scene = model.encode_scene(pts)
        texts = [g[0] for g in query_texts(cloud.category, split, {}, 0, cloud.position)]
        tokens = model.instruction_tokens(scene, texts)
        enhanced, alpha = model.fusion(tokens, scene.memory.expand(len(texts)))
        alphas.append(alpha.numpy())
        shifts.append(((enhanced - tokens).norm(dim=-1) / tokens.norm(dim=-1)).numpy())
    return np.concatenate(alphas).mean(0), np.concatenate(shifts).mean(0)


def paired(on: list[dict], off: list[dict]) -> dict[str, float]:
    """mIoU^i with the fusion on and off, their difference and its 95 % interval."""
    row = compare(*({instance_key(r): r["iou"] for r in recs} for recs in (on, off)))[-1]
    return {"on": row.a, "off": row.b, "diff": row.diff, "low": row.low, "high": row.high}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default=None, help="model directory (default: shipped)")
    parser.add_argument("--shapes-per-class", type=int, default=1, help="held-out shapes each")
    parser.add_argument("--split", default="open", choices=("open", "closed"))
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    predictor = AffordancePredictor.from_checkpoint(args.checkpoint)
    model = predictor.model
    if not model.config.ablation.use_fusion:
        raise SystemExit("this checkpoint has no fusion (use_fusion: false): nothing to probe")
    with tempfile.TemporaryDirectory() as tmp:
        generate(
            GeneratorConfig(
                out=tmp,
                seed=1000,
                shapes_per_class=args.shapes_per_class,
                val_fraction=1.0,
                views_per_shape=1,
                progress=False,
            )
        )
        clouds = load_clouds(tmp, "full")
    gate, shift = fusion_state(model, clouds, args.split)
    results = {
        "gate": [round(float(g), 4) for g in gate],
        "token_shift": [round(float(x), 5) for x in shift],
    }
    for mode, name_object in (("named", True), ("unnamed", False)):
        _, on = evaluate(
            predictor, clouds, split=args.split, name_object=name_object, progress=False
        )
        with fusion_off(model):
            _, off = evaluate(
                predictor, clouds, split=args.split, name_object=name_object, progress=False
            )
        results[mode] = paired(on, off)
    print(f"{len(clouds)} held-out clouds, {args.split}-set queries, full view")
    print(f"gate alpha_j per token:        {', '.join(f'{g:.4f}' for g in gate)}")
    print(f"|T_hat - T| / |T| per token:   {', '.join(f'{s:.5f}' for s in shift)}")
    print("| queries | mIoU^i fusion on | fusion off | on - off | 95 % CI |")
    print("| --- | ---: | ---: | ---: | --- |")
    for mode in ("named", "unnamed"):
        r = results[mode]
        print(
            f"| {mode} | {r['on']:.2f} | {r['off']:.2f} | {r['diff']:+.2f} "
            f"| [{r['low']:+.2f}, {r['high']:+.2f}] |"
        )
    for mode in ("named", "unnamed"):
        results[mode] = {k: round(v, 3) for k, v in results[mode].items()}
    print(json.dumps(results))


if __name__ == "__main__":
    main()
