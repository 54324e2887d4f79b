"""Pick benchmark: the paper's real-robot protocol (Table 8) in simulation.

Five objects (cup with handle, cup without handle, fruit, ladle, pan) x 10 trials at random
poses, each with the paper's kind of query, through the whole pipeline: rendered depth from
three cameras -> affordance_node (perception + the model) -> grasp_node (plan, execute) ->
lifted or not, judged by the simulator's ground truth. The paper's real robot: 33 of 50.

    make bench-pick            # or: python bench/pick.py --trials 2 --objects mug pan

Prints a success table and, as its last line, JSON
``{"successes": S, "trials": T, "per_object": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from voxafford_ros.demo import OBJECT_QUERIES, model_params
from voxafford_ros.launch import SimPickSession

PAPER = {"mug": 8, "cup": 5, "fruit": 6, "ladle": 5, "pan": 9}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=list(PAPER), choices=sorted(OBJECT_QUERIES))
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--checkpoint", default="", help="default: the shipped model")
    parser.add_argument("--seed", type=int, default=100, help="first trial's seed")
    parser.add_argument("--out", default="build/bench_pick")
    parser.add_argument("--camera-scale", type=float, default=0.5)
    parser.add_argument(
        "--ground-truth",
        action="store_true",
        help="masks from the simulator's ground truth instead of the model (the robot side alone)",
    )
    args = parser.parse_args(argv)

    out = Path(args.out).resolve()
    results: dict[str, list[dict]] = {obj: [] for obj in args.objects}
    session = SimPickSession(
        out,
        object=args.objects[0],
        seed=args.seed,
        model=model_params(args.checkpoint),
        camera_scale=args.camera_scale,
        detect_service=(
            "/sim_node/ground_truth_affordance"
            if args.ground_truth
            else "/affordance_node/detect_affordance"
        ),
    )
    try:
        for obj in args.objects:
            for trial in range(args.trials):
                seed = args.seed + trial
                reset = session.reset(obj, seed)
                if not reset.success:
                    raise RuntimeError(reset.message)
                session.wait_for_clouds()
                t0 = time.monotonic()
                reply = session.pick(OBJECT_QUERIES[obj])
                truth = session.truth()
                ok = bool(reply.success and truth.get("held") and truth.get("lifted"))
                results[obj].append(
                    {
                        "seed": seed,
                        "success": ok,
                        "message": reply.message,
                        "seconds": round(time.monotonic() - t0, 1),
                    }
                )
                print(
                    f"{obj:6s} trial {trial:2d} (seed {seed}): {'ok  ' if ok else 'FAIL'} "
                    f"{reply.message[:90]}",
                    flush=True,
                )
    finally:
        session.close()

    print(f"\n{'object':8s} {'ours':>8s} {'paper (real robot)':>20s} {'median s':>10s}")
    per_object = {}
    for obj, rows in results.items():
        s = sum(r["success"] for r in rows)
        per_object[obj] = {"successes": s, "trials": len(rows)}
        median = statistics.median(r["seconds"] for r in rows) if rows else 0.0
        print(f"{obj:8s} {s:>4d}/{len(rows):<3d} {PAPER[obj]:>16d}/10 {median:10.1f}")
    total = sum(v["successes"] for v in per_object.values())
    trials = sum(v["trials"] for v in per_object.values())
    print(
        f"{'total':8s} {total:>4d}/{trials:<3d} {sum(PAPER[o] for o in results):>16d}/"
        f"{10 * len(results)}"
    )
    (out / "results.json").write_text(json.dumps(results, indent=1))
    print(json.dumps({"successes": total, "trials": trials, "per_object": per_object}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
