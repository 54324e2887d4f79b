"""ROS parameters declared from configuration dataclasses, validated on start and on change."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from voxafford_core.config import check_positive, param
from voxafford_ros.parameters import declare_config, parameter_specs


@dataclass
class Inner:
    voxel_size: float = param(0.005, description="Voxel edge, metres")

    def __post_init__(self) -> None:
        check_positive("Inner", "voxel_size", self.voxel_size)


@dataclass
class Outer:
    topics: tuple[str, ...] = param(("/a", "/b"), description="Input topics")
    ids: tuple[int, ...] = param((), description="Optional ids")
    enabled: bool = param(True, description="Switch")
    count: int = param(3, description="How many")
    inner: Inner = param(factory=Inner, description="Nested")

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"Outer.count must be >= 1, got {self.count}")


def test_specs_carry_types_and_descriptions() -> None:
    specs = {s.name: s for s in parameter_specs(Outer)}
    assert set(specs) == {"topics", "ids", "enabled", "count", "inner.voxel_size"}
    assert specs["inner.voxel_size"].description == "Voxel edge, metres"
    assert specs["topics"].ptype == Parameter.Type.STRING_ARRAY
    assert specs["ids"].ptype == Parameter.Type.INTEGER_ARRAY


def test_declare_validate_and_change(ros_context) -> None:
    import rclpy

    node = rclpy.create_node(
        "params_probe",
        context=ros_context,
        parameter_overrides=[Parameter("count", value=5)],
    )
    seen: list[Outer] = []
    try:
        config = declare_config(node, Outer, on_change=seen.append)
        assert config.count == 5 and config.topics == ("/a", "/b") and config.ids == ()
        assert config.inner.voxel_size == 0.005
        descriptor = node.describe_parameter("inner.voxel_size")
        assert descriptor.description == "Voxel edge, metres"
        assert descriptor.type == ParameterType.PARAMETER_DOUBLE

        bad = node.set_parameters([Parameter("inner.voxel_size", value=-1.0)])[0]
        assert not bad.successful and "voxel_size must be > 0" in bad.reason
        assert node.get_parameter("inner.voxel_size").value == 0.005
        assert seen == []

        good = node.set_parameters([Parameter("inner.voxel_size", value=0.01)])[0]
        assert good.successful
        assert seen[-1].inner.voxel_size == 0.01

        wrong_type = node.set_parameters([Parameter("count", value="three")])[0]
        assert not wrong_type.successful
    finally:
        node.destroy_node()


def test_invalid_start_up_values_fail_loudly(ros_context) -> None:
    import rclpy

    node = rclpy.create_node(
        "params_bad", context=ros_context, parameter_overrides=[Parameter("count", value=0)]
    )
    try:
        with pytest.raises(ValueError, match="count must be >= 1"):
            declare_config(node, Outer)
    finally:
        node.destroy_node()


def test_a_change_the_node_cannot_apply_is_refused_with_its_reason(ros_context) -> None:
    import rclpy

    node = rclpy.create_node("params_refuse", context=ros_context)
    applied: list[Outer] = []

    def apply(config: Outer) -> None:
        if config.count == 13:
            raise FileNotFoundError("no model file for count 13")
        if config.count == 14:
            raise AssertionError  # no message: the reason still names the parameter
        applied.append(config)

    try:
        declare_config(node, Outer, on_change=apply)
        refused = node.set_parameters([Parameter("count", value=13)])[0]
        assert not refused.successful
        assert refused.reason == "count not changed: no model file for count 13"
        assert node.get_parameter("count").value == 3 and applied == []
        silent = node.set_parameters([Parameter("count", value=14)])[0]
        assert not silent.successful and silent.reason == "count not changed"
        assert node.set_parameters([Parameter("count", value=4)])[0].successful
        assert applied[-1].count == 4 and node.get_parameter("count").value == 4
    finally:
        node.destroy_node()


def test_read_only_parameters_are_refused_by_ros(ros_context) -> None:
    import rclpy

    node = rclpy.create_node(
        "params_ro",
        context=ros_context,
        parameter_overrides=[Parameter("topics", value=["/c"])],  # start-up values still apply
    )
    try:
        config = declare_config(node, Outer, read_only=["topics", "inner.voxel_size"])
        assert config.topics == ("/c",)
        assert node.describe_parameter("topics").read_only
        assert node.describe_parameter("inner.voxel_size").read_only
        assert not node.describe_parameter("count").read_only
        result = node.set_parameters([Parameter("topics", value=["/d"])])[0]
        assert not result.successful and "read-only" in result.reason
        assert node.get_parameter("topics").value == ["/c"]
        assert node.set_parameters([Parameter("count", value=7)])[0].successful
        with pytest.raises(ValueError, match=r"read_only names \['nope'\] are not parameters"):
            declare_config(node, Inner, prefix="other.", read_only=["nope"])
    finally:
        node.destroy_node()


def test_read_only_true_covers_every_field(ros_context) -> None:
    import rclpy

    node = rclpy.create_node("params_ro_all", context=ros_context)
    try:
        declare_config(node, Outer, read_only=True)
        names = [s.name for s in parameter_specs(Outer)]
        assert all(node.describe_parameter(n).read_only for n in names)
    finally:
        node.destroy_node()
