"""Record the small camera bag that ships as test data (test/data/sim_mug/).

A simulated mug on the table, three cameras at 160x144, a few frames each plus camera_info and
joint_states, recorded by the real bag_record node from the real sim_node over DDS, and the
cameras' calibration file beside it. Run through make so the ROS environment is set:

    make setup && .venv/bin/python tools/make_test_bag.py   (with the Makefile's environment)
"""

from __future__ import annotations

import argparse
import shutil
import sys
import threading
import time
from pathlib import Path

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
    sim.close()
    print(recorder.writer.counts)
    rclpy.try_shutdown()
    size = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"wrote {args.out} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
