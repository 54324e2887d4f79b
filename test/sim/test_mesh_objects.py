"""A user's own object: mesh files, their errors, convex decomposition, labels -> ground truth."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
from sim_test_helpers import small_world_config

from sim.mesh_objects import (
    DEFAULT_COLOUR,
    MAX_GRASP_WIDTH,
    MeshObjectError,
    MeshObjectSpec,
    decompose,
    load_mesh_object,
    narrowest_region_width,
    obj_colour,
    read_mesh_file,
)
from sim.world import SimWorld

_BOX_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
        [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
    ]
)  # fmt: skip


def box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-wound box: vertices (8, 3), faces (12, 3)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    v = np.array(
        [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
         [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=float
    )  # fmt: skip
    return v, _BOX_FACES.copy()


def write_obj(path: Path, parts: list[tuple[np.ndarray, np.ndarray]], groups=None) -> Path:
    lines, offset = [], 1
    for k, (v, f) in enumerate(parts):
        if groups:
            lines.append(f"o {groups[k]}")
        lines += [f"v {x} {y} {z}" for x, y, z in v]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in f]
        offset += len(v)
    path.write_text("\n".join(lines) + "\n")
    return path


def mug_like(path: Path) -> Path:
    """A 5 x 5 x 8 cm body (the 'body' group) with a handle block on +y ('handle')."""
    body = box((-0.025, -0.025, 0.0), (0.025, 0.025, 0.08))
    handle = box((-0.006, 0.025, 0.02), (0.006, 0.05, 0.06))
    return write_obj(path, [body, handle], ["body", "handle"])


def u_shape(path: Path, scale: float = 1.0) -> Path:
    """A U (two posts on a base), 6 cm wide: concave, so more than one convex piece."""
    s = scale
    parts = [
        box((-0.03 * s, -0.01 * s, 0.0), (0.03 * s, 0.01 * s, 0.01 * s)),
        # Posts sunk into the base, sharing no vertex with it (which would be non-manifold).
        box((-0.03 * s, -0.009 * s, 0.005 * s), (-0.02 * s, 0.009 * s, 0.05 * s)),
        box((0.02 * s, -0.009 * s, 0.005 * s), (0.03 * s, 0.009 * s, 0.05 * s)),
    ]
    return write_obj(path, parts)


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("VOXAFFORD_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "collision"


def test_missing_and_empty_meshes_are_refused(tmp_path, cache):
    with pytest.raises(MeshObjectError, match="does not exist"):
        load_mesh_object(MeshObjectSpec(str(tmp_path / "nothing.obj")))
    empty = tmp_path / "empty.obj"
    empty.write_text("# no geometry\nv 0 0 0\n")
    with pytest.raises(MeshObjectError, match="empty"):
        load_mesh_object(MeshObjectSpec(str(empty)))
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")  # one zero-area triangle
    with pytest.raises(MeshObjectError, match="zero area"):
        load_mesh_object(MeshObjectSpec(str(flat)))
    with pytest.raises(MeshObjectError, match="unsupported mesh format"):
        (tmp_path / "m.ply").write_text("ply\n")
        load_mesh_object(MeshObjectSpec(str(tmp_path / "m.ply")))
    with pytest.raises(MeshObjectError, match="scale must be positive"):
        MeshObjectSpec(str(empty), scale=0.0)


def test_non_manifold_mesh_is_refused(tmp_path, cache):
    # A fan of four fins around one edge: every fin edge on the z axis is shared by 4 faces.
    v = [[0, 0, 0], [0, 0, 0.05]]
    faces = []
    for k in range(4):
        a = k * np.pi / 2
        v.append([0.03 * np.cos(a), 0.03 * np.sin(a), 0.025])
        faces.append([0, 1, len(v) - 1])
    path = write_obj(tmp_path / "fins.obj", [(np.asarray(v, float), np.asarray(faces))])
    with pytest.raises(MeshObjectError, match=r"non-manifold: 1 of its 9 edges"):
        load_mesh_object(MeshObjectSpec(str(path), decomposition="hull"))


def test_too_large_mesh_names_the_scale_that_fits(tmp_path, cache):
    path = write_obj(tmp_path / "crate.obj", [box((0, 0, 0), (0.2, 0.3, 0.1))])
    with pytest.raises(MeshObjectError, match="too large") as err:
        load_mesh_object(MeshObjectSpec(str(path), decomposition="hull"))
    message = str(err.value)
    assert "200 mm across" in message and "80 mm stroke" in message
    suggested = float(message.split("object_scale:=")[1].rstrip(")"))
    assert 0.3 < suggested < MAX_GRASP_WIDTH / 0.2
    fitted = load_mesh_object(MeshObjectSpec(str(path), scale=suggested, decomposition="hull"))
    assert narrowest_region_width(fitted.surface_points, fitted.surface_region) < MAX_GRASP_WIDTH
    # Millimetre files get a hint about units.
    big = write_obj(tmp_path / "mm.obj", [box((0, 0, 0), (50.0, 60.0, 80.0))])
    with pytest.raises(MeshObjectError, match="millimetres"):
        load_mesh_object(MeshObjectSpec(str(big), decomposition="hull"))


def test_stl_binary_and_ascii_read_like_obj(tmp_path):
    v, f = box((0, 0, 0), (0.02, 0.03, 0.04))
    tri = v[f]
    binary = tmp_path / "box.stl"
    with binary.open("wb") as fh:
        fh.write(b"\0" * 80 + struct.pack("<I", len(tri)))
        for t in tri:
            fh.write(struct.pack("<12fH", 0, 0, 0, *t.reshape(-1), 0))
    ascii_ = tmp_path / "box_ascii.stl"
    body = "".join(
        "facet normal 0 0 0\nouter loop\n"
        + "".join(f"vertex {x} {y} {z}\n" for x, y, z in t)
        + "endloop\nendfacet\n"
        for t in tri
    )
    ascii_.write_text(f"solid box\n{body}endsolid box\n")
    for path in (binary, ascii_):
        vv, ff, _ = read_mesh_file(path)
        np.testing.assert_allclose(vv[ff], tri, atol=1e-7)


def test_urdf_with_one_visual_and_collision_mesh(tmp_path, cache):
    mug_like(tmp_path / "mug.obj")
    urdf = tmp_path / "mug.urdf"
    urdf.write_text(
        """<robot name="m"><link name="base">
        <contact><lateral_friction value="0.8"/></contact>
        <inertial><mass value="0.25"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0"
          iyz="0"/></inertial>
        <visual><geometry><mesh filename="mug.obj" scale="1 1 1"/></geometry></visual>
        <collision><geometry><mesh filename="mug.obj"/></geometry></collision>
        </link></robot>"""
    )
    obj = load_mesh_object(MeshObjectSpec(str(urdf), decomposition="hull"))
    assert obj.mass == pytest.approx(0.25) and obj.lateral_friction == pytest.approx(0.8)
    two = tmp_path / "two.urdf"
    two.write_text(
        """<robot name="m"><link name="base">
        <visual><geometry><mesh filename="mug.obj"/></geometry></visual>
        <visual><geometry><box size="1 1 1"/></geometry></visual>
        <collision><geometry><mesh filename="mug.obj"/></geometry></collision>
        </link></robot>"""
    )
    with pytest.raises(MeshObjectError, match="exactly one visual mesh"):
        load_mesh_object(MeshObjectSpec(str(two)))


def test_vhacd_decomposes_a_concave_mesh_once(tmp_path, cache):
    path = u_shape(tmp_path / "u.obj")
    v, f, _ = read_mesh_file(path)
    pieces, cached = decompose(v, f, "vhacd", cache)
    assert not cached and 2 <= len(pieces) <= 16
    lo, hi = v.min(axis=0), v.max(axis=0)
    for pv, pf in pieces:
        assert len(pv) >= 4 and pf.max() < len(pv)
        assert np.all(pv >= lo - 2e-3) and np.all(pv <= hi + 2e-3)
    # The hulls cover the posts but leave the gap between them open.
    all_v = np.vstack([pv for pv, _ in pieces])
    assert all_v[:, 0].min() < -0.028 and all_v[:, 0].max() > 0.028
    centre_hulls = [pv for pv, _ in pieces if pv[:, 0].min() < -0.005 and pv[:, 0].max() > 0.005]
    assert all(pv[:, 2].max() < 0.02 for pv in centre_hulls)  # only the base spans the gap
    again, cached = decompose(v, f, "vhacd", cache)
    assert cached and len(again) == len(pieces)
    for (a, _), (b, _) in zip(pieces, again):
        np.testing.assert_allclose(a, b, atol=1e-6)
    assert len(list(cache.glob("vhacd_*.obj"))) == 1
    # A scaled object reuses the unscaled decomposition: still one cache entry.
    obj = load_mesh_object(MeshObjectSpec(str(path), scale=0.5))
    assert obj.hulls == len(pieces) and "(cached)" in obj.notes[-1]
    assert len(list(cache.glob("vhacd_*.obj"))) == 1


def test_region_labels_give_the_ground_truth(tmp_path, cache):
    mesh = mug_like(tmp_path / "mug.obj")
    labels = tmp_path / "mug.yaml"
    labels.write_text(
        "category: mug\n"
        "handle_affordances: [grasp]\n"
        "affordances:\n"
        "  grasp:\n"
        "    - part: handle\n"
        "  wrap_grasp:\n"
        "    - part: body\n"
    )
    obj = load_mesh_object(MeshObjectSpec(str(mesh), labels=str(labels), decomposition="hull"))
    assert obj.name == "mug" and obj.pick_affordances == ("grasp",) and obj.handle
    handle = obj.surface_points[obj.surface_region]
    body = obj.surface_points[~obj.surface_region]
    # Rest frame: centred on the footprint, so the body's wall is at y = +12.5 mm and the
    # handle lies beyond it.
    assert handle[:, 1].min() >= 0.0125 - 1e-9 and body[:, 1].max() <= 0.0125 + 1e-9
    assert handle[:, 1].max() == pytest.approx(0.0375, abs=1e-6)
    assert 0.05 < obj.surface_region.mean() < 0.3
    w = SimWorld(small_world_config())
    try:
        w.reset_scene(
            MeshObjectSpec(str(mesh), labels=str(labels), decomposition="hull"),
            pose=(0.5, 0.0, 0.0),
        )
        assert w.object.name == "mug"
        cloud = w.object_cloud(noise=False)
        mask = w.affordance_mask(cloud)
        pose = w.object_pose()
        local = (cloud - pose[:3, 3]) @ pose[:3, :3]
        # The observed handle is what lies beyond the body's wall, and only that.
        beyond = local[:, 1] > 0.0125 + 0.001
        assert mask.any() and (mask == beyond).mean() > 0.97
        mass = p.getDynamicsInfo(w.object.body_id, -1, physicsClientId=w.client)[0]
        assert mass == pytest.approx(0.2)
    finally:
        w.close()


def test_per_vertex_labels_and_unlabelled_meshes(tmp_path, cache):
    mesh = mug_like(tmp_path / "mug.obj")
    labels = tmp_path / "mug.txt"
    labels.write_text("\n".join(["0"] * 8 + ["1"] * 8) + "\n")  # the handle's 8 vertices
    obj = load_mesh_object(MeshObjectSpec(str(mesh), labels=str(labels), decomposition="hull"))
    assert obj.name == "mug"  # the file's stem
    assert obj.surface_points[obj.surface_region][:, 1].min() > 0.0
    wrong = tmp_path / "short.txt"
    wrong.write_text("1\n0\n")
    with pytest.raises(MeshObjectError, match="has 2 values; the mesh has 16 vertices"):
        load_mesh_object(MeshObjectSpec(str(mesh), labels=str(wrong)))
    plain = load_mesh_object(MeshObjectSpec(str(mesh), decomposition="hull"))
    assert plain.surface_region.all() and "whole surface" in plain.notes[0]


def test_the_object_takes_its_colour_from_its_materials(tmp_path, cache):
    from matplotlib import image

    mesh = mug_like(tmp_path / "mug.obj")
    plain = load_mesh_object(MeshObjectSpec(str(mesh), decomposition="hull"))
    assert plain.colour == DEFAULT_COLOUR  # no material library
    # The body red (Kd), the handle a texture whose mean is (0.2, 0.4, 0.6) under a white Kd.
    texture = np.zeros((4, 4, 3))
    texture[:2] = (0.1, 0.3, 0.5)
    texture[2:] = (0.3, 0.5, 0.7)
    image.imsave(tmp_path / "wood.png", texture)
    (tmp_path / "mug.mtl").write_text(
        "newmtl red\nKd 0.9 0.1 0.1\n\nnewmtl textured\nKd 1 1 1\nmap_Kd -s 1 1 1 wood.png\n"
    )
    lines = mesh.read_text().splitlines()
    handle = lines.index("o handle")
    lines = ["mtllib mug.mtl", lines[0], "usemtl red", *lines[1:handle], lines[handle]]
    lines += ["usemtl textured", *mesh.read_text().splitlines()[handle + 1 :]]
    mesh.write_text("\n".join(lines) + "\n")
    assert obj_colour(mesh, groups=["body"]) == pytest.approx((0.9, 0.1, 0.1))
    assert obj_colour(mesh, groups=["handle"]) == pytest.approx((0.2, 0.4, 0.6), abs=0.01)
    both = obj_colour(mesh)  # 12 faces each
    assert both == pytest.approx((0.55, 0.25, 0.35), abs=0.01)
    assert obj_colour(mesh, exclude_groups=["handle"]) == pytest.approx((0.9, 0.1, 0.1))
    coloured = load_mesh_object(MeshObjectSpec(str(mesh), decomposition="hull"))
    assert coloured.colour == pytest.approx(both)
    # A material library that is not there: no colour, and no error.
    mesh.write_text(mesh.read_text().replace("mtllib mug.mtl", "mtllib gone.mtl"))
    assert obj_colour(mesh) is None


def test_pybullet_mug_from_its_region_definition(cache):
    definition = (
        Path(__file__).resolve().parents[2]
        / "voxafford_core/data/heldout/real/regions/mug_pybullet.yaml"
    )
    if not definition.is_file():
        pytest.skip("no region definition of pybullet_data's mug")
    obj = load_mesh_object(MeshObjectSpec(str(definition), decomposition="hull"))
    assert obj.category == "mug" and obj.handle and obj.pick_affordances == ("grasp",)
    assert 0.02 < obj.surface_region.mean() < 0.2
    # The handle is graspable although the mug is wider than the stroke.
    assert narrowest_region_width(obj.surface_points, obj.surface_region) < 0.03


def test_coacd_without_its_package_says_how_to_get_it(tmp_path, cache):
    try:
        import coacd  # noqa: F401
    except ImportError:
        path = u_shape(tmp_path / "u.obj")
        with pytest.raises(MeshObjectError, match="pip install coacd"):
            load_mesh_object(MeshObjectSpec(str(path), decomposition="coacd"))
    else:
        pytest.skip("coacd is installed; the VHACD test covers decomposition")
