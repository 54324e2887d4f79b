"""`make demo`: the closed-loop pick in simulation with the shipped default model.

Starts ``sim_node``, ``affordance_node`` and ``grasp_node`` as separate processes, exactly as
``ros2 run voxafford_ros <node>`` would, asks ``/grasp_node/pick`` for the query, prints the
outcome with per-stage timings and writes a picture of the scene with the predicted mask and
the grasp. Logs of every node go to the output folder.

    make demo DEMO_ARGS="--object pan --query 'grasp the pan by its handle'"
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from msg_adapters.geometry import pose_to_matrix
from msg_adapters.point_cloud2 import cloud_to_xyz, read_field
from voxafford_core.predictor import DEFAULT_CHECKPOINT
from voxafford_core.scene_figure import save_pick_figure
from voxafford_interfaces.srv import DetectAffordance, Pick

OBJECT_QUERIES = {
    "mug": "grasp the mug by its handle",
    "cup": "grasp the cup",
    "fruit": "pick up the fruit",
    "ladle": "grasp the ladle by its handle",
    "pan": "grasp the pan by its handle",
}


def executable(name: str) -> str:
    path = Path(get_package_prefix("voxafford_ros")) / "lib" / "voxafford_ros" / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing; run `make setup`")
    return str(path)


class Processes:
    """Node processes in their own process groups, logging to files; stopped with SIGINT."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *params: str) -> None:
        args = [executable(name), "--ros-args"]
        for p in params:
            args += ["-p", p]
        log = open(self.out / f"{name}.log", "w")
        self.procs[name] = subprocess.Popen(
            args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )

    def check(self) -> None:
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                tail = (self.out / f"{name}.log").read_text()[-2000:]
                raise RuntimeError(f"{name} exited with code {proc.returncode}:\n{tail}")

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Closed-loop VoxAfford pick in simulation")
    parser.add_argument("--object", default="mug", choices=sorted(OBJECT_QUERIES))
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
    parser.add_argument("--timeout", type=float, default=400.0, help="seconds for the pick")
    args = parser.parse_args(argv)
    query = args.query or OBJECT_QUERIES[args.object]
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    calibration = out / "cameras.yaml"

    model = ["checkpoint:=" + args.checkpoint] if args.checkpoint else []
    if not args.checkpoint and not (DEFAULT_CHECKPOINT / "config.json").is_file():
        print(
            f"note: no shipped model at {DEFAULT_CHECKPOINT} yet; using the untrained 'tiny' "
            "preset, so the mask (and the grasp) land wherever its random weights say"
        )
        model = ["preset:=tiny"]
    print(f"VoxAfford-ROS demo: '{query}' on a simulated {args.object} (seed {args.seed})")
    print(f"  nodes: sim_node, affordance_node, grasp_node (logs in {out})")

    procs = Processes(out)
    t_start = time.monotonic()
    rclpy.init()
    node = rclpy.create_node("voxafford_demo")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    latest: dict[str, object] = {}
    node.create_subscription(
        PointCloud2,
        "/affordance_node/affordance_cloud",
        lambda m: latest.__setitem__("affordance", m),
        1,
    )
    node.create_subscription(
        PointCloud2, "/affordance_node/fused_cloud", lambda m: latest.__setitem__("fused", m), 1
    )
    node.create_subscription(
        String,
        "/sim_node/ground_truth",
        lambda m: latest.__setitem__("truth", json.loads(m.data)),
        10,
    )
    client = node.create_client(Pick, "/grasp_node/pick")
    detect = node.create_client(DetectAffordance, "/affordance_node/detect_affordance")
    try:
        procs.start(
            "sim_node",
            f"object:={args.object}",
            f"seed:={args.seed}",
            "real_time_factor:=0.0",
            f"camera_scale:={args.camera_scale}",
            f"calibration_file:={calibration}",
        )
        deadline = time.monotonic() + 120
        while not calibration.is_file():  # sim_node writes it once the scene stands
            procs.check()
            if time.monotonic() > deadline:
                raise RuntimeError("sim_node did not start within 120 s")
            time.sleep(0.2)
        procs.start(
            "affordance_node",
            f"perception.calibration_file:={calibration}",
            "perception.max_cloud_age_s:=2.0",  # simulated cameras render at a few Hz
            *model,
        )
        procs.start("grasp_node")
        deadline = time.monotonic() + 180  # the model loads in affordance_node
        for waiting in (detect, client):
            while not waiting.wait_for_service(timeout_sec=1.0):
                procs.check()
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{waiting.srv_name} did not come up within 180 s")
        t_ready = time.monotonic()
        print(f"  nodes up in {t_ready - t_start:.1f} s; asking /grasp_node/pick ...")
        time.sleep(2.0)  # a few camera frames reach affordance_node
        future = client.call_async(Pick.Request(query=query))
        deadline = time.monotonic() + args.timeout
        while not future.done():
            executor.spin_once(timeout_sec=0.1)
            procs.check()
            if time.monotonic() > deadline:
                raise RuntimeError(f"no answer from /grasp_node/pick in {args.timeout:.0f} s")
        for _ in range(10):
            executor.spin_once(timeout_sec=0.05)
        reply = future.result()
    except Exception as exc:
        print(f"error: {exc}", file=sys.stderr)
        procs.stop()
        node.destroy_node()
        rclpy.try_shutdown()
        return 1

    procs.stop()
    truth = latest.get("truth") or {}
    print(f"\n  outcome: {'SUCCESS' if reply.success else 'FAILED'}: {reply.message}")
    if truth:
        print(
            f"  simulator: held={truth.get('held')} lifted={truth.get('lifted')} "
            f"gripper {1000 * truth.get('gripper_width', 0):.1f} mm"
        )
    print("  timings:")
    for t in reply.timings:
        print(f"    {t.stage:10s} {t.ms / 1000:8.2f} s")
    print(f"    {'wall':10s} {time.monotonic() - t_start:8.2f} s (including start-up)")

    figure = None
    if "affordance" in latest:
        cloud = latest["affordance"]
        grasp = pose_to_matrix(reply.grasp_pose.pose) if reply.grasp_width > 0 else None
        fused = cloud_to_xyz(latest["fused"]) if "fused" in latest else None
        figure = save_pick_figure(
            out / "pick.png",
            scene=fused,
            object_points=cloud_to_xyz(cloud, copy=True),
            scores=read_field(cloud, "affordance"),
            mask=read_field(cloud, "mask").astype(bool),
            grasp_pose=grasp,
            grasp_width=float(reply.grasp_width),
            title=f"'{query}': {'picked' if reply.success else 'failed'}",
        )
        print(f"\n  picture: {figure}")
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if reply.success else 2


if __name__ == "__main__":
    np.set_printoptions(precision=3, suppress=True)
    raise SystemExit(main())
