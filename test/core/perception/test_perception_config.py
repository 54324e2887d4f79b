"""PerceptionConfig: defaults, descriptions, validation that names the field."""

from __future__ import annotations

import dataclasses

import pytest

from voxafford_core.config import from_dict, to_dict
from voxafford_core.perception import PerceptionConfig

ALLOWED_TYPES = {"bool", "int", "float", "str", "tuple[float, float, float]"}


def test_defaults_are_valid_and_documented() -> None:
    cfg = PerceptionConfig()
    assert cfg.base_frame == "panda_link0"
    assert cfg.voxel_size == 0.005
    for f in dataclasses.fields(PerceptionConfig):
        assert f.metadata.get("description"), f"{f.name} has no description"
        assert str(f.type) in ALLOWED_TYPES, f"{f.name}: {f.type} cannot be a ROS parameter"


def test_workspace_centre() -> None:
    cfg = PerceptionConfig(workspace_min=(0.0, -1.0, 0.0), workspace_max=(1.0, 1.0, 0.5))
    assert cfg.workspace_centre == (0.5, 0.0, 0.25)


def test_round_trip_through_dict() -> None:
    cfg = PerceptionConfig(voxel_size=0.004, cluster_eps=0.012, target_selection="largest")
    assert from_dict(PerceptionConfig, to_dict(cfg)) == cfg


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"voxel_size": 0.0}, "voxel_size"),
        ({"voxel_size": 0.5}, "voxel_size"),
        ({"workspace_min": (0.0, 0.0)}, "workspace_min"),
        ({"workspace_max": (1.0, float("nan"), 1.0)}, "workspace_max"),
        ({"workspace_min": (1.0, 0.0, 0.0), "workspace_max": (0.5, 1.0, 1.0)}, "workspace_min"),
        ({"outlier_min_neighbors": 27}, "outlier_min_neighbors"),
        ({"outlier_min_neighbors": 2.5}, "outlier_min_neighbors"),
        ({"plane_distance_threshold": -0.01}, "plane_distance_threshold"),
        ({"plane_iterations": 0}, "plane_iterations"),
        ({"plane_max_tilt_deg": 91.0}, "plane_max_tilt_deg"),
        ({"cluster_eps": 0.001}, "cluster_eps"),
        ({"cluster_eps": 0.05}, "cluster_eps"),
        ({"cluster_min_points": 0}, "cluster_min_points"),
        ({"cluster_min_points": 50, "cluster_max_points": 10}, "cluster_max_points"),
        ({"target_selection": "random"}, "target_selection"),
        ({"sync_slop_s": 0.0}, "sync_slop_s"),
        ({"sync_queue_size": 0}, "sync_queue_size"),
        ({"max_cloud_age_s": -1.0}, "max_cloud_age_s"),
        ({"default_threshold": 0.0}, "default_threshold"),
        ({"default_threshold": 1.5}, "default_threshold"),
        ({"base_frame": ""}, "base_frame"),
        ({"random_seed": -1}, "random_seed"),
    ],
)
def test_invalid_values_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"PerceptionConfig.{field}"):
        PerceptionConfig(**kwargs)


def test_lists_become_tuples() -> None:
    # ROS gives double arrays as lists.
    cfg = PerceptionConfig(workspace_min=[0.1, -0.2, -0.05])  # type: ignore[arg-type]
    assert cfg.workspace_min == (0.1, -0.2, -0.05)
