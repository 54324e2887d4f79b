"""Perception front end vs the naive Open3D chain, on three 640 x 576 depth clouds.

The scene is ``voxafford_core.perception.synthetic.render_scene``: a table, a mug near the
workspace centre, three clutter objects, the floor, walls and the robot's base, seen by three
depth cameras (368,640 points each, with range-dependent noise, 2 % dropouts as NaN and flying
pixels). Both chains start from the same camera-frame float32 arrays and end at the target
object's points:

- ours: ``PerceptionPipeline.process`` (defaults, 5 mm voxels), also with each point's
  colour as an RGB-D camera registers it (the background wood, each object its own colour),
  which adds the search for objects lying flat on the table (``colour`` stage);
- naive: numpy -> Open3D clouds, transform, fuse, drop non-finite, crop, 5 mm voxel grid,
  statistical outlier removal (20 neighbours, 2 sigma), RANSAC plane (1000 iterations), points
  above the plane band, DBSCAN, the cluster nearest the workspace centre. It does more work
  than ours: float64 copies, RANSAC scored on every voxel, outlier removal on the table too;
- equal: Open3D doing our work with our parameters (its tensor API, float32): transform and
  crop each cloud, voxel grid of the same size, RANSAC with the same number of hypotheses
  scored on the same number of sampled voxels (Open3D refines the winner on the sample's
  inliers, ours twice on every voxel's), the same outlier rule (fewer than
  ``outlier_min_neighbors`` other voxels within a voxel diagonal) on the same voxels (those
  above the table), single-linkage clusters at ``cluster_eps`` (DBSCAN with min_points 1).

Both ratios are printed (``speedup`` over naive, ``speedup_equal`` over equal), with each
stage side by side: where Open3D is as fast at equal work, it is the one to use.

Prints a table of median / p95 per chain and stage, the agreement of the two object clouds
(overlap within one voxel, both ways, and the IoU that implies) and each one's precision /
recall against the rendered ground truth. Then ``~/detect_affordance`` is timed over DDS, from
request to reply, on the shipped bag's first capture (``test/data/sim_mug/bag``;
``--service-scene rendered`` for the scene above), for a query asked before, one naming the
mug, and a new one, with the node's own stages. The last line is one JSON object.

Run: ``make bench-perception BENCH_ARGS="--repeats 20"``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from voxafford_core.perception import PerceptionConfig, PerceptionPipeline
from voxafford_core.perception.synthetic import render_scene


class Laps:
    """Stage timings in ms: each call ``lap(name)`` records the time since the previous call
    (or since construction); :meth:`total` adds ``"total"``, the time since construction."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}
        self.start = self.tick = time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = (now - self.tick) * 1e3
        self.tick = now

    def total(self) -> dict[str, float]:
        """The stage timings with ``"total"`` added."""
        self.times["total"] = (time.perf_counter() - self.start) * 1e3
        return self.times


def nearest_cluster(points: np.ndarray, labels: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    """The cluster of ``points`` ``(N, 3)`` (``labels`` ``(N,)``, -1 for noise) whose size is
    within ``cfg.cluster_min_points .. cfg.cluster_max_points`` and whose xy centroid is
    nearest ``cfg.workspace_centre``; ``(K, 3)``, or ``(0, 3)`` when no cluster qualifies."""
    centre = np.asarray(cfg.workspace_centre)[:2]
    best, best_dist = None, np.inf
    for lab in range(labels.max() + 1 if len(labels) else 0):
        members = points[labels == lab]
        if not cfg.cluster_min_points <= len(members) <= cfg.cluster_max_points:
            continue
        dist = np.linalg.norm(members[:, :2].mean(axis=0) - centre)
        if dist < best_dist:
            best, best_dist = members, dist
    return best if best is not None else np.zeros((0, 3))


def naive_open3d(scene, cfg: PerceptionConfig) -> tuple[np.ndarray, dict[str, float]]:
    """The textbook Open3D chain; returns the target's points ``(K, 3)`` and stage timings."""
    lap = Laps()
    fused = o3d.geometry.PointCloud()
    for frame, cloud in scene.clouds.items():
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.astype(np.float64)))
        pcd.transform(scene.calibration.transform(frame))
        fused += pcd
    fused = fused.remove_non_finite_points()
    lap("to_open3d_fuse")
    box = o3d.geometry.AxisAlignedBoundingBox(
        np.asarray(cfg.workspace_min, dtype=np.float64), np.asarray(cfg.workspace_max)
    )
    fused = fused.crop(box)
    lap("crop")
    down = fused.voxel_down_sample(cfg.voxel_size)
    lap("voxel")
    down, _ = down.remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)
    lap("outliers")
    plane, _ = down.segment_plane(
        distance_threshold=cfg.plane_distance_threshold, ransac_n=3, num_iterations=1000
    )
    a, b, c, d = plane
    if c < 0:
        a, b, c, d = -a, -b, -c, -d
    pts = np.asarray(down.points)
    above = pts[pts @ np.array([a, b, c]) + d > cfg.table_clearance]
    lap("plane")
    rest = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above))
    labels = np.asarray(rest.cluster_dbscan(eps=cfg.cluster_eps, min_points=10))
    lap("dbscan")
    best = nearest_cluster(above, labels, cfg)
    lap("select")
    return best, lap.total()


