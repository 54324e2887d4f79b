"""Pick benchmark: the paper's real-robot protocol (Table 8) in simulation.

Five objects (cup with handle, cup without handle, fruit, ladle, pan) x 10 trials at random
poses, each with the paper's kind of query, through the whole pipeline: rendered depth from
three cameras -> affordance_node (perception + the model) -> grasp_node (plan, execute) ->
lifted or not, judged by the simulator's ground truth. A trial succeeds when the object is held
and lifted; when the query names a part ("grasp the pan by its handle") the fingers must also
have taken it by that part: at both contacts most object points belong to the true affordance
region (:func:`voxafford_core.grasping.pick.grasp_on_region`). "grasp the cup" and "pick up the
fruit" ask for the object, so any lift counts. The paper's real robot: 33 of 50.

    make bench-pick            # or: python bench/pick.py --trials 2 --objects mug pan
    python bench/pick.py --objects pan --grasp-param planner.candidates.weight_object_center:=1.0

Prints a success table and, as its last line, JSON
``{"successes": S, "trials": T, "per_object": {...}}``; ``lifted_off_region`` counts the lifts
whose fingers were off the true region (not successes where the query names the part), and
``closed_off_region`` the executed grasps that lifted nothing with the fingers off it (a mask on
the wrong part: a pan taken by its rim wall slips out, and is reported as a slip).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from msg_adapters.geometry import pose_to_matrix
from voxafford_core.grasping.pick import grasp_on_region
from voxafford_ros.demo import OBJECT_QUERIES, model_params
from voxafford_ros.launch import SimPickSession

# Objects whose query names the part to grasp by: their lifts must be on it.
PART_QUERIES = frozenset(obj for obj, query in OBJECT_QUERIES.items() if " by its " in query)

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
    parser.add_argument(
        "--grasp-param",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="a grasp_node parameter, e.g. planner.candidates.weight_object_center:=1.0",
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
        grasp_params=tuple(args.grasp_param),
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
                # The true region first: sim_node renders it on its simulation thread, and the
                # pick must then wait for camera clouds newer than that pause.
                region_points, region_mask = session.true_region(OBJECT_QUERIES[obj])
                session.wait_for_clouds()
                t0 = time.monotonic()
                reply = session.pick(OBJECT_QUERIES[obj])
                truth = session.truth()
                lifted = bool(reply.success and truth.get("held") and truth.get("lifted"))
                on_region, frac_a, frac_b = grasp_on_region(
                    pose_to_matrix(reply.grasp_pose.pose),
                    float(reply.grasp_width),
                    region_points,
                    region_mask,
                )
                ok = lifted and (on_region or obj not in PART_QUERIES)
                executed = any(t.stage == "execute" for t in reply.timings)
                message = reply.message
                if lifted and not on_region and obj in PART_QUERIES:
                    message = (
                        f"lifted, but not by the queried region: {frac_a:.0%} and {frac_b:.0%} "
                        f"of the points at the two contacts are on it ({reply.message})"
                    )
                elif executed and not lifted and not on_region and obj in PART_QUERIES:
                    message = (
                        f"grasped off the queried region ({frac_a:.0%} and {frac_b:.0%} of the "
                        f"points at the two contacts are on it): {reply.message}"
                    )
                results[obj].append(
                    {
                        "seed": seed,
                        "success": ok,
                        "lifted": lifted,
                        "executed": executed,
                        "on_region": on_region,
                        "message": message,
                        "seconds": round(time.monotonic() - t0, 1),
                    }
                )
                print(
                    f"{obj:6s} trial {trial:2d} (seed {seed}): {'ok  ' if ok else 'FAIL'} "
                    f"{message[:90]}",
                    flush=True,
                )
    finally:
        session.close()

    print(
        f"\n{'object':8s} {'ours':>8s} {'paper (real robot)':>20s} {'median s':>10s} "
        f"{'lifted off region':>18s} {'closed off region':>18s}"
    )
    per_object = {}
    for obj, rows in results.items():
        s = sum(r["success"] for r in rows)
        per_object[obj] = {
            "successes": s,
            "trials": len(rows),
            "lifted_off_region": sum(r["lifted"] and not r["on_region"] for r in rows),
            "closed_off_region": sum(
                r["executed"] and not r["lifted"] and not r["on_region"] for r in rows
            ),
        }
        median = statistics.median(r["seconds"] for r in rows) if rows else 0.0
        print(
            f"{obj:8s} {s:>4d}/{len(rows):<3d} {PAPER[obj]:>16d}/10 {median:10.1f} "
            f"{per_object[obj]['lifted_off_region']:>18d} "
            f"{per_object[obj]['closed_off_region']:>18d}"
        )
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
