"""SimWorld: private DIRECT clients, scenes with the five objects, ground truth."""

import numpy as np
import pybullet as p
import pytest
from sim_test_helpers import small_world_config

from sim.objects import CATEGORIES, MASSES, make_object_mesh
from sim.world import SimWorld, SimWorldConfig


def test_two_worlds_coexist_in_one_process():
    a, b = SimWorld(small_world_config()), SimWorld(small_world_config())
    try:
        assert a.client != b.client
        a.reset_scene("mug", pose=(0.5, 0.0, 0.0), seed=0)
        b.reset_scene("pan", pose=(0.45, 0.1, 3.0), seed=0)
        assert a.object.category == "mug" and b.object.category == "pan"
        assert p.getNumBodies(physicsClientId=a.client) == p.getNumBodies(physicsClientId=b.client)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("category", CATEGORIES)
def test_objects_rest_on_the_table_where_placed(world, category):
    world.reset_scene(category, pose=(0.5, 0.05, 0.7), seed=1)
    pose = world.object_pose()
    np.testing.assert_allclose(pose[:2, 3], [0.5, 0.05], atol=0.01)
    low = (world.object.mesh.vertices @ pose[2, :3] + pose[2, 3]).min()
    assert abs(low) < 0.004  # resting on the table top (z = 0 in the base frame)
    # Upright; a ladle tips onto the end of its long handle, like a real one.
    assert pose[2, 2] > (0.9 if category == "ladle" else 0.98)
    assert not world.object_lifted(0.02) and not world.object_held()
    mass = p.getDynamicsInfo(world.object.body_id, -1, physicsClientId=world.client)[0]
    assert mass == pytest.approx(MASSES[category])
    region = world.affordance_points()
    assert 0 < len(region) <= len(world.object_surface_base()[0])


def test_random_poses_are_seeded_and_in_the_workspace(world):
    poses = []
    for seed in (3, 3, 4):
        world.reset_scene("fruit", seed=seed)
        poses.append(world.object_pose()[:3, 3])
    np.testing.assert_allclose(poses[0], poses[1], atol=1e-6)
    assert np.linalg.norm(poses[0] - poses[2]) > 1e-3
    cfg = world.config
    for pos in poses:
        assert cfg.object_x_range[0] - 0.01 <= pos[0] <= cfg.object_x_range[1] + 0.01
        assert cfg.object_y_range[0] - 0.01 <= pos[1] <= cfg.object_y_range[1] + 0.01


def test_mug_handle_is_the_affordance_region():
    mesh = make_object_mesh("mug", np.random.default_rng(0))
    handle = mesh.affordance_parts()
    assert [mesh.part_names[i] for i in handle] == ["handle"]
    pts, parts = mesh.sample_surface(2000, np.random.default_rng(0))
    on_handle = np.isin(parts, handle)
    # The handle sticks out of the body on +x.
    assert pts[on_handle, 0].min() > pts[~on_handle, 0].max() - 0.02
    assert pts[on_handle, 0].max() > pts[~on_handle, 0].max() + 0.02


def test_invalid_configuration_and_object_names():
    with pytest.raises(ValueError, match="renderer"):
        SimWorldConfig(renderer="gui")
    with pytest.raises(ValueError, match="unknown object"):
        make_object_mesh("teapot", np.random.default_rng(0))


def test_shapes_module_meshes_spawn_with_their_parts():
    shapes = pytest.importorskip("voxafford_core.data.shapes")
    for category in CATEGORIES:
        mesh = make_object_mesh(category, np.random.default_rng(4))
        assert list(mesh.part_names) == list(
            shapes.make_shape(category, np.random.default_rng(4)).part_names
        )
        assert mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
        assert mesh.collision_pieces
    w = SimWorld(small_world_config())
    try:
        w.reset_scene("mug", pose=(0.5, 0.0, 0.0), seed=2)
        names = [w.object.mesh.part_names[i] for i in w.object.mesh.affordance_parts()]
        assert names == ["handle"]
        cloud = w.object_cloud(noise=False)
        mask = w.affordance_mask(cloud)
        assert 0.02 < mask.mean() < 0.4
    finally:
        w.close()


def test_fruit_and_cups_fit_the_gripper_stroke():
    for seed in range(5):
        for category in ("fruit", "cup"):
            mesh = make_object_mesh(category, np.random.default_rng(seed))
            extent = mesh.vertices[:, :2].max(axis=0) - mesh.vertices[:, :2].min(axis=0)
            assert extent.max() <= 0.064 + 1e-9
