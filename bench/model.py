"""Benchmark the shipped model's inference on this CPU against the floor of its LLM.

Times ``AffordancePredictor`` on the shipped checkpoint (``--checkpoint DIR`` for another,
``--preset NAME`` for an untrained preset) at several input sizes, with ``--threads`` torch
threads (2 by default). In the same run, interleaved repeat by repeat so that a loaded machine
slows every variant alike, it times:

- ``query``: one instruction through the LLM (the token cache cleared before each call), the
  fusion, the decoder and the mapping back, in the precision chosen at load
  (:mod:`voxafford_core.cpu`, or ``--llm-precision``);
- ``query_plain``: the same through the Hugging Face modules as trained (LoRA unmerged, float32);
- ``query_compiled`` (with ``--compiled``): ``query`` with the fused decoder's layers compiled
  (``llm_compile=True``; the compilation itself, done before the timed rounds, is printed);
- ``query_repeat``: an instruction asked before (its affordance tokens come from the cache);
- ``floor``: a bare chain of the LLM's own linear layers (every layer's q, k, v, o, gate, up,
  down weights, LoRA left out) over as many tokens as the query has, float32, and bf16 where
  the CPU multiplies bf16 in hardware;
- ``set_scene`` and its parts, the voxel encoder both as run (inside the occupied box) and on
  the dense grid (``voxel_dense``, its reference).

Prints a table, then as the last line one JSON object with ``query_ms``, ``set_scene_ms``,
``query_vs_floor`` (at 2048 points, ``--report-points``), the precision used, every size's
figures, the CPU model name, the relevant CPU flags and torch's CPU capability. Medians;
``cpu`` columns are process CPU ms (they show contention when far below threads x wall).

    PYTHONPATH=. python bench/model.py [--checkpoint DIR | --preset small] [--repeats 10]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from voxafford_core.cpu import LLM_PRECISIONS, cpu_info
from voxafford_core.point_ops import nearest_neighbor_map, normalize_unit_sphere, voxelize
from voxafford_core.predictor import AffordancePredictor

QUERY = "grasp the mug by its handle"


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


class Timer:
    """Wall and process-CPU milliseconds of named callables, collected over interleaved rounds."""

    def __init__(self) -> None:
        self.wall: dict[str, list[float]] = {}
        self.cpu: dict[str, list[float]] = {}

    def __call__(self, name: str, fn: Callable[[], object]) -> None:
        t, c = time.perf_counter(), time.process_time()
        fn()
        self.wall.setdefault(name, []).append((time.perf_counter() - t) * 1e3)
        self.cpu.setdefault(name, []).append((time.process_time() - c) * 1e3)

    def med(self, name: str) -> float | None:
        return statistics.median(self.wall[name]) if name in self.wall else None

    def med_cpu(self, name: str) -> float | None:
        return statistics.median(self.cpu[name]) if name in self.cpu else None


def linear_chain(lm, tokens: int, dtype: torch.dtype) -> Callable[[], None]:
    """The LLM's base linear layers applied in order to ``(1, tokens, in)`` inputs."""
    weights = []
    for layer in lm.backbone.layers:
        for mod in (
            layer.self_attn.q_proj,
            layer.self_attn.k_proj,
            layer.self_attn.v_proj,
            layer.self_attn.o_proj,
            layer.mlp.gate_proj,
            layer.mlp.up_proj,
            layer.mlp.down_proj,
        ):
            w = getattr(mod, "base_layer", mod).weight.detach()
            weights.append(w.to(dtype).contiguous())
    gen = torch.Generator().manual_seed(0)
    inputs = {
        w.shape[1]: torch.randn(1, tokens, w.shape[1], generator=gen).to(dtype) for w in weights
    }

    def run() -> None:
        for w in weights:
            F.linear(inputs[w.shape[1]], w)

    return run


