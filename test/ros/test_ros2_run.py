"""Executables resolve through the ament index as `ros2 run` does and join the ROS graph."""

from __future__ import annotations

import json
import os
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from msg_adapters.point_cloud2 import create_cloud

PACKAGE = "voxafford_ros"


def ros2_run_path(package: str, executable: str) -> Path:
    """What `ros2 run PACKAGE EXECUTABLE` executes: <prefix>/lib/<package>/<executable>."""
    path = Path(get_package_prefix(package)) / "lib" / package / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise FileNotFoundError(f"no executable {executable!r} in {path.parent}")
    return path


def test_ament_index_install_layout() -> None:
    prefix = Path(get_package_prefix(PACKAGE))
    assert (prefix / "share/ament_index/resource_index/packages" / PACKAGE).is_file()
    assert (Path(get_package_share_directory(PACKAGE)) / "package.xml").is_file()
    declared = {
        ep.name
        for ep in metadata.distribution(PACKAGE).entry_points
        if ep.group == "console_scripts"
    }
    assert "cloud_inspector" in declared
    for name in declared:
        ros2_run_path(PACKAGE, name)


def test_interfaces_are_importable() -> None:
    from voxafford_interfaces.srv import DetectAffordance, Pick

    req = DetectAffordance.Request(query="grasp the mug by its handle", threshold=0.4)
    assert req.object_name == "" and abs(req.threshold - 0.4) < 1e-6
    assert {"cloud", "timings", "num_masked"} <= set(
        DetectAffordance.Response.get_fields_and_field_types()
    )
    assert "grasp_pose" in Pick.Response.get_fields_and_field_types()


def test_executable_starts_and_joins_the_graph(ros_context, spin_until, tmp_path) -> None:
    import rclpy
    from node_rig import stop_process_group

    exe = ros2_run_path(PACKAGE, "cloud_inspector")
    proc = subprocess.Popen(
        [str(exe), "--ros-args", "-p", "topic:=/probe/points", "-p", "report_period_s:=0.2"],
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    node = rclpy.create_node("probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    summaries: list[dict] = []
    node.create_subscription(
        String, "/cloud_inspector/summary", lambda m: summaries.append(json.loads(m.data)), 10
    )
    pub = node.create_publisher(PointCloud2, "/probe/points", qos_profile_sensor_data)
    pts = np.zeros((10, 3), dtype=np.float32)
    pts[:, 0] = np.arange(10)
    pts[3] = np.nan
    try:
        assert spin_until(executor, lambda: "cloud_inspector" in node.get_node_names(), 20.0), (
            "cloud_inspector did not appear on the ROS graph"
        )

        def publish_and_check() -> bool:
            pub.publish(create_cloud(pts, frame_id="probe_frame"))
            return any(s.get("points") == 10 for s in summaries)

        assert spin_until(executor, publish_and_check, 20.0)
        summary = next(s for s in summaries if s.get("points") == 10)
        assert summary["frame_id"] == "probe_frame"
        assert summary["finite_fraction"] == pytest.approx(0.9)
        assert summary["max"][0] == 9.0
    finally:
        out, stopped = stop_process_group(proc, 30.0)
        executor.shutdown()
        node.destroy_node()
    assert stopped, f"cloud_inspector did not stop within 30 s of SIGINT (killed):\n{out}"
    assert proc.returncode == 0, out
