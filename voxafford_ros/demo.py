"""`make demo`: the closed-loop pick in simulation with the shipped default model.

Starts ``sim_node``, ``affordance_node`` and ``grasp_node`` as separate processes, exactly as
``ros2 run voxafford_ros <node>`` would, sends the query as a goal of grasp_node's ``~/pick``
action (printing each stage as its feedback arrives; Ctrl-C cancels it and the arm holds),
prints the outcome with per-stage timings, whether the grasp took the object by its true
affordance region (sim_node's ground truth), and writes a picture of the scene with the
predicted mask and the grasp. Logs of every node go to the output folder.

    make demo DEMO_ARGS="--object pan --query 'grasp the pan by its handle'"
    make demo DEMO_ARGS="--mesh mug_pybullet"   # a committed real mesh nobody modelled
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from msg_adapters.geometry import pose_to_matrix
from msg_adapters.point_cloud2 import cloud_to_xyz, read_field
from voxafford_core import DEFAULT_CHECKPOINT
from voxafford_core.grasping.pick import grasp_on_region
from voxafford_core.scene_figure import save_pick_figure
from voxafford_ros.supervisor import SimPickSession

OBJECT_QUERIES = {
    "mug": "grasp the mug by its handle",
    "cup": "grasp the cup",
    "fruit": "pick up the fruit",
    "ladle": "grasp the ladle by its handle",
    "pan": "grasp the pan by its handle",
}


def model_params(checkpoint: str) -> tuple[str, ...]:
    """affordance_node parameters for ``checkpoint`` (empty: the shipped model, if present)."""
    if checkpoint:
        return (f"checkpoint:={checkpoint}",)
    if not (DEFAULT_CHECKPOINT / "config.json").is_file():
        print(
            f"note: no shipped model at {DEFAULT_CHECKPOINT} yet; using the untrained 'tiny' "
            "preset, so the mask (and the grasp) land wherever its random weights say"
        )
        return ("preset:=tiny",)
    return ()


def pick_with_feedback(session: SimPickSession, query: str, timeout_s: float = 600.0):
    """Run the pick as a goal of grasp_node's ``~/pick`` action, printing each stage and motion
    as its feedback arrives, and return the action's result (the fields of the Pick service's
    response). Ctrl-C cancels the goal: the arm holds, and the result says where it stopped."""
    from rclpy.action import ActionClient

    from voxafford_interfaces.action import Pick as PickAction

    client = ActionClient(session.node, PickAction, "/grasp_node/pick")
    deadline = time.monotonic() + timeout_s

    def spin_until(done, what: str) -> None:
        while not done():
            session.procs.check()
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out waiting for {what}")
            session.executor.spin_once(timeout_sec=0.1)

    def on_feedback(msg) -> None:
        fb = msg.feedback
        print(f"    {fb.stage}{': ' + fb.message if fb.message else ''}", flush=True)

    try:
        spin_until(client.server_is_ready, "the /grasp_node/pick action server")
        sent = client.send_goal_async(PickAction.Goal(query=query), feedback_callback=on_feedback)
        spin_until(sent.done, "the goal to be accepted")
        handle = sent.result()
        if not handle.accepted:
            raise RuntimeError("grasp_node refused the pick goal")
        result = handle.get_result_async()
        try:
            spin_until(result.done, "the pick's result")
        except KeyboardInterrupt:
            print("  canceling the pick ...", flush=True)
            handle.cancel_goal_async()
            deadline = time.monotonic() + 60.0
            spin_until(result.done, "the canceled pick's result")
        return result.result().result
    finally:
        client.destroy()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Closed-loop VoxAfford pick in simulation")
    parser.add_argument("--object", default="mug", choices=sorted(OBJECT_QUERIES))
    parser.add_argument(
        "--mesh",
        default="",
        help="pick a committed real mesh instead (voxafford_core/data/heldout/real: "
        "mug_pybullet, mug_libero, pan_frypan, ...), placed at --seed's pose",
    )
    parser.add_argument("--query", default=None, help="default: a query for the object")
    parser.add_argument("--seed", type=int, default=0, help="object shape and pose")
    parser.add_argument("--checkpoint", default="", help="default: the shipped model")
    parser.add_argument("--out", default="build/demo", help="picture and node logs")
    parser.add_argument(
        "--camera-scale",
        type=float,
        default=0.5,
        help="camera resolution relative to 640x576 (1.0 = the Femto Bolt's)",
    )
    args = parser.parse_args(argv)
    mesh = None
    if args.mesh:
        from sim.mesh_objects import real_mesh_targets

        try:
            (mesh,) = real_mesh_targets([args.mesh])
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        args.object = mesh["query_name"]
    default_query = f"grasp the {args.object}"
    if mesh is not None and mesh["handle"]:
        default_query += " by its handle"
    query = args.query or OBJECT_QUERIES.get(args.object, default_query)
    out = Path(args.out).resolve()
    model = model_params(args.checkpoint)
    what = f"the real mesh {args.mesh}" if mesh else f"a simulated {args.object}"
    print(f"VoxAfford-ROS demo: '{query}' on {what} (seed {args.seed})")
    if mesh and mesh["note"]:
        print(f"  {args.mesh}: {mesh['note']} to fit the Panda's 8 cm stroke")
    print(f"  nodes: sim_node, affordance_node, grasp_node (logs in {out})")
    t_start = time.monotonic()
    try:
        # A mesh replaces the object the simulator starts with (one of its own categories).
        start = args.object if args.object in OBJECT_QUERIES else "mug"
        session = SimPickSession(
            out, object=start, seed=args.seed, model=model, camera_scale=args.camera_scale
        )
    except (RuntimeError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    try:
        print(f"  nodes up in {time.monotonic() - t_start:.1f} s; waiting for the cameras ...")
        if mesh is not None:
            placed = session.reset(seed=args.seed, timeout_s=300.0, **mesh["reset"])
            if not placed.success:
                print(f"error: {placed.message}", file=sys.stderr)
                return 1
        try:  # before the wait: rendering the truth pauses the cameras
            region = session.true_region(query)
        except RuntimeError as exc:
            region = None
            print(f"  (no ground truth to judge the grasp by: {exc})")
        if not session.wait_for_clouds():
            print("error: affordance_node never received the camera clouds", file=sys.stderr)
            return 1
        print(f"  sending '{query}' to the /grasp_node/pick action ...")
        reply = pick_with_feedback(session, query)
        truth = session.truth()
        latest = dict(session.latest)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()

    print(f"\n  outcome: {'SUCCESS' if reply.success else 'FAILED'}: {reply.message}")
    if truth:
        print(
            f"  simulator: held={truth.get('held')} lifted={truth.get('lifted')} "
            f"gripper {1000 * truth.get('gripper_width', 0):.1f} mm"
        )
    if region is not None and reply.grasp_width > 0:
        on_region, frac_a, frac_b = grasp_on_region(
            pose_to_matrix(reply.grasp_pose.pose), float(reply.grasp_width), *region
        )
        print(
            f"  grasp on the object's true affordance region: {'yes' if on_region else 'NO'} "
            f"({frac_a:.0%} and {frac_b:.0%} of the points at the two contacts)"
        )
    print("  timings:")
    for t in reply.timings:
        print(f"    {t.stage:10s} {t.ms / 1000:8.2f} s")
    print(f"    {'wall':10s} {time.monotonic() - t_start:8.2f} s (including start-up)")
    if "affordance" in latest:
        cloud = latest["affordance"]
        grasp = pose_to_matrix(reply.grasp_pose.pose) if reply.grasp_width > 0 else None
        figure = save_pick_figure(
            out / "pick.png",
            scene=cloud_to_xyz(latest["fused"]) if "fused" in latest else None,
            object_points=cloud_to_xyz(cloud, copy=True),
            scores=read_field(cloud, "affordance"),
            mask=read_field(cloud, "mask").astype(bool),
            grasp_pose=grasp,
            grasp_width=float(reply.grasp_width),
            title=f"'{query}': {'picked' if reply.success else 'failed'}",
        )
        print(f"\n  picture: {figure}")
    return 0 if reply.success else 2


if __name__ == "__main__":
    raise SystemExit(main())
