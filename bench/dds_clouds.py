"""Camera clouds across processes over Fast DDS: the project's profile against Fast DDS's defaults.

One process publishes three cameras' XYZRGB clouds (16 bytes a point, as an RGB-D driver
publishes registered clouds) back to back, best effort with sensor-data QoS, as three cameras
or ``sim_node`` do; another subscribes to all three and counts what arrives. Each
configuration is run in turn in the same session, at half (320 x 288, 1.47 MB a cloud) and full
(640 x 576, 5.9 MB) resolution:

- ``profile``: the environment every process of the project gets, with ``config/fastdds.xml``
  (a 32 MiB shared-memory segment, UDP on loopback);
- ``default``: the same without the profile (Fast DDS's 512 KiB shared-memory segment).

Prints, per resolution and configuration, the clouds received of those published and the
ratio profile / default; the last line is JSON.

Run: ``make bench-dds_clouds`` (``BENCH_ARGS="--rate 2 --seconds 10"``), or
``python bench/dds_clouds.py`` in a shell that sourced ``.venv/setup.bash``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

TOPICS = [f"/bench_camera_{i}/points" for i in range(3)]

_PUBLISH = """
import sys, time
import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2, PointField

topics = sys.argv[1].split(",")
scale, rate, seconds = (float(a) for a in sys.argv[2:5])
rclpy.init()
node = rclpy.create_node("bench_cloud_publisher")
pubs = [node.create_publisher(PointCloud2, t, qos_profile_sensor_data) for t in topics]
w, h = int(640 * scale), int(576 * scale)
msg = PointCloud2(height=h, width=w, point_step=16, row_step=16 * w, is_dense=False)
msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate(("x", "y", "z", "rgb"))]
msg.data = np.random.default_rng(0).random(w * h * 4, dtype=np.float32).tobytes()
deadline = time.monotonic() + 30
while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
time.sleep(0.5)
n, start = 0, time.monotonic()
while time.monotonic() - start < seconds:
    for p in pubs:
        p.publish(msg)
    n += 1
    time.sleep(max(0.0, start + n / rate - time.monotonic()))
print(n, flush=True)
time.sleep(1.5)
node.destroy_node()
rclpy.shutdown()
"""

_SUBSCRIBE = """
import select, sys
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

topics = sys.argv[1].split(",")
rclpy.init()
node = rclpy.create_node("bench_cloud_subscriber")
counts = dict.fromkeys(topics, 0)
for t in topics:
    node.create_subscription(
        PointCloud2, t, lambda m, t=t: counts.__setitem__(t, counts[t] + 1), qos_profile_sensor_data
    )
# Until the parent closes stdin (the publisher is done).
while not select.select([sys.stdin], [], [], 0)[0]:
    rclpy.spin_once(node, timeout_sec=0.05)
print(",".join(str(counts[t]) for t in topics), flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def run(env: dict[str, str], scale: float, rate: float, seconds: float) -> tuple[int, list[int]]:
    """Publish for ``seconds``; returns bursts published and clouds received per camera."""
    topics = ",".join(TOPICS)
    sub = subprocess.Popen(
        [sys.executable, "-c", _SUBSCRIBE, topics],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    pub = subprocess.run(
        [sys.executable, "-c", _PUBLISH, topics, str(scale), str(rate), str(seconds)],
        env=env,
        capture_output=True,
        text=True,
        timeout=seconds + 60,
        check=True,
    )
    try:
        out, _ = sub.communicate(timeout=30)  # closes its stdin: it prints its counts
    except subprocess.TimeoutExpired:
        sub.kill()
        out, _ = sub.communicate()
    received = [int(x) for x in out.strip().split(",")] if out.strip() else [0] * len(TOPICS)
    return int(pub.stdout.split()[0]), received


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=5.0, help="bursts of three per second")
    parser.add_argument("--seconds", type=float, default=8.0, help="publishing time per run")
    args = parser.parse_args(argv)
    profile = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", "")
    if not profile:
        raise SystemExit(
            "FASTRTPS_DEFAULT_PROFILES_FILE is not set: run it with make bench-dds_clouds"
        )
    configs = {
        "profile": dict(os.environ),
        "default": {k: v for k, v in os.environ.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"},
    }
    results: dict[str, dict] = {}
    print(f"{'resolution':12s} {'config':8s} {'received':>14s}  per camera")
    base = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    runs = 0
    for name, scale in (("320x288", 0.5), ("640x576", 1.0)):
        row = {}
        for config, env in configs.items():
            # Each run on a domain of its own (101-200), so that no participant of the one
            # before is matched.
            env = {**env, "ROS_DOMAIN_ID": str((base + runs) % 100 + 101)}
            runs += 1
            bursts, received = run(env, scale, args.rate, args.seconds)
            row[config] = {
                "published": 3 * bursts,
                "received": sum(received),
                "per_camera": received,
            }
            print(
                f"{name:12s} {config:8s} {sum(received):6d} of {3 * bursts:4d}  {received}",
                flush=True,
            )
        share = {c: r["received"] / max(r["published"], 1) for c, r in row.items()}
        row["ratio"] = round(share["profile"] / max(share["default"], 1e-9), 2)
        print(f"{name:12s} profile / default: {row['ratio']:.2f}x the clouds", flush=True)
        results[name] = row
    print(json.dumps({"rate_hz": args.rate, "seconds": args.seconds, "results": results}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
