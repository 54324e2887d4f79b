"""Across processes: affordance_node started from its `ros2 run` executable, a camera bag played
into it by the bag_play executable, and a client calling ~/detect_affordance over DDS."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message

from msg_adapters.point_cloud2 import cloud_to_xyz, create_cloud
from msg_adapters.time import ns_to_stamp
from voxafford_core.perception.calibration import save_calibration
from voxafford_core.perception.synthetic import render_scene
from voxafford_interfaces.srv import DetectAffordance
from voxafford_ros.bag_io import BagWriter


def executable(name: str) -> str:
    return str(Path(get_package_prefix("voxafford_ros")) / "lib" / "voxafford_ros" / name)


def write_scene_bag(path: Path, calibration_path: Path, seconds: float = 3.0) -> None:
    """Three cameras of a synthetic tabletop scene at 5 Hz, as a camera rig would record them."""
    scene = render_scene(width=240, height=216, seed=3)
    save_calibration(scene.calibration, calibration_path)
    writer = BagWriter(path, "mcap")
    t0 = 1_700_000_000_000_000_000
    for k in range(3):
        writer.add_topic(f"/camera_{k}/points", "sensor_msgs/msg/PointCloud2")
    for step in range(int(seconds * 5)):
        stamp = t0 + step * 200_000_000
        for k in range(3):
            frame = f"camera_{k}_depth_optical_frame"
            msg = create_cloud(scene.clouds[frame], frame_id=frame, stamp=ns_to_stamp(stamp))
            writer.write(f"/camera_{k}/points", stamp + 5_000_000, serialize_message(msg))
    writer.close()


def stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
    return out or ""


@pytest.mark.slow
def test_bag_drives_the_node_as_live_cameras(ros_context, spin_until, tmp_path) -> None:
    import rclpy

    bag, calibration = tmp_path / "scene", tmp_path / "cameras.yaml"
    write_scene_bag(bag, calibration)
    common = dict(
        start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    node_proc = subprocess.Popen(
        [
            executable("affordance_node"),
            "--ros-args",
            "-p",
            "preset:=tiny",
            "-p",
            f"perception.calibration_file:={calibration}",
            "-p",
            "use_sim_time:=true",
        ],
        **common,
    )
    player = None
    client_node = rclpy.create_node("detect_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client_node)
    client = client_node.create_client(DetectAffordance, "/affordance_node/detect_affordance")
    try:
        assert spin_until(executor, lambda: client.service_is_ready(), timeout_s=120.0), (
            "affordance_node never offered its service"
        )
        player = subprocess.Popen(
            [executable("bag_play"), "--ros-args", "-p", f"bag:={bag}", "-p", "loop:=true"],
            **common,
        )
        deadline = time.monotonic() + 90.0
        reply = None
        while time.monotonic() < deadline:
            future = client.call_async(DetectAffordance.Request(query="grasp it by the handle"))
            assert spin_until(executor, future.done, timeout_s=60.0)
            reply = future.result()
            if reply.success:
                break
            time.sleep(0.5)  # the first clouds and /clock may still be on their way
        assert reply is not None and reply.success, reply.message if reply else "no reply"
        xyz = cloud_to_xyz(reply.cloud)
        # Every point of the target lies on the mug (radius 4 cm, handle to 8 cm from its axis).
        assert np.linalg.norm(xyz[:, :2] - [0.55, 0.04], axis=1).max() < 0.09
        assert reply.cloud.width == len(xyz) > 100
    finally:
        logs = stop(player) if player is not None else ""
        node_logs = stop(node_proc)
        executor.shutdown()
        client_node.destroy_node()
    assert node_proc.returncode == 0, node_logs[-3000:]
    assert "Traceback" not in node_logs, node_logs[-3000:]
    assert "Traceback" not in logs, logs[-3000:]
