"""RGB-D cameras: exact back-projection, the noise models, colour, calibration output."""

from dataclasses import replace

import numpy as np
import pybullet as p
import pytest

from sim.cameras import CameraConfig, CameraRig, optical_frame, write_calibration_yaml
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


def chromaticity(rgb: np.ndarray) -> np.ndarray:
    """``(3,)`` mean of ``rgb (N, 3)`` over its sum: the colour with the shading divided out."""
    mean = rgb.astype(np.float64).mean(axis=0)
    return mean / mean.sum()


def test_colours_are_registered_to_the_depth_pixels(scene):
    frame = scene.cameras.render(0, noise=False)
    cam = scene.cameras.config.camera
    assert frame.colours.shape == (cam.width * cam.height, 3) and frame.colours.dtype == np.uint8
    seg = frame.seg.reshape(-1)
    table = frame.colours[seg == scene.table]
    mug = frame.colours[seg == scene.object.body_id]
    assert len(table) > 10_000 and len(mug) > 300
    # The table is pybullet_data's table.png, mean colour (211, 186, 154); the mug is
    # rgba (0.85, 0.3, 0.2) (sim/objects.py). Shading scales the channels alike.
    texture = np.array([211.0, 186.0, 154.0])
    np.testing.assert_allclose(chromaticity(table), texture / texture.sum(), atol=0.01)
    np.testing.assert_allclose(chromaticity(mug), np.array([0.85, 0.3, 0.2]) / 1.35, atol=0.01)
    assert chromaticity(mug)[0] - chromaticity(table)[0] > 0.2
    # Background pixels (NaN points) keep the renderer's white.
    assert np.all(frame.colours[seg == -1] == 255)
    # Ideal colours are the renderer's, the same every time.
    assert np.array_equal(scene.cameras.render(0, noise=False).colours, frame.colours)


def test_a_pybullet_without_numpy_renders_the_same_frame(scene, monkeypatch):
    ideal = scene.cameras.render(2, noise=False)
    render = p.getCameraImage

    def as_lists(*args, **kwargs):  # what a build without numpy returns: flat lists
        w, h, *images = render(*args, **kwargs)
        return (w, h, *(np.asarray(a).reshape(-1).tolist() for a in images))

    monkeypatch.setattr(p, "getCameraImage", as_lists)
    frame = scene.cameras.render(2, noise=False)
    assert np.array_equal(frame.colours, ideal.colours)
    assert frame.depth.tobytes() == ideal.depth.tobytes()
    assert np.array_equal(frame.seg, ideal.seg)


def test_colour_noise_leaves_the_seeded_depth_as_it_was(scene):
    cfg = scene.cameras.config
    quiet = replace(cfg, camera=replace(cfg.camera, colour_noise=0.0))
    noisy = CameraRig(scene.client, cfg, scene.t_world_base, seed=4)
    plain = CameraRig(scene.client, quiet, scene.t_world_base, seed=4)
    # Later frames too: colour noise does not shift the depth noise of the next render.
    for i in (1, 2, 0):
        a, b = noisy.render(i), plain.render(i)
        assert a.depth.tobytes() == b.depth.tobytes()
        assert a.points_camera.tobytes() == b.points_camera.tobytes()
    ideal = plain.render(0, noise=False).colours.astype(np.int64)
    assert np.array_equal(b.colours, ideal)  # colour_noise 0: the renderer's colours
    diff = a.colours - ideal
    unclipped = np.all((ideal > 10) & (ideal < 245), axis=1)
    assert np.std(diff[unclipped]) == pytest.approx(cfg.camera.colour_noise, rel=0.05)
    assert abs(np.mean(diff[unclipped])) < 0.05
    with pytest.raises(ValueError, match="colour_noise"):
        CameraConfig(colour_noise=65.0)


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
