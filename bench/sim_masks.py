"""The model's masks on the pick benchmark's objects, without the robot (no ROS, no arm).

The same scenes as ``bench/pick.py`` (``--set paper``: five objects x N trials, seeds from
100; ``--set real``: the held-out real meshes at the same poses; three simulated RGB-D
cameras at half resolution): each is rendered, run through the perception pipeline (with the
cameras' colours, as sim_node publishes them; ``--no-colour`` for depth alone) and the model
with the object's pick query ("grasp the mug by its handle", ...), and the mask is compared
with the simulator's true affordance region on the same points. This separates the model's
share of a failed pick from the robot's.

Per object it prints the mean IoU at the detector's threshold, the IoU of the top-|truth|
scored points (ranking quality, free of the threshold), the fraction of the true region the
mask covers (recall) and how many masks came back empty; the last line is one JSON object.

Run: ``make bench-sim_masks`` or ``python bench/sim_masks.py --trials 4 --objects mug pan``,
``python bench/sim_masks.py --set real --trials 3``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from sim.cameras import optical_frame, rig_calibration
from sim.mesh_objects import MeshObjectSpec, real_mesh_targets
from sim.world import SimWorld, SimWorldConfig
from voxafford_core.detector import AffordanceDetector, DetectorConfig
from voxafford_ros.demo import OBJECT_QUERIES


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int((a | b).sum())
    return float((a & b).sum() / union) if union else 1.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", dest="scene_set", default="paper", choices=("paper", "real"))
    parser.add_argument(
        "--objects",
        nargs="+",
        default=None,
        help=f"paper: of {sorted(OBJECT_QUERIES)} (default all); real: mesh names (default all)",
    )
    parser.add_argument(
        "--no-colour", action="store_true", help="perception from depth alone (no rgb)"
    )
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=100, help="first trial's seed")
    parser.add_argument("--checkpoint", default="", help="default: the shipped model")
    parser.add_argument("--camera-scale", type=float, default=0.5)
    args = parser.parse_args(argv)
    if args.scene_set == "real":
        try:
            targets = real_mesh_targets(args.objects)
        except ValueError as exc:
            raise SystemExit(str(exc)) from exc
        # A handle query on the handled meshes, a grasp of the object on the others.
        scenes = {
            t["name"]: (
                MeshObjectSpec(**t["reset"]),
                f"grasp the {t['query_name']} by its handle"
                if t["handle"]
                else f"grasp the {t['query_name']}",
            )
            for t in targets
        }
    else:
        objects = args.objects or list(OBJECT_QUERIES)
        bad = sorted(set(objects) - set(OBJECT_QUERIES))
        if bad:
            raise SystemExit(f"unknown objects {bad}; choose from {sorted(OBJECT_QUERIES)}")
        scenes = {obj: (obj, OBJECT_QUERIES[obj]) for obj in objects}

    world_cfg = SimWorldConfig().with_camera_scale(args.camera_scale)
    rows: dict[str, list[dict]] = {obj: [] for obj in scenes}
    with SimWorld(world_cfg) as world:
        detector = AffordanceDetector(
            DetectorConfig(checkpoint=args.checkpoint), calibration=rig_calibration(world.cameras)
        )
        for obj, (what, query) in scenes.items():
            for trial in range(args.trials):
                seed = args.seed + trial
                world.reset_scene(what, seed=seed)
                frames = world.cameras.render_all()
                clouds = {optical_frame(f.name): f.points_camera for f in frames}
                colours = (
                    None if args.no_colour else {optical_frame(f.name): f.colours for f in frames}
                )
                t0 = time.perf_counter()
                det = detector.detect(clouds, query, colours=colours)
                seconds = time.perf_counter() - t0
                if not det.success:
                    print(f"{obj:6s} seed {seed}: no mask ({det.message})", flush=True)
                    rows[obj].append(
                        {"seed": seed, "iou": 0.0, "top_iou": 0.0, "recall": 0.0, "empty": True}
                    )
                    continue
                truth = world.affordance_mask(det.points)
                top = np.zeros_like(truth)
                top[np.argsort(-det.scores)[: max(1, int(truth.sum()))]] = True
                row = {
                    "seed": seed,
                    "iou": _iou(det.mask, truth),
                    "top_iou": _iou(top, truth),
                    "recall": float((det.mask & truth).sum() / max(1, truth.sum())),
                    "empty": not det.mask.any(),
                }
                rows[obj].append(row)
                print(
                    f"{obj:6s} seed {seed}: IoU {row['iou']:.2f}, top-k IoU {row['top_iou']:.2f}, "
                    f"{int(det.mask.sum())} of {len(det.points)} points masked, "
                    f"{int(truth.sum())} true ({seconds:.1f} s)",
                    flush=True,
                )

    print(
        f"\n{'object':16s} {'query':38s} {'IoU':>6s} {'top-k IoU':>10s} {'recall':>7s} "
        f"{'empty':>6s}"
    )
    summary = {}
    for obj, rs in rows.items():
        s = {k: round(float(np.mean([r[k] for r in rs])), 3) for k in ("iou", "top_iou", "recall")}
        s["empty"] = sum(r["empty"] for r in rs)
        s["trials"] = len(rs)
        summary[obj] = s
        print(
            f"{obj:16s} {scenes[obj][1]:38s} {s['iou']:6.2f} {s['top_iou']:10.2f} "
            f"{s['recall']:7.2f} {s['empty']:>3d}/{len(rs)}"
        )
    mean = round(float(np.mean([s["iou"] for s in summary.values()])), 3)
    summary_json = {"set": args.scene_set, "colour": not args.no_colour, "mean_iou": mean}
    print(json.dumps({**summary_json, "per_object": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
