"""The nodes of each VoxAfford-ROS system: executables, parameter files, launch arguments.

One description, read by both ways of starting the nodes, so that the two cannot drift:

- the installed launch files, ``ros2 launch voxafford_ros demo.launch.py object:=pan`` and
  ``ros2 launch voxafford_ros affordance.launch.py calibration_file:=cameras.yaml``, are
  wrappers over :func:`launch_description`;
- :mod:`voxafford_ros.supervisor` (``make demo``, ``bench/pick.py``, the end-to-end tests), where
  ``launch`` is not installed, starts the same executables with the same parameter files and
  :meth:`System.node_parameters` for the arguments.

A system's parameter files live in ``config/`` and are installed to
``share/voxafford_ros/config/``; a node reads its own section of each (``<node>:
ros__parameters:``), later files overriding earlier ones, then the launch arguments' values.
Importing this module needs neither rclpy nor launch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

PACKAGE = "voxafford_ros"
CONFIG_TOKEN = "{config}"  # in an argument's default: the installed config folder
_TYPES: dict[str, type] = {"str": str, "int": int, "float": float, "bool": bool}


@dataclasses.dataclass(frozen=True)
class Argument:
    """A launch argument (``name:=value`` on the command line) and the parameters it sets.

    ``sets`` names ``node/parameter`` pairs (``affordance_node/perception.calibration_file``);
    ``default`` is the command-line text, in which ``{config}`` stands for the installed
    config folder.
    """

    name: str
    default: str
    type: str
    description: str
    sets: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise ValueError(f"argument {self.name!r}: type must be one of {list(_TYPES)}")
        if not self.sets or any(s.count("/") != 1 for s in self.sets):
            raise ValueError(f"argument {self.name!r}: sets must list 'node/parameter' pairs")

    def resolved_default(self, config_dir: str | Path) -> str:
        """The default with ``{config}`` replaced by ``config_dir``."""
        return self.default.replace(CONFIG_TOKEN, str(config_dir))

    def parse(self, text: str) -> Any:
        """The command-line ``text`` as this argument's type; ``ValueError`` if it is not one."""
        if self.type == "bool":
            if text.lower() not in ("true", "false"):
                raise ValueError(f"argument {self.name}:={text!r} must be true or false")
            return text.lower() == "true"
        try:
            return _TYPES[self.type](text)
        except ValueError:
            raise ValueError(f"argument {self.name}:={text!r} must be a {self.type}") from None


@dataclasses.dataclass(frozen=True)
class NodeDescription:
    """One node: its executable (``lib/voxafford_ros/<name>``, also its node name), its
    parameter files under ``config/`` and topic remappings ``(from, to)``. ``configs`` are the
    configuration dataclasses (``module:Class``) it declares its parameters from."""

    name: str
    params_files: tuple[str, ...]
    configs: tuple[str, ...]
    remappings: tuple[tuple[str, str], ...] = ()
    package: str = PACKAGE

    @property
    def executable(self) -> str:
        return self.name


@dataclasses.dataclass(frozen=True)
class System:
    """Nodes started together, and the launch arguments that configure them."""

    name: str
    description: str
    nodes: tuple[NodeDescription, ...]
    arguments: tuple[Argument, ...]

    def __post_init__(self) -> None:
        names = {n.name for n in self.nodes}
        for arg in self.arguments:
            for target in arg.sets:
                if target.split("/")[0] not in names:
                    raise ValueError(
                        f"{self.name}: argument {arg.name!r} sets {target!r}, "
                        f"but the system's nodes are {sorted(names)}"
                    )

    def node(self, name: str) -> NodeDescription:
        for node in self.nodes:
            if node.name == name:
                return node
        raise KeyError(f"{self.name} has no node {name!r}; it has {[n.name for n in self.nodes]}")

    def argument_values(
        self, overrides: Mapping[str, str] | None = None, config_dir: str | Path = ""
    ) -> dict[str, Any]:
        """Every argument's typed value: its default, or its text in ``overrides``.

        Raises ``ValueError`` for an unknown argument or a value of the wrong type.
        """
        known = {a.name: a for a in self.arguments}
        unknown = sorted(set(overrides or {}) - set(known))
        if unknown:
            raise ValueError(
                f"{self.name} has no argument {unknown}; its arguments are {sorted(known)}"
            )
        return {
            name: arg.parse((overrides or {}).get(name, arg.resolved_default(config_dir)))
            for name, arg in known.items()
        }

    def node_parameters(self, node: str, values: Mapping[str, Any]) -> dict[str, Any]:
        """``{dotted parameter: value}`` that the arguments' ``values`` set on ``node``."""
        self.node(node)
        return {
            target.split("/")[1]: values[arg.name]
            for arg in self.arguments
            for target in arg.sets
            if target.split("/")[0] == node
        }


