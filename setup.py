"""ament_python package voxafford_ros: the library packages plus the ROS 2 nodes.

Built by colcon in a ROS 2 workspace (``colcon build``), or by ``make`` into ``.venv`` from the
ros-jazzy-* PyPI wheels. Either way the ament index marker, ``share/voxafford_ros/package.xml``
and one executable per node under ``lib/voxafford_ros/`` are installed, which is what
``ros2 run voxafford_ros <node>`` looks for.
"""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "voxafford_ros"
HERE = Path(__file__).resolve().parent


def _tree(src: str, dest: str) -> list[tuple[str, list[str]]]:
    """data_files entries that install every file under ``src`` (if present) below ``dest``."""
    root = HERE / src
    if not root.is_dir():
        return []
    entries: dict[str, list[str]] = {}
    for path in sorted(root.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            rel = path.relative_to(HERE)
            entries.setdefault(str(Path(dest) / path.parent.relative_to(root)), []).append(str(rel))
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(
        include=["voxafford_core*", "msg_adapters*", "voxafford_ros*", "sim*"],
    ),
    # The shipped checkpoint lives in a data folder, not a package: name it explicitly.
    package_data={
        "voxafford_core": [
            "checkpoints/*/*.json",
            "checkpoints/*/*.safetensors",
            # Held-out evaluation data: natural-language queries and the labelled real meshes.
            "data/heldout/*.json",
            "data/heldout/real/*",
            "data/heldout/real/*/*",
        ]
    },
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *_tree("config", f"share/{PACKAGE}/config"),
        *_tree("launch", f"share/{PACKAGE}/launch"),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="VoxAfford-ROS maintainers",
    description="Open-vocabulary 3D affordance detection (VoxAfford) for ROS 2 Jazzy",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            f"affordance_node = {PACKAGE}.affordance_node:main",
            f"grasp_node = {PACKAGE}.grasp_node:main",
            f"sim_node = {PACKAGE}.sim_node:main",
            f"cloud_inspector = {PACKAGE}.cloud_inspector:main",
            f"bag_record = {PACKAGE}.bag_record:main",
            f"bag_play = {PACKAGE}.bag_play:main",
        ],
    },
)