def equal_open3d(
    scene, cfg: PerceptionConfig, rng: np.random.Generator
) -> tuple[np.ndarray, dict[str, float]]:
    """Open3D (tensor API, float32) with the pipeline's parameters and work; see the module
    docstring. Returns the target's points ``(K, 3)`` and stage timings."""
    o3c = o3d.core
    lap = Laps()
    box = o3d.t.geometry.AxisAlignedBoundingBox(
        o3c.Tensor(np.asarray(cfg.workspace_min, dtype=np.float32)),
        o3c.Tensor(np.asarray(cfg.workspace_max, dtype=np.float32)),
    )
    parts = []
    for frame, cloud in scene.clouds.items():
        pcd = o3d.t.geometry.PointCloud(o3c.Tensor(np.ascontiguousarray(cloud, np.float32)))
        pcd = pcd.transform(o3c.Tensor(scene.calibration.transform(frame).astype(np.float32)))
        parts.append(pcd.crop(box).point.positions)
    fused = o3d.t.geometry.PointCloud(o3c.concatenate(parts, axis=0))
    lap("transform_crop")
    down = fused.voxel_down_sample(cfg.voxel_size)
    pts = down.point.positions.numpy()
    lap("voxelize")
    sample = down.select_by_index(
        o3c.Tensor(rng.integers(0, len(pts), size=min(cfg.plane_sample_points, len(pts))))
    )
    plane, _ = sample.segment_plane(
        distance_threshold=cfg.plane_distance_threshold,
        ransac_n=3,
        num_iterations=cfg.plane_iterations,
        probability=1.0,
    )
    a, b, c, d = plane.numpy().astype(np.float64)
    if c < 0:
        a, b, c, d = -a, -b, -c, -d
    above_idx = np.flatnonzero(pts @ np.array([a, b, c], np.float32) + d > cfg.table_clearance)
    lap("plane")
    above = down.select_by_index(o3c.Tensor(above_idx))
    if cfg.outlier_min_neighbors > 0 and len(above_idx):
        # Open3D counts the point itself among its neighbours.
        above, _ = above.remove_radius_outliers(
            cfg.outlier_min_neighbors + 1, float(np.sqrt(3.0) * cfg.voxel_size) * 1.0001
        )
    lap("outliers")
    rest = above.point.positions.numpy()
    labels = above.cluster_dbscan(eps=cfg.cluster_eps, min_points=1).numpy()
    lap("cluster")
    best = nearest_cluster(rest, labels, cfg)
    lap("select")
    return best, lap.total()


def overlap(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[float, float, float]:
    """Fraction of ``a`` within ``radius`` of ``b``, of ``b`` within it of ``a``, implied IoU."""
    if len(a) == 0 or len(b) == 0:
        return 0.0, 0.0, 0.0
    pa = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(a, np.float64)))
    pb = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(b, np.float64)))
    a_in_b = float((np.asarray(pa.compute_point_cloud_distance(pb)) <= radius).mean())
    b_in_a = float((np.asarray(pb.compute_point_cloud_distance(pa)) <= radius).mean())
    inter = (a_in_b * len(a) + b_in_a * len(b)) / 2
    return a_in_b, b_in_a, inter / (len(a) + len(b) - inter)


def against_truth(points: np.ndarray, scene, cfg: PerceptionConfig) -> tuple[float, float]:
    """Precision (object points near a true target point) and recall (true target points
    above the table clearance near an object point), within one voxel."""
    truth = scene.object_points_base(scene.target_id)
    truth = truth[truth[:, 2] > cfg.table_clearance + cfg.voxel_size]
    precision, recall, _ = overlap(points, truth, cfg.voxel_size)
    return precision, recall