_SIM = NodeDescription(
    "sim_node", params_files=("demo.yaml",), configs=("voxafford_ros.sim_node:SimNodeConfig",)
)
_AFFORDANCE_CONFIGS = (
    "voxafford_ros.affordance_node:AffordanceNodeConfig",
    "voxafford_core.detector:DetectorConfig",
)
_GRASP = NodeDescription(
    "grasp_node",
    params_files=("demo.yaml",),
    configs=("voxafford_ros.grasp_node:GraspNodeConfig",),
)
_MODEL_ARGUMENTS = (
    Argument(
        "checkpoint",
        "",
        "str",
        "Checkpoint directory of the model; empty: the shipped default model",
        ("affordance_node/checkpoint",),
    ),
    Argument(
        "preset",
        "",
        "str",
        "Build this model preset with random weights instead (for tests: tiny); empty: load "
        "the checkpoint",
        ("affordance_node/preset",),
    ),
    Argument("device", "cpu", "str", "Torch device of the model", ("affordance_node/device",)),
)

SYSTEMS: dict[str, System] = {
    system.name: system
    for system in (
        System(
            "affordance",
            "affordance_node on a robot: three depth cameras and their calibration file",
            nodes=(
                NodeDescription(
                    "affordance_node",
                    params_files=("affordance.yaml",),
                    configs=_AFFORDANCE_CONFIGS,
                ),
            ),
            arguments=(
                Argument(
                    "calibration_file",
                    "",
                    "str",
                    "YAML file of the cameras' extrinsics; empty: from TF only",
                    ("affordance_node/perception.calibration_file",),
                ),
                *_MODEL_ARGUMENTS,
            ),
        ),
        System(
            "demo",
            "The closed-loop pick in simulation: sim_node (a Franka and three depth cameras), "
            "affordance_node and grasp_node",
            nodes=(
                _SIM,
                NodeDescription(
                    "affordance_node",
                    params_files=("affordance.yaml", "demo.yaml"),
                    configs=_AFFORDANCE_CONFIGS,
                ),
                _GRASP,
            ),
            arguments=(
                Argument(
                    "object", "mug", "str", "Object the simulator places", ("sim_node/object",)
                ),
                Argument("seed", "0", "int", "Its shape and pose", ("sim_node/seed",)),
                Argument(
                    "camera_scale",
                    "0.5",
                    "float",
                    "Camera resolution relative to 640x576 (1.0 = the Femto Bolt's)",
                    ("sim_node/camera_scale",),
                ),
                Argument(
                    "calibration_file",
                    f"{CONFIG_TOKEN}/sim_cameras.yaml",
                    "str",
                    "The simulated cameras' extrinsics, as sim_node writes them",
                    ("affordance_node/perception.calibration_file",),
                ),
                *_MODEL_ARGUMENTS,
                Argument(
                    "detect_service",
                    "/affordance_node/detect_affordance",
                    "str",
                    "Where grasp_node asks for the mask (/sim_node/ground_truth_affordance: the "
                    "simulator's true region)",
                    ("grasp_node/detect_service",),
                ),
            ),
        ),
    )
}


def config_dir() -> Path:
    """``share/voxafford_ros/config`` of the installed package (found by the ament index)."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(PACKAGE)) / "config"


def nested(parameters: Mapping[str, Any]) -> dict[str, Any]:
    """``{"perception.voxel_size": 0.005}`` -> ``{"perception": {"voxel_size": 0.005}}``, as
    parameter files nest them."""
    tree: dict[str, Any] = {}
    for name, value in parameters.items():
        *parents, leaf = name.split(".")
        branch = tree
        for part in parents:
            branch = branch.setdefault(part, {})
        branch[leaf] = value
    return tree


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """The inverse of :func:`nested`: a parameter file's section as dotted names."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def launch_description(name: str):
    """``launch.LaunchDescription`` of system ``name``: one ``DeclareLaunchArgument`` per
    argument and one ``launch_ros`` ``Node`` per node, with its parameter files and then the
    arguments it takes. Needs ``launch`` and ``launch_ros`` (a ROS 2 install)."""
    try:
        from launch.actions import DeclareLaunchArgument
        from launch.substitutions import LaunchConfiguration
        from launch_ros.actions import Node
        from launch_ros.parameter_descriptions import ParameterValue

        from launch import LaunchDescription
    except ImportError as exc:
        raise ImportError(
            f"ros2 launch needs the launch and launch_ros packages ({exc}); without them "
            "start the nodes with voxafford_ros.supervisor, or each by its name"
        ) from None
    system = SYSTEMS[name]
    configs = config_dir()
    actions: list = [
        DeclareLaunchArgument(
            arg.name, default_value=arg.resolved_default(configs), description=arg.description
        )
        for arg in system.arguments
    ]
    for node in system.nodes:
        from_arguments = {
            target.split("/")[1]: ParameterValue(
                LaunchConfiguration(arg.name), value_type=_TYPES[arg.type]
            )
            for arg in system.arguments
            for target in arg.sets
            if target.split("/")[0] == node.name
        }
        actions.append(
            Node(
                package=node.package,
                executable=node.executable,
                name=node.name,
                parameters=[*(str(configs / f) for f in node.params_files), from_arguments],
                remappings=list(node.remappings),
                output="screen",
            )
        )
    return LaunchDescription(actions)
