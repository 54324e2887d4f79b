"""The project's Fast DDS profile (config/fastdds.xml): camera clouds published back to back by
another process all arrive, best effort.

Three 320 x 288 clouds (1.47 MB each) published one after the other twice a second: with Fast
DDS's default 512 KiB shared-memory segment 2 of 30 arrived in one run, with the profile's 32 MiB
segment 30 of 30 (`make bench-dds_clouds` measures both side by side at other sizes and rates;
docs/benchmarks.md).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import rclpy
from node_rig import stop_process_group, wait_until
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

ROOT = Path(__file__).resolve().parents[2]
TOPICS = [f"/burst_camera_{i}/points" for i in range(3)]
BURSTS = 10

# Another process: waits until all three topics have a subscriber, then publishes BURSTS
# bursts of three half-resolution XYZRGB clouds, one burst every 0.5 s.
PUBLISHER = f"""
import time
import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2, PointField

rclpy.init()
node = rclpy.create_node("burst_publisher")
pubs = [node.create_publisher(PointCloud2, t, qos_profile_sensor_data) for t in {TOPICS!r}]
w, h = 320, 288
msg = PointCloud2(height=h, width=w, point_step=16, row_step=16 * w, is_dense=False)
msg.fields = [
    PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
    for i, n in enumerate(("x", "y", "z", "rgb"))
]
msg.data = np.random.default_rng(0).random(w * h * 4, dtype=np.float32).tobytes()
deadline = time.monotonic() + 60
while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
time.sleep(0.5)
for _ in range({BURSTS}):
    for p in pubs:
        p.publish(msg)
    time.sleep(0.5)
print("published", flush=True)
time.sleep(2.0)
node.destroy_node()
rclpy.shutdown()
"""


def test_the_environment_names_the_projects_profile() -> None:
    assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(ROOT / "config" / "fastdds.xml")
    assert Path(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]).is_file()


def test_bursts_of_three_camera_clouds_from_another_process_all_arrive() -> None:
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("burst_subscriber", context=context)
    counts = dict.fromkeys(TOPICS, 0)
    sizes: set[int] = set()
    lock = threading.Lock()

    def receive(topic: str):
        def callback(msg: PointCloud2) -> None:
            with lock:
                counts[topic] += 1
                sizes.add(len(msg.data))

        return callback

    for topic in TOPICS:
        node.create_subscription(PointCloud2, topic, receive(topic), qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    proc = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        finished = wait_until(lambda: proc.poll() is not None, 90.0)
        time.sleep(0.5)  # the last burst's callbacks
    finally:
        output, _ = stop_process_group(proc)
        executor.shutdown(timeout_sec=5)
        node.destroy_node()
        context.try_shutdown()
    assert finished and "published" in output, output
    assert sizes == {320 * 288 * 16}
    # All 30 with the profile (2 of 30 in one run with Fast DDS's default segment); one burst
    # of slack for a loaded machine.
    assert sum(counts.values()) >= 3 * (BURSTS - 1), counts
    assert min(counts.values()) >= BURSTS - 2, counts
