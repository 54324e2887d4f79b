"""Depth cameras: exact back-projection, the noise model, calibration output."""

import numpy as np
import pybullet as p
import pytest

from sim.cameras import CameraConfig, optical_frame, write_calibration_yaml
from sim.world import SimWorldConfig
from voxafford_core.perception.calibration import load_calibration


@pytest.fixture(scope="module")
def scene(world):
    world.reset_scene("mug", pose=(0.52, 0.0, 0.4), seed=0)
    return world


def test_default_camera_is_femto_bolt_like():
    cam = CameraConfig()
    assert (cam.width, cam.height) == (640, 576)
    # Measured NFOV-unbinned calibrations give fx = fy = 504 (a 65 x 60 deg pinhole
    # rectangle; the datasheet's 75 x 65 deg is the hexagonal sensing area's extent).
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (504.0, 504.0, 320.0, 288.0)
    hfov = 2 * np.degrees(np.arctan(cam.width / 2 / cam.fx))
    vfov = 2 * np.degrees(np.arctan(cam.height / 2 / cam.fy))
    assert 60 < hfov < 70 and 55 < vfov < 65


def test_world_config_scales_every_camera():
    cfg = SimWorldConfig()
    half = cfg.with_camera_scale(0.5).cameras.camera
    assert (half.width, half.height) == (320, 288)
    assert (half.fx, half.cx, half.cy) == (252.0, 160.0, 144.0)
    assert cfg.with_camera_scale(1.0) is cfg and cfg.cameras.camera.width == 640


def test_rig_has_three_cameras_around_the_object(scene):
    rig = scene.cameras
    assert rig.names == ["camera_0", "camera_1", "camera_2"]
    target = np.asarray(rig.config.look_at)
    for t in rig.poses:
        d = np.linalg.norm(t[:3, 3] - target)
        assert 0.6 <= d <= 0.9
        forward = t[:3, 2]
        np.testing.assert_allclose(forward, (target - t[:3, 3]) / d, atol=1e-9)
        assert -np.degrees(np.arcsin(forward[2])) == pytest.approx(41.0, abs=1.5)


def test_depth_equals_ray_cast_distance_exactly(scene):
    frame = scene.cameras.render(1, noise=False)
    cam = scene.cameras.config.camera
    t_world = scene.t_world_base @ frame.T_base_camera
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(150):
        r, c = int(rng.integers(cam.height)), int(rng.integers(cam.width))
        if not np.isfinite(frame.depth[r, c]):
            continue
        ray = np.array([(c - cam.cx) / cam.fx, (r - cam.cy) / cam.fy, 1.0])
        a = t_world[:3, 3]
        hit = p.rayTest(
            a.tolist(), (a + t_world[:3, :3] @ ray * 3.0).tolist(), physicsClientId=scene.client
        )[0]
        if hit[0] >= 0:
            errors.append(abs(frame.depth[r, c] - hit[2] * 3.0))
    assert len(errors) > 100
    assert np.median(errors) < 1e-4 and np.percentile(errors, 95) < 1e-3


def test_object_points_back_project_onto_the_mesh(scene):
    surf, _ = scene.object_surface_base()
    for frame in scene.cameras.render_all(noise=False):
        sel = (frame.seg.reshape(-1) == scene.object.body_id) & np.all(
            np.isfinite(frame.points_camera), axis=1
        )
        pts = (
            frame.points_camera[sel].astype(float) @ frame.T_base_camera[:3, :3].T
            + frame.T_base_camera[:3, 3]
        )
        assert len(pts) > 300
        d = np.sqrt(((pts[::3, None, :] - surf[None]) ** 2).sum(-1).min(axis=1))
        assert np.median(d) < 0.0015 and np.percentile(d, 99) < 0.004


def test_noise_model_and_invalid_pixels(scene):
    ideal = scene.cameras.render(0, noise=False)
    noisy = scene.cameras.render(0, noise=True)
    both = np.isfinite(ideal.depth) & np.isfinite(noisy.depth)
    diff = (noisy.depth - ideal.depth)[both]
    cam = scene.cameras.config.camera
    z = ideal.depth[both]
    sigma = cam.noise_sigma0 + cam.noise_sigma_z2 * z**2
    assert np.std(diff / sigma) == pytest.approx(1.0, abs=0.05)
    assert abs(np.mean(diff)) < 2e-4
    on_object = sigma[(ideal.seg == scene.object.body_id)[both]]
    assert 0.0012 < on_object.min() and on_object.max() < 0.0025  # 1-2.5 mm at the object
    # Background, grazing and dropped pixels are NaN in both depth and points.
    invalid = ~np.isfinite(noisy.depth)
    assert invalid.sum() > np.sum(~np.isfinite(ideal.depth))
    assert np.all(np.isnan(noisy.points_camera[invalid.reshape(-1)]))
    assert noisy.points_camera.shape == (cam.width * cam.height, 3)
    assert noisy.seg.shape == (cam.height, cam.width)


def test_calibration_yaml_round_trip(scene, tmp_path):
    path = tmp_path / "calibration.yaml"
    write_calibration_yaml(str(path), scene.cameras)
    calibration = load_calibration(path)
    assert calibration.base_frame == "panda_link0"
    assert sorted(c.name for c in calibration.cameras) == ["camera_0", "camera_1", "camera_2"]
    for name, t in zip(scene.cameras.names, scene.cameras.poses):
        np.testing.assert_allclose(calibration.transform(optical_frame(name)), t, atol=1e-9)


def test_egl_renderer_back_projects_exactly_where_it_loads():
    from sim_test_helpers import small_world_config

    from sim.world import SimWorld

    try:
        w = SimWorld(small_world_config(renderer="egl"))
    except RuntimeError:
        pytest.skip("the EGL renderer plugin does not load here")
    try:
        assert w.renderer == "egl"
        w.reset_scene("fruit", pose=(0.52, 0.0, 0.0), seed=0)
        frame = w.cameras.render(0, noise=False)
        cam = w.cameras.config.camera
        t_world = w.t_world_base @ frame.T_base_camera
        errors = []
        for r in range(5, cam.height, 23):
            for c in range(5, cam.width, 29):
                if not np.isfinite(frame.depth[r, c]):
                    continue
                ray = np.array([(c - cam.cx) / cam.fx, (r - cam.cy) / cam.fy, 1.0])
                a = t_world[:3, 3]
                end = (a + t_world[:3, :3] @ ray * 3.0).tolist()
                hit = p.rayTest(a.tolist(), end, physicsClientId=w.client)[0]
                if hit[0] >= 0:
                    errors.append(abs(frame.depth[r, c] - hit[2] * 3.0))
        assert len(errors) > 50
        assert np.median(errors) < 5e-4
    finally:
        w.close()
