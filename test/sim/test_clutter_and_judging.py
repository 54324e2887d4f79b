"""Clutter scenes (the target among others) and the strict verdict on a grasp."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from sim_test_helpers import small_world_config

from sim.world import SimWorld, judge_grasp


def test_clutter_scene_places_every_object_apart(world):
    target = world.reset_scene("mug", seed=3, clutter=("fruit", "cup", "ladle"))
    assert world.object is target and [o.name for o in world.objects] == [
        "mug",
        "fruit",
        "cup",
        "ladle",
    ]
    cfg = world.config
    for i, a in enumerate(world.objects):
        pose = world.object_pose(a)
        assert cfg.clutter_x_range[0] - 0.2 <= pose[0, 3] <= cfg.clutter_x_range[1] + 0.01
        assert abs(world._object_min_z(a)) < 0.006  # resting on the table
        assert not world.object_lifted(0.02, a) and not world.object_held(a)
        for b in world.objects[i + 1 :]:
            assert not p.getClosestPoints(a.body_id, b.body_id, 0.005, physicsClientId=world.client)
    # Each object's ground truth is its own: its cloud, its region.
    clouds = {o.name: world.object_cloud(noise=False, obj=o) for o in world.objects}
    assert all(len(c) > 50 for c in clouds.values())
    fruit = world.objects[1]
    assert world.affordance_mask(clouds["fruit"], obj=fruit).mean() > 0.9  # anywhere on it
    handle = world.affordance_mask(clouds["mug"])
    assert 0.02 < handle.mean() < 0.4
    far = world.affordance_mask(clouds["fruit"])  # the mug's region holds no fruit point
    assert not far.any()


def test_queries_name_the_object(world):
    world.reset_scene("pan", seed=5, clutter=("cup", "fruit"))
    find = world.find_object
    assert find("could you pick up the cup, please?").name == "cup"
    assert find("grab the pan's handle and lift it").name == "pan"
    assert find("I'm hungry, bring me the FRUIT.").name == "fruit"
    assert find("hand me the scissors") is None
    assert find("pick up the cupboard") is None  # whole words only


def test_clutter_is_seeded_and_full_tables_say_so():
    a = SimWorld(small_world_config())
    b = SimWorld(small_world_config(clutter_x_range=(0.5, 0.5), clutter_y_range=(0.0, 0.0)))
    try:
        a.reset_scene("cup", seed=9, clutter=["fruit"])
        first = [a.object_pose(o)[:2, 3] for o in a.objects]
        a.reset_scene("cup", seed=9, clutter=["fruit"])
        for o, xy in zip(a.objects, first):
            np.testing.assert_allclose(a.object_pose(o)[:2, 3], xy, atol=1e-6)
        with pytest.raises(RuntimeError, match="no free place on the table"):
            b.reset_scene("cup", pose=(0.5, 0.0, 0.0), seed=0, clutter=["fruit", "mug", "pan"])
        assert b.objects == [] and b.object is None
        with pytest.raises(ValueError, match="unknown clutter object"):
            b.reset_scene("cup", clutter=["teapot"])
    finally:
        a.close()
        b.close()


# --- strict judging on synthetic contacts ----------------------------------------------------

# A 'mug': the body is the surface samples with y < 0.04, the handle (the region) beyond.
_rng = np.random.default_rng(0)
SURFACE = _rng.uniform([-0.04, -0.04, 0.0], [0.04, 0.07, 0.1], size=(4000, 3))
REGION = SURFACE[:, 1] > 0.04


def on_handle(n: int = 3) -> np.ndarray:
    return np.column_stack([np.full(n, 0.0), np.linspace(0.05, 0.06, n), np.full(n, 0.05)])


def on_body(n: int = 3) -> np.ndarray:
    return np.column_stack([np.full(n, 0.0), np.linspace(-0.03, 0.0, n), np.full(n, 0.05)])


def test_both_fingers_on_the_region_is_strict():
    v = judge_grasp([on_handle(), on_handle()], None, SURFACE, REGION, lifted=True)
    assert v.held and v.on_region and v.strict and v.lenient
    assert v.fractions == (1.0, 1.0)


def test_one_finger_off_the_region_is_only_lenient():
    v = judge_grasp([on_handle(), on_body()], None, SURFACE, REGION, lifted=True)
    assert v.lenient and not v.strict and v.fractions == (1.0, 0.0)
    # Mixed contacts: the force decides, not the number of points.
    mixed = np.vstack([on_handle(2), on_body(2)])
    heavy_body = judge_grasp(
        [on_handle(), mixed], [np.ones(3), np.array([1.0, 1.0, 5.0, 5.0])], SURFACE, REGION,
        lifted=True,
    )  # fmt: skip
    assert heavy_body.fractions[1] == pytest.approx(2 / 12) and not heavy_body.strict
    heavy_handle = judge_grasp(
        [on_handle(), mixed], [np.ones(3), np.array([5.0, 5.0, 1.0, 1.0])], SURFACE, REGION,
        lifted=True,
    )  # fmt: skip
    assert heavy_handle.fractions[1] == pytest.approx(10 / 12) and heavy_handle.strict


def test_not_held_or_not_lifted_is_no_success():
    one_finger = judge_grasp([on_handle(), np.zeros((0, 3))], None, SURFACE, REGION, lifted=True)
    assert not one_finger.held and not one_finger.lenient and not one_finger.strict
    resting = judge_grasp([on_handle(), on_handle()], None, SURFACE, REGION, lifted=False)
    assert resting.on_region and not resting.strict and not resting.lenient
    # A contact far from every surface sample (another body) is not on the region.
    far = on_handle() + np.array([0.0, 0.0, 0.5])
    v = judge_grasp([on_handle(), far], None, SURFACE, REGION, lifted=True)
    assert v.fractions[1] == 0.0 and not v.strict


def test_judging_rejects_malformed_contacts():
    with pytest.raises(ValueError, match="two fingers"):
        judge_grasp([on_handle()], None, SURFACE, REGION, lifted=True)
    with pytest.raises(ValueError, match="3 contact points but 2 forces"):
        judge_grasp([on_handle(), on_handle()], [np.ones(3), np.ones(2)], SURFACE, REGION,
                    lifted=True)  # fmt: skip
    with pytest.raises(ValueError, match="surface_points must be"):
        judge_grasp([on_handle(), on_handle()], None, SURFACE[:10], REGION, lifted=True)


def test_a_seed_draws_the_target_mesh_first(world):
    """A seed's first draws make the target's mesh, then its pose: the order the demo's and the
    benchmarks' seeds were written for, so adding options to a scene does not move them."""
    from sim.objects import make_object_mesh

    world.reset_scene("mug", seed=11)
    expected = make_object_mesh("mug", np.random.default_rng(11))
    np.testing.assert_array_equal(world.object.mesh.vertices, expected.vertices)
    pos, _ = p.getBasePositionAndOrientation(world.object.body_id, physicsClientId=world.client)
    world.reset_scene("mug", seed=11, clutter=["fruit"])
    np.testing.assert_array_equal(world.object.mesh.vertices, expected.vertices)
    again, _ = p.getBasePositionAndOrientation(world.object.body_id, physicsClientId=world.client)
    world.reset_scene("mug", seed=11)
    back, _ = p.getBasePositionAndOrientation(world.object.body_id, physicsClientId=world.client)
    np.testing.assert_allclose(back, pos, atol=1e-6)
    assert not np.allclose(again, pos, atol=1e-6)  # clutter scenes draw from a narrower box