def scene_parts(pred: AffordancePredictor, pts: np.ndarray) -> dict[str, Callable[[], object]]:
    """The stages of ``set_scene`` one by one (for the breakdown)."""
    model = pred.model
    full = torch.as_tensor(pts, dtype=torch.float32)
    sampled = pred._resample(full)
    normed = normalize_unit_sphere(sampled.unsqueeze(0))[0]
    occ = voxelize(normed * 0.5, model.config.voxel_encoder.resolution)
    feats = model.voxel_encoder(occ)
    return {
        "resample": lambda: pred._resample(full),
        "nearest_map": lambda: nearest_neighbor_map(full, sampled),
        "voxel_encoder": lambda: model.voxel_encoder(occ),
        "voxel_dense": lambda: model.voxel_encoder.forward_dense(occ),
        "fusion_prepare": lambda: model.fusion.prepare(feats, occ),
        "point_backbone": lambda: model.point_backbone(normed),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--checkpoint", type=Path, default=None, help="checkpoint directory")
    src.add_argument("--preset", default=None, help="an untrained preset instead")
    ap.add_argument("--points", type=int, nargs="+", default=[1024, 2048, 3000])
    ap.add_argument("--report-points", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2, help="torch threads (0: torch default)")
    ap.add_argument("--llm-precision", choices=LLM_PRECISIONS, default=None)
    ap.add_argument(
        "--compiled",
        action="store_true",
        help="also time the query with the LLM layers compiled (llm_compile; needs g++)",
    )
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    t = time.perf_counter()
    if args.preset:
        pred = AffordancePredictor.from_preset(args.preset, llm_precision=args.llm_precision)
        source = f"untrained preset {args.preset!r}"
    else:
        pred = AffordancePredictor.from_checkpoint(
            args.checkpoint, llm_precision=args.llm_precision
        )
        source = f"checkpoint {args.checkpoint or 'voxafford_core/checkpoints/small (shipped)'}"
    load_s = time.perf_counter() - t
    plain = AffordancePredictor(pred.model, llm_precision="plain", token_cache_size=0)
    compiled = None
    if args.compiled:
        compiled = AffordancePredictor(
            pred.model, llm_precision=args.llm_precision, llm_compile=True
        )
        compiled.set_scene(mug_points(1024))
        t = time.perf_counter()
        compiled.query(QUERY)
        compile_s = time.perf_counter() - t
        print(f"compiling the LLM layers (first query): {compile_s:.1f} s", flush=True)
    lm = pred.model.language_model
    info = cpu_info()
    instruction = "Grasp the mug by its handle."
    tokens = lm.suffix_batch([instruction], truncate_after_aff=True).ids.shape[1]
    floors = {"floor_fp32": linear_chain(lm, tokens, torch.float32)}
    if info.fast_bf16:
        floors["floor_bf16"] = linear_chain(lm, tokens, torch.bfloat16)

    def cold_query() -> None:
        pred._token_cache.clear()
        pred.query(QUERY)

    def cold_compiled() -> None:
        compiled._token_cache.clear()
        compiled.query(QUERY)

    timer = Timer()
    sizes: dict[int, dict[str, float | None]] = {}
    with torch.inference_mode():
        for n in args.points:
            pts = mug_points(n)
            for p in (pred, plain, *([compiled] if compiled else [])):  # warm-up
                p.set_scene(pts)
                p.query(QUERY)
            for f in floors.values():
                f()
            parts = scene_parts(pred, pts)
            t_n = Timer()
            for _ in range(args.repeats):
                for name, f in floors.items():
                    t_n(name, f)
                t_n("query", cold_query)
                if compiled is not None:
                    t_n("query_compiled", cold_compiled)
                t_n("query_plain", lambda: plain.query(QUERY))
                t_n("query_repeat", lambda: pred.query(QUERY))
                t_n("query_batch8", lambda: (pred._token_cache.clear(), pred.query([QUERY] * 8)))
                t_n("set_scene", lambda pts=pts: pred.set_scene(pts))
                for name, f in parts.items():
                    t_n(name, f)
            timer.wall.update({f"{n}:{k}": v for k, v in t_n.wall.items()})
            timer.cpu.update({f"{n}:{k}": v for k, v in t_n.cpu.items()})
            row = {k: round(t_n.med(k), 2) for k in t_n.wall}
            row["query_vs_floor"] = round(t_n.med("query") / t_n.med("floor_fp32"), 2)
            row["query_plain_vs_floor"] = round(t_n.med("query_plain") / t_n.med("floor_fp32"), 2)
            row["query_vs_plain"] = round(t_n.med("query") / t_n.med("query_plain"), 3)
            if compiled is not None:
                floor = t_n.med("floor_fp32")
                row["query_compiled_vs_floor"] = round(t_n.med("query_compiled") / floor, 2)
                row["query_compiled_vs_query"] = round(
                    t_n.med("query_compiled") / t_n.med("query"), 3
                )
            row["voxel_boxed_vs_dense"] = round(
                t_n.med("voxel_encoder") / t_n.med("voxel_dense"), 2
            )
            if "floor_bf16" in t_n.wall:
                row["query_vs_floor_bf16"] = round(t_n.med("query") / t_n.med("floor_bf16"), 2)
            sizes[n] = row
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    load = os.getloadavg()

    print(f"VoxAfford inference, {source}: {pred.model.config.num_points} model points")
    print(f"CPU {info.model_name}; torch capability {info.torch_capability}; flags ", end="")
    print(" ".join(sorted(info.flags)) or "-")
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, LLM precision "
        f"{pred.llm_precision}, query {tokens} tokens, load average {load[0]:.2f} "
        f"(cores {os.cpu_count()}), load {load_s:.1f} s"
    )
    print(f"  {'points':>6} {'stage':<16} {'median ms':>10} {'min ms':>9} {'cpu ms':>9}")
    stages = ("query", *(["query_compiled"] if compiled else []), "query_plain", "query_repeat")
    stages += ("query_batch8", *floors, "set_scene")
    stages += ("resample", "nearest_map", "voxel_encoder", "voxel_dense", "fusion_prepare")
    stages += ("point_backbone",)
    for n in args.points:
        for name in stages:
            key = f"{n}:{name}"
            ts = timer.wall[key]
            print(
                f"  {n:>6} {name:<16} {statistics.median(ts):>10.1f} {min(ts):>9.1f} "
                f"{timer.med_cpu(key):>9.1f}"
            )
        r = sizes[n]
        print(
            f"  {n:>6} ratios: query/floor {r['query_vs_floor']}, plain/floor "
            f"{r['query_plain_vs_floor']}, query/plain {r['query_vs_plain']}, voxel encoder "
            f"boxed/dense {r['voxel_boxed_vs_dense']}"
            + (
                f", compiled query/floor {r['query_compiled_vs_floor']}, compiled/uncompiled "
                f"{r['query_compiled_vs_query']}"
                if compiled
                else ""
            )
        )
    print(f"  peak RSS {rss:.0f} MB")
    report = sizes.get(args.report_points, sizes[args.points[0]])
    print(
        json.dumps(
            {
                "source": source,
                "points": args.report_points if args.report_points in sizes else args.points[0],
                "llm_precision": pred.llm_precision,
                "dtype": "bfloat16" if pred.llm_precision == "bfloat16" else "float32",
                "query_ms": report["query"],
                "set_scene_ms": report["set_scene"],
                "query_vs_floor": report["query_vs_floor"],
                "query_compiled_ms": report.get("query_compiled"),
                "query_compiled_vs_floor": report.get("query_compiled_vs_floor"),
                "compile_s": round(compile_s, 1) if compiled else None,
                "query_plain_ms": report["query_plain"],
                "query_plain_vs_floor": report["query_plain_vs_floor"],
                "query_repeat_ms": report["query_repeat"],
                "floor_fp32_ms": report["floor_fp32"],
                "floor_bf16_ms": report.get("floor_bf16"),
                "query_tokens": tokens,
                "sizes": {str(k): v for k, v in sizes.items()},
                "threads": torch.get_num_threads(),
                "repeats": args.repeats,
                "load_average": [round(x, 2) for x in load],
                "cpu_count": os.cpu_count(),
                **info.as_dict(),
                "torch": torch.__version__,
                "python": platform.python_version(),
                "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
                "peak_rss_mb": round(rss, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
