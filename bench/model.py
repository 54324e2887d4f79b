"""Benchmark the ``small`` preset on this machine's CPU (random, untrained weights are fine).

Prints a table, then as the last line one JSON object with ``set_scene_ms``, ``query_ms``,
``query_batch8_ms``, ``peak_rss_mb`` and ``single_pass_vs_generate`` (how many times faster the
single forward pass over the fixed answer is than token-by-token generation of that answer).
Goal (issue 3): query < 150 ms median, set_scene < 300 ms, for a 2048-point object on 2 cores.

    PYTHONPATH=. python bench/model.py [--preset small] [--points 2048] [--repeats 10]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import time

import numpy as np
import torch

from voxafford_core.modeling.language_model import default_answer
from voxafford_core.predictor import AffordancePredictor

QUERIES = [
    "grasp the mug by its handle",
    "where would you pour from",
    "which part can contain liquid",
    "lift it",
    "what can I hold",
    "support the object",
    "wrap your hand around it",
    "push it",
]


def mug_points(n: int, seed: int = 0) -> np.ndarray:
    """A mug-like cloud: an open cylinder with a bottom and a torus handle, ``(n, 3)`` metres."""
    rng = np.random.default_rng(seed)
    n_body, n_handle = int(n * 0.8), n - int(n * 0.8)
    theta = rng.uniform(0, 2 * np.pi, n_body)
    z = rng.uniform(0, 0.1, n_body)
    body = np.stack([0.04 * np.cos(theta), 0.04 * np.sin(theta), z], axis=1)
    u, v = rng.uniform(0, 2 * np.pi, n_handle), rng.uniform(0, 2 * np.pi, n_handle)
    r_big, r_small = 0.025, 0.006
    handle = np.stack(
        [
            0.055 + (r_big + r_small * np.cos(v)) * np.cos(u),
            r_small * np.sin(v),
            0.05 + (r_big + r_small * np.cos(v)) * np.sin(u),
        ],
        axis=1,
    )
    return np.concatenate([body, handle]).astype(np.float32)


CPU_MS: dict[int, list[float]] = {}


def timed(fn, repeats: int) -> list[float]:
    """Wall-clock ms per call; process CPU ms go to ``CPU_MS[id(result)]`` (shows contention)."""
    out, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        out.append((time.perf_counter() - t) * 1000)
        cpu.append((time.process_time() - c) * 1000)
    CPU_MS[id(out)] = cpu
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    ap.add_argument("--llm-layers", type=int, default=0, help="keep only N LLM layers (0: preset)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    t = time.perf_counter()
    overrides = {"language_model": {"max_layers": args.llm_layers}} if args.llm_layers else {}
    pred = AffordancePredictor.from_preset(args.preset, **overrides)
    build_s = time.perf_counter() - t
    pts = mug_points(args.points)
    pred.set_scene(pts)  # warm-up
    pred.query(QUERIES[0])
    set_scene = timed(lambda: pred.set_scene(pts), max(3, args.repeats // 2))
    query = timed(lambda: pred.query(QUERIES[0]), args.repeats)
    batch8 = timed(lambda: pred.query(QUERIES), max(3, args.repeats // 3))

    lm = pred.model.language_model
    kv = pred._scenes[0][0].prefix_cache
    answer_ids = lm.encode(default_answer(lm.num_aff_tokens, lm.config.answer_template))

    def force(input_ids: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        # Make the greedy choice the fixed answer, so both modes produce the same tokens.
        step = input_ids.shape[1] - len(
            lm.encode(lm.config.query_template.format(query=QUERIES[0]))
        )
        forced = torch.full_like(scores, float("-inf"))
        forced[..., answer_ids[min(step, len(answer_ids) - 1)]] = 0.0
        return forced

    with torch.inference_mode():
        suffix = lm.suffix_batch([QUERIES[0]], truncate_after_aff=True)
        single = timed(lambda: lm.forward_cached(kv, suffix), args.repeats)
        generate = timed(
            lambda: lm.generate(kv, QUERIES[0], logits_processor=force), max(3, args.repeats // 3)
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    med = statistics.median
    rows = [
        ("set_scene", set_scene),
        ("query", query),
        ("query, batch of 8", batch8),
        ("LLM single pass (answer)", single),
        ("LLM generate (answer)", generate),
    ]
    load = os.getloadavg()[0]
    model_points = pred.model.config.num_points
    print(f"VoxAfford '{args.preset}': {args.points} input points, {model_points} model points")
    print(
        f"torch threads {torch.get_num_threads()}, load average {load:.2f}, build {build_s:.1f} s"
    )
    print(f"  {'stage':<28} {'median ms':>10} {'min ms':>10} {'CPU ms':>10}")
    for name, ts in rows:
        cpu = med(CPU_MS[id(ts)])
        print(f"  {name:<28} {med(ts):>10.1f} {min(ts):>10.1f} {cpu:>10.1f}")
    print(f"  {'peak RSS (MB)':<28} {rss:>10.0f}")
    print(
        json.dumps(
            {
                "preset": args.preset,
                "points": args.points,
                "set_scene_ms": round(med(set_scene), 2),
                "query_ms": round(med(query), 2),
                "query_batch8_ms": round(med(batch8), 2),
                "peak_rss_mb": round(rss, 1),
                "single_pass_vs_generate": round(med(generate) / med(single), 2),
            }
        )
    )


if __name__ == "__main__":
    main()
