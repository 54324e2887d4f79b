"""Across processes: affordance_node started from its `ros2 run` executable, the shipped camera bag
of a simulated mug played into it by the bag_play executable, and a client calling
~/detect_affordance over DDS."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor

from msg_adapters.point_cloud2 import cloud_to_xyz
from voxafford_interfaces.srv import DetectAffordance
from voxafford_ros.supervisor import NodeProcesses

DATA = Path(__file__).resolve().parents[1] / "data" / "sim_mug"  # tools/make_test_bag.py


@pytest.mark.slow
def test_bag_drives_the_node_as_live_cameras(ros_context, spin_until, tmp_path) -> None:
    import rclpy

    procs = NodeProcesses(tmp_path)
    procs.start(
        "affordance_node",
        "preset:=tiny",
        f"perception.calibration_file:={DATA / 'cameras.yaml'}",
        "use_sim_time:=true",  # the bag's /clock: its clouds are as fresh as when recorded
        "perception.max_cloud_age_s:=1.5",  # the bag's cameras ran at 2 Hz
    )
    client_node = rclpy.create_node("detect_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client_node)
    client = client_node.create_client(DetectAffordance, "/affordance_node/detect_affordance")
    try:
        assert spin_until(executor, client.service_is_ready, timeout_s=120.0), (
            "affordance_node never offered its service"
        )
        procs.start("bag_play", f"bag:={DATA / 'bag'}", "loop:=true")
        deadline = time.monotonic() + 90.0
        reply = None
        while time.monotonic() < deadline:
            procs.check()
            # No object word in the query: the target is the cluster nearest the centre.
            future = client.call_async(DetectAffordance.Request(query="grasp it by the handle"))
            assert spin_until(executor, future.done, timeout_s=60.0)
            reply = future.result()
            if reply.success and "stale" not in reply.message:
                break  # all three cameras were used
            time.sleep(0.5)  # the first clouds and /clock may still be on their way
        assert reply is not None and reply.success, reply.message if reply else "no reply"
        xyz = cloud_to_xyz(reply.cloud)
        assert reply.cloud.width == len(xyz) > 100, reply.message
        # The target is the mug: a hand-sized cluster where the simulator places objects.
        extent = xyz.max(axis=0) - xyz.min(axis=0)
        assert np.all(extent < 0.2) and 0.05 < extent[2] < 0.15
        assert 0.4 < xyz[:, 0].mean() < 0.65 and abs(xyz[:, 1].mean()) < 0.2
    finally:
        codes = procs.stop()
        executor.shutdown()
        client_node.destroy_node()
    logs = {name: (tmp_path / f"{name}.log").read_text() for name in codes}
    assert codes["affordance_node"] == 0, logs["affordance_node"][-3000:]
    for name, text in logs.items():
        assert "Traceback" not in text, f"{name}:\n{text[-3000:]}"
