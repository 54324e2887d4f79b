"""The model's masks on the pick benchmark's objects, without the robot (no ROS, no arm).

The same scenes as ``bench/pick.py`` (five objects x N trials, seeds from 100, three simulated
depth cameras at half resolution): each is rendered, run through the perception pipeline and
the model with the object's pick query ("grasp the mug by its handle", ...), and the mask is
compared with the simulator's true affordance region on the same points. This separates the
model's share of a failed pick from the robot's.

Per object it prints the mean IoU at the detector's threshold, the IoU of the top-|truth|
scored points (ranking quality, free of the threshold), the fraction of the true region the
mask covers (recall) and how many masks came back empty; the last line is one JSON object.

Run: ``make bench-sim_masks`` or ``python bench/sim_masks.py --trials 4 --objects mug pan``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from sim.cameras import optical_frame, rig_calibration
from sim.world import SimWorld, SimWorldConfig
from voxafford_core.detector import AffordanceDetector, DetectorConfig
from voxafford_ros.demo import OBJECT_QUERIES


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int((a | b).sum())
    return float((a & b).sum() / union) if union else 1.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--objects", nargs="+", default=list(OBJECT_QUERIES), choices=sorted(OBJECT_QUERIES)
    )
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=100, help="first trial's seed")
    parser.add_argument("--checkpoint", default="", help="default: the shipped model")
    parser.add_argument("--camera-scale", type=float, default=0.5)
    args = parser.parse_args(argv)

    world_cfg = SimWorldConfig().with_camera_scale(args.camera_scale)
    rows: dict[str, list[dict]] = {obj: [] for obj in args.objects}
    with SimWorld(world_cfg) as world:
        detector = AffordanceDetector(
            DetectorConfig(checkpoint=args.checkpoint), calibration=rig_calibration(world.cameras)
        )
        for obj in args.objects:
            query = OBJECT_QUERIES[obj]
            for trial in range(args.trials):
                seed = args.seed + trial
                world.reset_scene(obj, seed=seed)
                clouds = {
                    optical_frame(f.name): f.points_camera for f in world.cameras.render_all()
                }
                t0 = time.perf_counter()
                det = detector.detect(clouds, query)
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
        f"\n{'object':8s} {'query':34s} {'IoU':>6s} {'top-k IoU':>10s} {'recall':>7s} {'empty':>6s}"
    )
    summary = {}
    for obj, rs in rows.items():
        s = {k: round(float(np.mean([r[k] for r in rs])), 3) for k in ("iou", "top_iou", "recall")}
        s["empty"] = sum(r["empty"] for r in rs)
        s["trials"] = len(rs)
        summary[obj] = s
        print(
            f"{obj:8s} {OBJECT_QUERIES[obj]:34s} {s['iou']:6.2f} {s['top_iou']:10.2f} "
            f"{s['recall']:7.2f} {s['empty']:>3d}/{len(rs)}"
        )
    mean = round(float(np.mean([s["iou"] for s in summary.values()])), 3)
    print(json.dumps({"mean_iou": mean, "per_object": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
