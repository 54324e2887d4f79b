"""The layering of STYLE.md: the core and sim import with ROS absent; adapters need no rclpy."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

BLOCKER = textwrap.dedent(
    """
    import importlib.abc, pkgutil, sys
    BLOCKED = {blocked!r}

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{{name}} is blocked in this test")
            return None

    sys.meta_path.insert(0, Block())
    import {package}
    names = [m.name for m in pkgutil.walk_packages({package}.__path__, "{package}.")]
    for name in names:
        __import__(name)
    print(len(names))
    """
)

ROS_TOP_LEVEL = [
    "rclpy",
    "rosidl_runtime_py",
    "sensor_msgs",
    "std_msgs",
    "geometry_msgs",
    "trajectory_msgs",
    "visualization_msgs",
    "builtin_interfaces",
    "voxafford_interfaces",
    "voxafford_ros",
    "msg_adapters",
    "rosbags",
    "ament_index_python",
]


@pytest.mark.parametrize("package", ["voxafford_core", "sim"])
def test_imports_without_ros(package: str) -> None:
    code = BLOCKER.format(blocked=ROS_TOP_LEVEL, package=package)
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]


def test_adapters_import_without_rclpy() -> None:
    code = BLOCKER.format(blocked=["rclpy", "voxafford_ros"], package="msg_adapters")
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert int(result.stdout.strip().splitlines()[-1]) >= 4