def scene_colours(scene, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Each camera's colours, as an RGB-D camera registers them: the background (table,
    floor, robot) light wood, every object another colour, with 2 levels of sensor noise."""
    palette = np.array([[60, 110, 200], [200, 60, 50], [70, 160, 80], [220, 180, 40]])
    out = {}
    for frame, labels in scene.labels.items():
        rgb = np.where(
            (labels <= 0)[:, None], [[214, 190, 157]], palette[np.abs(labels) % len(palette)]
        ).astype(np.float64)
        rgb += rng.normal(0.0, 2.0, rgb.shape)
        out[frame] = np.clip(rgb, 0, 255).astype(np.uint8)
    return out


def stats(values: list[float]) -> tuple[float, float]:
    return float(np.median(values)), float(np.percentile(values, 95))


SERVICE_QUERIES = ("grasp it by the handle", "grasp the mug by its handle")
NEW_QUERY = "new query"  # the first query again, its affordance tokens not cached


SHIPPED_BAG = Path(__file__).resolve().parents[1] / "test" / "data" / "sim_mug" / "bag"


def bag_clouds(bag: Path) -> tuple[list, object]:
    """The first cloud of each ``/camera_N/points`` topic of ``bag`` (PointCloud2 messages, in
    camera order) and the calibration beside it (``cameras.yaml`` in the bag's folder)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from voxafford_core.perception.calibration import load_calibration
    from voxafford_ros.bag_io import BagReader

    reader = BagReader(bag)
    try:
        topics = sorted(
            t for t in reader.topics if t.startswith("/camera_") and t.endswith("/points")
        )
        first: dict[str, PointCloud2] = {}
        for message in reader.messages(topics):
            first.setdefault(message.topic, deserialize_message(message.data, PointCloud2))
            if len(first) == len(topics):
                break
    finally:
        reader.close()
    return [first[t] for t in topics], load_calibration(bag.parent / "cameras.yaml")


def service_latency(
    scene, repeats: int, bag: Path | None = None
) -> tuple[dict[str, dict[str, float]], str]:
    """Per query of :data:`SERVICE_QUERIES` (no object named, the mug named; asked before, so
    their affordance tokens come from the predictor's cache) and :data:`NEW_QUERY` (the first
    with the cache bypassed: the LLM runs as for a query never asked): the median
    query-to-reply ms of ``~/detect_affordance`` (client to reply, over DDS) as
    ``"round_trip"`` and the median of each stage the node reports, with the shipped model (the
    untrained ``small`` preset, same architecture and cost, when no model is shipped yet).
    For the new query it also times ``set_scene`` and ``query`` called from this thread on the
    reply's object points (``outside_set_scene``, ``outside_query``), beside the node's own.
    The scene is ``bag``'s first capture (:func:`bag_clouds`), or the rendered ``scene``."""
    import threading

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2

    from msg_adapters.point_cloud2 import cloud_to_xyz, create_cloud
    from voxafford_core.predictor import DEFAULT_CHECKPOINT, AffordancePredictor
    from voxafford_interfaces.srv import DetectAffordance
    from voxafford_ros.affordance_node import AffordanceNode

    if (DEFAULT_CHECKPOINT / "config.json").is_file():
        predictor, model = AffordancePredictor.from_checkpoint(), "shipped model"
    else:
        predictor, model = AffordancePredictor.from_preset("small"), "untrained small preset"
    if bag is not None:
        messages, calibration = bag_clouds(bag)
    else:
        frames = sorted(scene.clouds)
        messages = [create_cloud(scene.clouds[f], frame_id=f) for f in frames]
        calibration = scene.calibration
    context = Context()
    rclpy.init(context=context)
    node = AffordanceNode(
        context=context,
        predictor=predictor,
        calibration=calibration,
        parameter_overrides=[Parameter("perception.max_cloud_age_s", value=1e6)],
    )
    client_node = rclpy.create_node("bench_client", context=context)
    pubs = [
        client_node.create_publisher(PointCloud2, f"/camera_{i}/points", qos_profile_sensor_data)
        for i in range(len(messages))
    ]
    client = client_node.create_client(DetectAffordance, "/affordance_node/detect_affordance")
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(node)
    executor.add_node(client_node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        client.wait_for_service(timeout_sec=30)
        now = client_node.get_clock().now().to_msg()
        for pub, message in zip(pubs, messages):  # each camera once, then many queries
            while pub.get_subscription_count() == 0:
                time.sleep(0.01)
            message.header.stamp = now  # one capture, however long ago it was recorded
            pub.publish(message)
            time.sleep(0.3)
        cache_size = predictor.token_cache_size
        samples: dict[str, dict[str, list[float]]] = {q: {} for q in (*SERVICE_QUERIES, NEW_QUERY)}
        for k in range(repeats + 1):
            for name in samples:  # interleaved, so that load slows every variant alike
                query = SERVICE_QUERIES[0] if name == NEW_QUERY else name
                # A cache of size 0 is bypassed (not emptied): the LLM runs for this call only.
                predictor.token_cache_size = 0 if name == NEW_QUERY else cache_size
                t0 = time.perf_counter()
                future = client.call_async(DetectAffordance.Request(query=query))
                answered = threading.Event()
                future.add_done_callback(lambda _, done=answered: done.set())
                answered.wait()  # no polling loop that competes with the node for the GIL
                reply = future.result()
                if not reply.success:
                    raise SystemExit(f"detect_affordance failed in the benchmark: {reply.message}")
                if k:  # the first round warms up
                    table = samples[name]
                    table.setdefault("round_trip", []).append((time.perf_counter() - t0) * 1e3)
                    for t in reply.timings:
                        table.setdefault(t.stage, []).append(t.ms)
                if name == NEW_QUERY:
                    # The same model work outside the node, from this thread, on the object
                    # points the node just encoded: what the node's share costs.
                    points = cloud_to_xyz(reply.cloud)
                    t1 = time.perf_counter()
                    predictor.set_scene(points)
                    t2 = time.perf_counter()
                    predictor.query(query)
                    t3 = time.perf_counter()
                    if k:
                        table = samples[name]
                        table.setdefault("outside_set_scene", []).append((t2 - t1) * 1e3)
                        table.setdefault("outside_query", []).append((t3 - t2) * 1e3)
    finally:
        executor.shutdown(timeout_sec=5)
        node.destroy_node()
        client_node.destroy_node()
        context.try_shutdown()
    medians = {
        q: {stage: float(np.median(v)) for stage, v in table.items()}
        for q, table in samples.items()
    }
    return medians, model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--service-repeats", type=int, default=10)
    parser.add_argument(
        "--service-scene",
        choices=("bag", "rendered"),
        default="bag",
        help="the scene ~/detect_affordance is timed on: the shipped bag's first capture "
        "(test/data/sim_mug/bag) or the rendered scene timed above",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    scene = render_scene(seed=args.seed)
    cfg = PerceptionConfig()
    pipeline = PerceptionPipeline(cfg, scene.calibration)
    n_points = sum(len(c) for c in scene.clouds.values())

    ours_t: dict[str, list[float]] = {}
    coloured_t: dict[str, list[float]] = {}
    naive_t: dict[str, list[float]] = {}
    equal_t: dict[str, list[float]] = {}
    rng = np.random.default_rng(cfg.random_seed)
    colours = scene_colours(scene, rng=np.random.default_rng(args.seed))
    result = pipeline.process(scene.clouds)  # warm-up (allocations, caches)
    pipeline.process(scene.clouds, colours=colours)
    naive_points, _ = naive_open3d(scene, cfg)
    equal_points, _ = equal_open3d(scene, cfg, rng)
    for _ in range(args.repeats):
        result = pipeline.process(scene.clouds)
        for k, v in result.timings.items():
            ours_t.setdefault(k, []).append(v)
        for k, v in pipeline.process(scene.clouds, colours=colours).timings.items():
            coloured_t.setdefault(k, []).append(v)
        naive_points, t = naive_open3d(scene, cfg)
        for k, v in t.items():
            naive_t.setdefault(k, []).append(v)
        equal_points, t = equal_open3d(scene, cfg, rng)
        for k, v in t.items():
            equal_t.setdefault(k, []).append(v)
    if not result.success:
        raise SystemExit(f"perception failed on the benchmark scene: {result.message}")

    print(
        f"scene: {len(scene.clouds)} clouds, {n_points} points ({scene.width} x {scene.height} "
        f"each), {args.repeats} repeats, interleaved"
    )
    print(f"{'chain':8s} {'stage':16s} {'median ms':>10s} {'p95 ms':>10s}")
    tables = (("ours", ours_t), ("colour", coloured_t), ("equal", equal_t), ("naive", naive_t))
    for name, table in tables:
        for stage, values in table.items():
            med, p95 = stats(values)
            print(f"{name:8s} {stage:16s} {med:10.2f} {p95:10.2f}")
    ours_med, ours_p95 = stats(ours_t["total"])
    naive_med, naive_p95 = stats(naive_t["total"])
    equal_med, equal_p95 = stats(equal_t["total"])
    speedup = naive_med / ours_med
    speedup_equal = equal_med / ours_med
    stage_ratios = {
        k: round(stats(equal_t[k])[0] / max(stats(ours_t[k])[0], 1e-6), 2)
        for k in equal_t
        if k in ours_t and k != "total"
    }

    obj = result.object_points
    a_in_b, b_in_a, iou = overlap(obj, naive_points, cfg.voxel_size)
    p_ours, r_ours = against_truth(obj, scene, cfg)
    p_naive, r_naive = against_truth(naive_points, scene, cfg)
    p_equal, r_equal = against_truth(equal_points, scene, cfg)
    _, _, iou_equal = overlap(equal_points, obj, cfg.voxel_size)
    print(
        f"object points: ours {len(obj)}, naive {len(naive_points)}; ours within a voxel of "
        f"naive {a_in_b:.3f}, naive within a voxel of ours {b_in_a:.3f}, IoU {iou:.3f}"
    )
    print(
        f"vs ground truth (precision / recall): ours {p_ours:.3f} / {r_ours:.3f}, naive "
        f"{p_naive:.3f} / {r_naive:.3f}"
    )
    print(
        f"equal-work Open3D: object points {len(equal_points)}, IoU with ours {iou_equal:.3f}; "
        f"vs ground truth {p_equal:.3f} / {r_equal:.3f}"
    )
    print(f"speedup (median): {speedup:.2f}x over naive, {speedup_equal:.2f}x over equal work")
    colour_med, colour_stage = stats(coloured_t["total"])[0], stats(coloured_t["colour"])[0]
    print(
        f"with the clouds' colours (objects lying flat kept): {colour_med:.2f} ms, "
        f"{colour_med / ours_med:.2f}x depth alone (colour stage {colour_stage:.2f} ms)"
    )
    print(
        "equal-work Open3D / ours by stage: "
        + ", ".join(f"{k} {v:.2f}x" for k, v in stage_ratios.items())
    )
    service: dict[str, dict[str, float]] = {}
    if args.service_repeats > 0:
        bag = SHIPPED_BAG if args.service_scene == "bag" else None
        service, model = service_latency(scene, args.service_repeats, bag)
        for query, stages in service.items():
            perception = sum(v for k, v in stages.items() if k.startswith("perception_"))
            shown = ("choose_object", "set_scene", "query", "reply")
            parts = ", ".join(
                [f"perception {perception:.1f}"]
                + [f"{k} {stages[k]:.1f}" for k in shown if k in stages]
            )
            print(
                f"detect_affordance ({model}, {args.service_scene} scene) {query!r}: query to "
                f"reply {stages['round_trip']:.1f} ms median, {stages['total']:.1f} ms in the node "
                f"({parts})"
            )
            if "outside_query" in stages:
                scene_ms, query_ms = stages["outside_set_scene"], stages["outside_query"]
                print(
                    f"  the same object's set_scene and new query outside the node, this thread: "
                    f"{scene_ms:.1f} and {query_ms:.1f} ms (in the node / outside: "
                    f"{stages['set_scene'] / scene_ms:.2f} and {stages['query'] / query_ms:.2f})"
                )
    first = service.get(SERVICE_QUERIES[0], {})
    named = service.get(SERVICE_QUERIES[1], {})
    new = service.get(NEW_QUERY, {})
    print(
        json.dumps(
            {
                "perception_ms": round(ours_med, 2),
                "perception_p95_ms": round(ours_p95, 2),
                "naive_open3d_ms": round(naive_med, 2),
                "naive_open3d_p95_ms": round(naive_p95, 2),
                "speedup": round(speedup, 2),
                "equal_open3d_ms": round(equal_med, 2),
                "equal_open3d_p95_ms": round(equal_p95, 2),
                "speedup_equal": round(speedup_equal, 2),
                "coloured_ms": round(colour_med, 2),
                "coloured_vs_depth_alone": round(colour_med / ours_med, 2),
                "equal_stage_ratios": stage_ratios,
                "object_iou_vs_equal": round(iou_equal, 3),
                "equal_precision": round(p_equal, 3),
                "equal_recall": round(r_equal, 3),
                "object_iou_vs_naive": round(iou, 3),
                "precision": round(p_ours, 3),
                "recall": round(r_ours, 3),
                "naive_precision": round(p_naive, 3),
                "naive_recall": round(r_naive, 3),
                "points": n_points,
                "service_ms": round(first["round_trip"], 1) if first else None,
                "service_node_ms": round(first["total"], 1) if first else None,
                "service_named_ms": round(named["round_trip"], 1) if named else None,
                "service_named_node_ms": round(named["total"], 1) if named else None,
                "service_new_query_ms": round(new["round_trip"], 1) if new else None,
                "service_stages_ms": {
                    q: {k: round(v, 2) for k, v in stages.items()} for q, stages in service.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
