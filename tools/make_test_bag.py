"""Record the small camera bag that ships as test data (test/data/sim_mug/).

A simulated mug on the table, three cameras at 160x144, a few frames each plus camera_info and
joint_states, recorded by the real bag_record node from the real sim_node over DDS, and the
cameras' calibration file beside it, with the scene's ground truth (``ground_truth.npz``: dense
surface samples of the mug in the base frame, ``surface_points (S, 3)``, and which of them are
its handle, ``surface_region (S,)``; a cloud point is on the handle when its nearest sample
within 1 cm is). Run through make so the ROS environment is set:

    make setup && .venv/bin/python tools/make_test_bag.py   (with the Makefile's environment)
"""

from __future__ import annotations

import argparse
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter

from voxafford_ros.bag_record import BagRecorder
from voxafford_ros.sim_node import SimNode

TOPICS = (
    [f"/camera_{i}/points" for i in range(3)]
    + [f"/camera_{i}/camera_info" for i in range(3)]
    + ["/joint_states"]
)


def write_ground_truth(sim: SimNode, path: Path, seed: int) -> None:
    """The simulated object's surface samples and pick region, as the simulator knows them."""

    def read():
        world = sim.world
        points, parts = world.object_surface_base()
        obj = world.object
        return points, parts, obj.surface_region, list(obj.mesh.part_names), world.object_pose()

    points, parts, region, names, pose = sim._call(read)
    np.savez_compressed(
        path,
        surface_points=points.astype(np.float32),
        surface_region=np.asarray(region, dtype=bool),
        surface_parts=parts.astype(np.int8),
        part_names=np.array(names),
        region_parts=np.array(sorted({names[p] for p in parts[region]})),
        object_pose=pose,
        category=np.array("mug"),
        seed=np.array(seed),
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("test/data/sim_mug"))
    parser.add_argument("--frames", type=int, default=4, help="clouds per camera")
    args = parser.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    rclpy.init()
    sim = SimNode(
        parameter_overrides=[
            Parameter("object", value="mug"),
            Parameter("seed", value=7),
            Parameter("camera_scale", value=0.25),
            Parameter("camera_rate_hz", value=2.0),
            Parameter("real_time_factor", value=1.0),
            Parameter("calibration_file", value=str(args.out / "cameras.yaml")),
        ]
    )
    recorder = BagRecorder(
        parameter_overrides=[
            Parameter("output", value=str(args.out / "bag")),
            Parameter("topics", value=TOPICS),
        ]
    )
    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(sim)
    executor.add_node(recorder)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        counts = recorder.writer.counts
        if all(counts.get(t, 0) >= args.frames for t in TOPICS[:3]):
            break
        time.sleep(0.1)
    executor.shutdown(timeout_sec=5)
    recorder.close()
    write_ground_truth(sim, args.out / "ground_truth.npz", seed=7)
    sim.close()
    print(recorder.writer.counts)
    rclpy.try_shutdown()
    size = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"wrote {args.out} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
