"""Parametric, part-labelled meshes of everyday objects at real-world sizes.

One maker per category draws the shape's dimensions from a random generator and assembles it
from the closed primitives of :mod:`voxafford_core.data.mesh_toolkit` (lathe profiles, swept
tubes, lofted sections, cuboids, open thin-walled vessels); :func:`make_shape` picks the maker
by category name. Each category has a fixed tuple of part names (:data:`PART_NAMES`) that
labels its faces. The mesh conventions (metres, z up, resting on z = 0, x/y centred) and the
collision pieces are those of :class:`~voxafford_core.data.mesh_toolkit.PartMesh`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np

from voxafford_core.data.mesh_toolkit import (
    MeshBuilder,
    PartMesh,
    axis_rotation,
    fillet_arc,
    lathe_points,
    ring_points,
    smooth_interp,
    uniform,
    vessel_outer,
    wedge_sections,
)

__all__ = ["CATEGORIES", "PART_NAMES", "PartMesh", "make_shape"]


def _builder(category: str) -> MeshBuilder:
    """A builder for one shape of ``category``, labelled with the category's part names."""
    return MeshBuilder(category, PART_NAMES[category])


# --------------------------------------------------------------------------------------------
# Categories
# --------------------------------------------------------------------------------------------


def _mug(rng: np.random.Generator, with_handle: bool = True) -> PartMesh:
    b = _builder("mug" if with_handle else "cup")
    if with_handle:
        height, r_top = uniform(rng, 0.08, 0.11), uniform(rng, 0.035, 0.045)
        r_bot = r_top * uniform(rng, 0.85, 1.0)
        thick = uniform(rng, 0.003, 0.005)
    else:
        height, r_top = uniform(rng, 0.08, 0.12), uniform(rng, 0.033, 0.045)
        r_bot = r_top * uniform(rng, 0.65, 0.85)
        thick = uniform(rng, 0.002, 0.004)
    bulge = uniform(rng, -0.04, 0.06) * r_top
    fillet = uniform(rng, 0.003, 0.006)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_bot + (r_top - r_bot) * s + bulge * np.sin(np.pi * s)

    outer, n_bottom = vessel_outer(r_bot, r_top, height, fillet, wall)
    b.add_vessel(outer, thick, n_bottom=n_bottom, rim_band=0.1 * height)
    if with_handle:
        z_top = height - uniform(rng, 0.012, 0.022)
        z_bot = uniform(rng, 0.012, 0.028)
        reach = uniform(rng, 0.028, 0.04)
        width, bar = uniform(rng, 0.015, 0.025), uniform(rng, 0.008, 0.013)
        psi = np.linspace(np.pi / 2, -np.pi / 2, 21)
        zc, half = (z_top + z_bot) / 2, (z_top - z_bot) / 2
        z = zc + half * np.sin(psi)
        s = (z - fillet) / (height - fillet)
        x = wall(s) - thick / 2 + reach * np.abs(np.cos(psi)) ** 0.7
        path = np.stack([x, np.zeros_like(x), z], axis=1)
        b.add_tube(path, (width / 2, bar / 2), "handle", hint=(0.0, 1.0, 0.0))
    return b.build()


def _bowl(rng: np.random.Generator) -> PartMesh:
    b = _builder("bowl")
    r_top, height = uniform(rng, 0.065, 0.09), uniform(rng, 0.05, 0.08)
    r_foot = r_top * uniform(rng, 0.35, 0.5)
    power = uniform(rng, 1.6, 2.4)
    fillet = uniform(rng, 0.003, 0.006)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_foot + (r_top - r_foot) * (1.0 - (1.0 - s) ** power)

    outer, n_bottom = vessel_outer(r_foot, r_top, height, fillet, wall, n_wall=14)
    b.add_vessel(outer, uniform(rng, 0.003, 0.005), n_bottom=n_bottom, rim_band=0.1 * height)
    return b.build()


def _trashcan(rng: np.random.Generator) -> PartMesh:
    b = _builder("trashcan")
    r_top, height = uniform(rng, 0.1, 0.15), uniform(rng, 0.25, 0.4)
    r_bot = r_top * uniform(rng, 0.75, 0.95)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_bot + (r_top - r_bot) * s

    outer, n_bottom = vessel_outer(r_bot, r_top, height, 0.01, wall)
    b.add_vessel(outer, uniform(rng, 0.002, 0.004), n_bottom=n_bottom, rim_band=0.06 * height)
    return b.build()


def _pan(rng: np.random.Generator) -> PartMesh:
    b = _builder("pan")
    r_top, height = uniform(rng, 0.09, 0.14), uniform(rng, 0.035, 0.06)
    r_bot = r_top - uniform(rng, 0.01, 0.025)
    fillet = uniform(rng, 0.008, 0.015)
    thick = uniform(rng, 0.0025, 0.004)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_bot + (r_top - r_bot) * s

    outer, n_bottom = vessel_outer(r_bot, r_top, height, fillet, wall, n_wall=8)
    b.add_vessel(outer, thick, n_bottom=n_bottom, rim_band=0.15 * height, n_bands=3)
    z0 = height * uniform(rng, 0.6, 0.8)
    x0 = float(wall(np.array([(z0 - fillet) / (height - fillet)]))[0]) - thick / 2
    rise, length = math.radians(uniform(rng, 5.0, 15.0)), uniform(rng, 0.15, 0.22)
    s = np.linspace(0.0, length, 12)
    path = np.stack([x0 + s * math.cos(rise), np.zeros_like(s), z0 + s * math.sin(rise)], 1)
    width, bar = uniform(rng, 0.02, 0.03), uniform(rng, 0.008, 0.014)
    taper = np.linspace(0.8, 1.15, len(s))[:, None]  # handles widen towards the hand
    b.add_tube(
        path, taper * np.array([[width / 2, bar / 2]]), "handle", hint=(0.0, 1.0, 0.0), piece_step=3
    )
    return b.build()


def _ladle(rng: np.random.Generator) -> PartMesh:
    b = _builder("ladle")
    radius = uniform(rng, 0.035, 0.05)
    depth = radius * uniform(rng, 0.7, 0.95)
    thick = uniform(rng, 0.0015, 0.0025)
    phi = np.linspace(0.0, np.pi / 2, 12)
    outer = np.stack([radius * np.sin(phi), depth * (1.0 - np.cos(phi))], 1)
    b.add_vessel(
        outer,
        thick,
        n_bottom=0,
        rim_band=0.12 * depth,
        parts={"bottom": "body"},
        n_theta=40,
        n_bands=3,
    )
    # The handle leaves the rim rising, then bends down at its end so the ladle rests on the
    # bowl and the handle tip.
    rise = math.radians(uniform(rng, 30.0, 45.0))
    length = uniform(rng, 0.2, 0.3)
    s = np.linspace(0.0, 1.0, 18)
    bend = np.clip((s - 0.75) / 0.25, 0.0, 1.0) ** 2 * math.radians(40.0)
    heading = rise - bend
    step = length / (len(s) - 1)
    dx = np.concatenate([[0.0], np.cumsum(np.cos(heading[1:]) * step)])
    dz = np.concatenate([[0.0], np.cumsum(np.sin(heading[1:]) * step)])
    start = np.array([radius - thick / 2, 0.0, depth - 0.004])
    path = start + np.stack([dx, np.zeros_like(dx), dz], 1)
    r_round = uniform(rng, 0.004, 0.006)
    paddle = uniform(rng, 0.015, 0.022) / 2
    widen = np.clip((s - 0.55) / 0.3, 0.0, 1.0)
    radii = np.stack(
        [r_round + (paddle - r_round) * widen, r_round + (0.0025 - r_round) * widen], 1
    )
    n_bowl = b.vertex_count
    b.add_tube(path, radii, "handle", hint=(0.0, 1.0, 0.0), piece_step=3)
    # Tilt about y until the bowl and the handle tip both touch the table.
    verts = b.vertices()
    bowl, handle = verts[:n_bowl], verts[n_bowl:]

    def gap(angle: float) -> float:
        rot = axis_rotation("y", angle)
        return float((handle @ rot.T)[:, 2].min() - (bowl @ rot.T)[:, 2].min())

    lo, hi = 0.0, np.pi / 2
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if gap(mid) > 0 else (lo, mid)
    rot = axis_rotation("y", hi)
    b.rotate(rot)
    return b.build()


def _vase(rng: np.random.Generator) -> PartMesh:
    b = _builder("vase")
    height = uniform(rng, 0.2, 0.35)
    r_base = uniform(rng, 0.04, 0.065)
    r_belly = r_base * uniform(rng, 1.1, 1.5)
    r_neck = uniform(rng, 0.025, 0.04)
    r_lip = r_neck * uniform(rng, 1.1, 1.5)
    z_belly, z_neck = height * uniform(rng, 0.3, 0.5), height * uniform(rng, 0.72, 0.85)
    fillet = 0.006

    def wall(s: np.ndarray) -> np.ndarray:
        z = fillet + (height - fillet) * s
        return smooth_interp(z, [0.0, z_belly, z_neck, height], [r_base, r_belly, r_neck, r_lip])

    outer, n_bottom = vessel_outer(
        r_base, r_top=r_lip, height=height, fillet=fillet, wall=wall, n_wall=20
    )
    b.add_vessel(
        outer, uniform(rng, 0.004, 0.006), n_bottom=n_bottom, rim_band=0.05 * height, n_bands=6
    )
    # Relabel the outer wall near and above the waist as neck.
    verts, faces, ids = b.last_component()
    centroid_z = verts[faces][:, :, 2].mean(axis=1)
    b.relabel_last((ids == b.pid("body")) & (centroid_z > (z_belly + z_neck) / 2), "neck")
    return b.build()


def _bottle(rng: np.random.Generator) -> PartMesh:
    b = _builder("bottle")
    radius, body_h = uniform(rng, 0.03, 0.045), uniform(rng, 0.12, 0.2)
    shoulder_h, neck_h = uniform(rng, 0.03, 0.05), uniform(rng, 0.02, 0.04)
    r_neck, cap_h = uniform(rng, 0.011, 0.016), uniform(rng, 0.012, 0.022)
    fillet = uniform(rng, 0.004, 0.008)
    fil = fillet_arc(radius, 0.0, fillet, 4)
    body = np.stack([np.full(6, radius), np.linspace(fillet, body_h, 6)], 1)[1:]
    t = np.linspace(0.0, 1.0, 8)[1:]
    shoulder = np.stack(
        [radius + (r_neck - radius) * (3 * t**2 - 2 * t**3), body_h + shoulder_h * t], 1
    )
    top = body_h + shoulder_h + neck_h
    neck = np.array([[r_neck, top]])
    profile = np.concatenate([[[0.0, 0.0]], fil, body, shoulder, neck, [[0.0, top]]])
    parts = (
        ["bottom"] * len(fil)
        + ["body"] * len(body)
        + ["shoulder"] * len(shoulder)
        + ["neck", "neck"]
    )
    b.add_solid_lathe(
        profile,
        parts,
        piece_rows=[1, 4, 4 + len(body), 4 + len(body) + 3, len(profile) - 3, len(profile) - 2],
    )
    r_cap = r_neck + uniform(rng, 0.0012, 0.002)
    z0, z1 = top - cap_h, top + 0.002
    cap = np.array([[0, z0], [r_cap, z0], [r_cap, z1 - 0.001], [r_cap - 0.001, z1], [0, z1]])
    b.add_solid_lathe(cap, "cap", n_theta=24, piece_rows=[1, 2, 3])
    return b.build()


def _fruit(rng: np.random.Generator) -> PartMesh:
    b = _builder("fruit")
    a = uniform(rng, 0.03, 0.045)
    radii = np.array([a, a * uniform(rng, 0.9, 1.1), a * uniform(rng, 0.8, 1.15)])
    lat = np.linspace(-np.pi / 2, np.pi / 2, 25)
    lon = np.linspace(0.0, 2 * np.pi, 36, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    deform = np.ones_like(la)
    for m in (2, 3):
        deform += (
            uniform(rng, -0.05, 0.05)
            * np.cos(m * lo + uniform(rng, 0, 2 * np.pi))
            * np.cos(la) ** m
        )
    deform += uniform(rng, -0.06, 0.06) * np.sin(la)  # pear-like when positive, squat when negative
    unit = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
    pts = unit * deform[..., None] * radii
    pts[0], pts[-1] = pts[0].mean(0), pts[-1].mean(0)  # exact poles
    floor = pts[..., 2].min() + uniform(rng, 0.06, 0.16) * radii[2]  # a flattened resting patch
    pts[..., 2] = np.maximum(pts[..., 2], floor)
    pts[0] = pts[0].mean(0)
    rows = [*list(range(0, 25, 3)), 24]
    pieces = [np.concatenate([pts[i], pts[j]]) for i, j in itertools.pairwise(rows)]
    b.add_grid(pts, "body", pieces=pieces)
    top = pts[-1, 0]
    stem_len = uniform(rng, 0.008, 0.02)
    s = np.linspace(-0.004, stem_len, 6)
    lean = uniform(rng, -0.3, 0.3)
    path = top + np.stack([s * lean, np.zeros_like(s), s], 1)
    b.add_tube(path, (uniform(rng, 0.0015, 0.0025),) * 2, "stem", n_phi=8, piece_step=5)
    return b.build()


def _knife(rng: np.random.Generator) -> PartMesh:
    b = _builder("knife")
    handle_len = uniform(rng, 0.09, 0.13)
    hw, ht = uniform(rng, 0.018, 0.024), uniform(rng, 0.012, 0.018)
    x = np.linspace(-handle_len, 0.006, 8)
    path = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    swell = (1.0 + 0.08 * np.sin(np.pi * (x - x[0]) / (x[-1] - x[0])))[:, None]
    b.add_tube(
        path, swell * np.array([[hw / 2, ht / 2]]), "handle", hint=(0.0, 1.0, 0.0), piece_step=7
    )
    length, blade_h = uniform(rng, 0.1, 0.2), uniform(rng, 0.02, 0.045)
    thick, power = uniform(rng, 0.0015, 0.0025), uniform(rng, 2.0, 3.0)
    v_spine = hw * 0.35
    u = np.linspace(0.0, 0.97, 20) * length
    v_edge = v_spine - blade_h + blade_h * (u / length) ** power
    n_side = 6
    sections = wedge_sections(u, v_edge, np.full_like(u, v_spine), thick, n_side)
    tip = np.array([length, v_spine, 0.0])
    start = sections[0].mean(0)
    grid = np.concatenate(
        [start[None, None].repeat(2 * n_side, 1), sections, tip[None, None].repeat(2 * n_side, 1)]
    )
    pieces = [np.concatenate([sections[i], sections[j]]) for i, j in ((0, 7), (7, 14), (14, 19))]
    pieces.append(np.concatenate([sections[19], tip[None]]))
    edge_cols = {0, 2 * n_side - 2, 2 * n_side - 1}  # the quads touching the edge line
    ids = {n: b.pid(n) for n in ("blade", "edge", "tip")}
    tip_row = 1 + int(np.searchsorted(u, 0.82 * length))

    def part_of(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        out = np.full(len(rows), ids["blade"], dtype=np.int64)
        out[np.isin(cols, list(edge_cols))] = ids["edge"]
        out[rows >= tip_row] = ids["tip"]
        return out

    b.add_grid(grid, part_of, pieces=pieces)
    return b.build()


def _scissors(rng: np.random.Generator) -> PartMesh:
    b = _builder("scissors")
    opening = math.radians(uniform(rng, 5.0, 30.0))
    length, base_w = uniform(rng, 0.06, 0.1), uniform(rng, 0.012, 0.018)
    thick = uniform(rng, 0.0015, 0.0025)
    ring_tube = uniform(rng, 0.003, 0.0045)
    shank_len = uniform(rng, 0.035, 0.05)
    ring_a, ring_b = uniform(rng, 0.014, 0.02), uniform(rng, 0.009, 0.013)
    n_side = 4
    for sign in (1.0, -1.0):
        u = np.linspace(-0.008, 0.96 * length, 12)
        half = base_w / 2 * np.clip(1.0 - u / length, 0.0, 1.0) ** 0.7
        edge, spine = (-half, half) if sign > 0 else (half, -half)
        sections = wedge_sections(u, edge, spine, thick, n_side)
        tip = np.array([length, 0.0, 0.0])
        grid = np.concatenate(
            [
                sections[0].mean(0)[None, None].repeat(2 * n_side, 1),
                sections,
                tip[None, None].repeat(2 * n_side, 1),
            ]
        )
        rot = axis_rotation("z", sign * opening / 2)
        shift = np.array([0.0, 0.0, sign * thick / 2])
        grid = grid @ rot.T + shift
        pieces = [
            np.concatenate([sections[i], sections[j]]) @ rot.T + shift for i, j in ((0, 6), (6, 11))
        ]
        pieces.append(np.concatenate([sections[11], tip[None]]) @ rot.T + shift)
        tip_row = 1 + int(np.searchsorted(u, 0.75 * length))
        ids = (b.pid("blade"), b.pid("tip"))
        b.add_grid(
            grid,
            lambda rows, cols, t=tip_row, i=ids: np.where(rows >= t, i[1], i[0]),
            pieces=pieces,
        )
        # Finger ring and shank behind the pivot, on this blade's level.
        side = sign * (ring_b + ring_tube + 0.002)
        centre = np.array([-shank_len - ring_a, side, sign * thick / 2])
        t = np.linspace(0.0, 2 * np.pi, 28, endpoint=False)
        ring = centre + np.stack([ring_a * np.cos(t), ring_b * np.sin(t), np.zeros_like(t)], 1)
        b.add_tube(ring, (ring_tube, ring_tube), "handle", closed=True, n_phi=10, piece_step=4)
        join = centre + np.array([ring_a * 0.9, -sign * ring_b * 0.3, 0.0])
        s = np.linspace(0.0, 1.0, 5)[:, None]
        path = join * (1 - s) + np.array([0.004, 0.0, sign * thick / 2]) * s
        b.add_tube(path, (0.0035, max(thick, 0.002)), "handle", n_phi=10, piece_step=4)
    pivot = np.array(
        [[0, -thick - 0.001], [0.003, -thick - 0.001], [0.003, thick + 0.001], [0, thick + 0.001]]
    )
    b.add_solid_lathe(pivot, "pivot", n_theta=12, piece_rows=[1, 2])
    return b.build()


def _bag(rng: np.random.Generator) -> PartMesh:
    b = _builder("bag")
    width, depth, height = (
        uniform(rng, 0.25, 0.4),
        uniform(rng, 0.08, 0.15),
        uniform(rng, 0.25, 0.38),
    )
    t = 0.003
    b.add_box((0, 0, t / 2), (width, depth, t), ["bottom"] * 4 + ["bottom", "inner"])
    z_mid, h_wall = t + (height - t) / 2, height - t
    for sy in (-1.0, 1.0):  # long walls at +-y
        faces = ["body"] * 4 + ["body", "opening"]
        faces[2 if sy > 0 else 3] = "inner"
        b.add_box((0, sy * (depth - t) / 2, z_mid), (width, t, h_wall), faces)
    for sx in (-1.0, 1.0):
        faces = ["body"] * 4 + ["body", "opening"]
        faces[0 if sx > 0 else 1] = "inner"
        b.add_box((sx * (width - t) / 2, 0, z_mid), (t, depth - 2 * t, h_wall), faces)
    span, rise = width * uniform(rng, 0.18, 0.3), uniform(rng, 0.08, 0.14)
    strap_w, strap_t = uniform(rng, 0.016, 0.025), uniform(rng, 0.002, 0.003)
    a = np.linspace(np.pi, 0.0, 17)
    for sy in (-1.0, 1.0):
        path = np.stack(
            [
                span * np.cos(a),
                np.full_like(a, sy * (depth - t) / 2),
                height - 0.012 + (rise + 0.012) * np.sin(a),
            ],
            1,
        )
        b.add_tube(
            path, (strap_t / 2, strap_w / 2), "handle", hint=(0.0, 1.0, 0.0), n_phi=10, piece_step=4
        )
    return b.build()


def _laptop(rng: np.random.Generator) -> PartMesh:
    b = _builder("laptop")
    width, depth, base_t = (
        uniform(rng, 0.3, 0.38),
        uniform(rng, 0.21, 0.26),
        uniform(rng, 0.015, 0.022),
    )
    b.add_box((0, 0, base_t / 2), (width, depth, base_t), "base")
    key_d = depth * uniform(rng, 0.4, 0.5)
    key_w = width * uniform(rng, 0.82, 0.9)
    b.add_box(
        (0, depth / 2 - 0.02 - key_d / 2, base_t + 0.0006), (key_w, key_d, 0.0012), "keyboard"
    )
    angle = math.radians(uniform(rng, 95.0, 125.0))
    screen_h, screen_t = depth * uniform(rng, 0.9, 1.0), uniform(rng, 0.005, 0.008)
    axes = np.column_stack(
        [[1.0, 0, 0], [0, -math.cos(angle), math.sin(angle)], [0, math.sin(angle), math.cos(angle)]]
    )
    b.add_cuboid(
        (-width / 2, depth / 2, base_t),
        axes,
        (width, screen_h, screen_t),
        ["lid"] * 4 + ["screen", "lid"],
    )
    return b.build()


def _door(rng: np.random.Generator) -> PartMesh:
    b = _builder("door")
    width, height, thick = (
        uniform(rng, 0.75, 0.92),
        uniform(rng, 1.95, 2.1),
        uniform(rng, 0.035, 0.045),
    )
    jamb, frame_d = uniform(rng, 0.05, 0.08), uniform(rng, 0.09, 0.12)
    gap = 0.004
    b.add_box((0, 0, gap + height / 2), (width, thick, height), "panel")
    for sx in (-1.0, 1.0):
        b.add_box(
            (sx * (width / 2 + gap + jamb / 2), 0, (height + gap + jamb) / 2),
            (jamb, frame_d, height + gap + jamb),
            "frame",
        )
    b.add_box(
        (0, 0, height + gap + jamb / 2 + gap / 2), (width + 2 * gap, frame_d, jamb - gap), "frame"
    )
    hx, hz = width / 2 - uniform(rng, 0.055, 0.075), uniform(rng, 0.95, 1.05)
    rose_r, lever_len, lever_r = (
        uniform(rng, 0.025, 0.03),
        uniform(rng, 0.1, 0.14),
        uniform(rng, 0.009, 0.011),
    )
    for sy in (-1.0, 1.0):
        rose = np.array(
            [[0, -0.002], [rose_r, -0.002], [rose_r, 0.006], [rose_r - 0.004, 0.01], [0, 0.01]]
        )
        rot = axis_rotation("x", -sy * np.pi / 2)  # the rose's axis (z) along +-y
        b.add_solid_lathe(
            rose,
            "handle",
            n_theta=20,
            piece_rows=[1, 2, 3],
            transform=(rot, np.array([hx, sy * thick / 2, hz])),
        )
        s = np.linspace(0.0, 1.0, 10)
        out = sy * (thick / 2 + 0.01 + 0.05 * np.sin(np.clip(s / 0.35, 0, 1) * np.pi / 2))
        x = hx - lever_len * np.clip((s - 0.3) / 0.7, 0.0, 1.0)
        path = np.stack([x, out, np.full_like(s, hz)], 1)
        path[0, 1] = sy * thick / 2
        b.add_tube(path, (lever_r, lever_r), "handle", hint=(0.0, 0.0, 1.0), n_phi=12, piece_step=2)
    return b.build()


def _faucet(rng: np.random.Generator) -> PartMesh:
    b = _builder("faucet")
    r_base, base_h = uniform(rng, 0.025, 0.035), uniform(rng, 0.01, 0.015)
    r_col, col_h = uniform(rng, 0.012, 0.018), uniform(rng, 0.12, 0.2)
    base = np.array(
        [[0, 0], [r_base, 0], [r_base, base_h * 0.7], [r_base * 0.8, base_h], [0, base_h]]
    )
    b.add_solid_lathe(base, "base", n_theta=32, piece_rows=[1, 2, 3])
    col = np.array([[0, base_h - 0.002], [r_col, base_h - 0.002], [r_col, col_h], [0, col_h]])
    b.add_solid_lathe(col, "column", n_theta=24, piece_rows=[1, 2])
    arc_r = uniform(rng, 0.05, 0.09)
    a = np.linspace(np.pi, uniform(rng, -0.5, -0.2), 24)
    path = np.stack(
        [arc_r + arc_r * np.cos(a), np.zeros_like(a), col_h - 0.015 + arc_r * np.sin(a)], 1
    )
    path[0, 2] = col_h - 0.02
    r_spout = uniform(rng, 0.008, 0.012)
    b.add_tube(path, (r_spout, r_spout), "spout", hint=(0.0, 1.0, 0.0), n_phi=14, piece_step=3)
    z_h = col_h * uniform(rng, 0.55, 0.75)
    lever, r_lever = uniform(rng, 0.05, 0.08), uniform(rng, 0.005, 0.007)
    s = np.linspace(0.0, 1.0, 8)
    path = np.stack([-lever * 0.5 * s**1.5, r_col * 0.5 + (lever * 0.8) * s, z_h + 0.015 * s], 1)
    b.add_tube(
        path, (r_lever, r_lever * 1.4), "handle", hint=(0.0, 0.0, 1.0), n_phi=12, piece_step=3
    )
    knob = np.array([[0, 0], [r_lever * 2.2, 0], [r_lever * 2.2, 0.016], [0, 0.016]])
    b.add_solid_lathe(
        knob,
        "handle",
        n_theta=16,
        piece_rows=[1, 2],
        transform=(axis_rotation("x", -np.pi / 2), np.array([0.0, r_col * 0.6, z_h])),
    )
    return b.build()


def _chair(rng: np.random.Generator) -> PartMesh:
    b = _builder("chair")
    width, depth, seat_t = uniform(rng, 0.4, 0.5), uniform(rng, 0.4, 0.48), uniform(rng, 0.03, 0.05)
    seat_z, leg = uniform(rng, 0.42, 0.48), uniform(rng, 0.03, 0.045)
    b.add_box((0, 0, seat_z - seat_t / 2), (width, depth, seat_t), "seat")
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.add_box(
                (
                    sx * (width / 2 - 0.02 - leg / 2),
                    sy * (depth / 2 - 0.02 - leg / 2),
                    (seat_z - seat_t) / 2 + 0.0005,
                ),
                (leg, leg, seat_z - seat_t + 0.001),
                "leg",
            )
    back_h, back_t = uniform(rng, 0.35, 0.5), uniform(rng, 0.02, 0.04)
    tilt = math.radians(uniform(rng, 0.0, 12.0))
    axes = np.column_stack(
        [[1.0, 0, 0], [0, math.sin(tilt), math.cos(tilt)], [0, -math.cos(tilt), math.sin(tilt)]]
    )
    b.add_cuboid((-width / 2, depth / 2, seat_z - 0.005), axes, (width, back_h, back_t), "back")
    return b.build()


def _table(rng: np.random.Generator) -> PartMesh:
    b = _builder("table")
    width, depth, top_t = uniform(rng, 0.8, 1.6), uniform(rng, 0.6, 0.9), uniform(rng, 0.025, 0.045)
    height, leg = uniform(rng, 0.7, 0.78), uniform(rng, 0.04, 0.07)
    b.add_box(
        (0, 0, height - top_t / 2), (width, depth, top_t), ["edge"] * 4 + ["underside", "top"]
    )
    inset = uniform(rng, 0.03, 0.08)
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.add_box(
                (
                    sx * (width / 2 - inset - leg / 2),
                    sy * (depth / 2 - inset - leg / 2),
                    (height - top_t) / 2 + 0.0005,
                ),
                (leg, leg, height - top_t + 0.001),
                "leg",
            )
    return b.build()


def _bed(rng: np.random.Generator) -> PartMesh:
    b = _builder("bed")
    width, length = uniform(rng, 0.9, 1.8), uniform(rng, 1.9, 2.1)
    leg_h, frame_t, mat_t = uniform(rng, 0.1, 0.2), uniform(rng, 0.1, 0.2), uniform(rng, 0.15, 0.25)
    z_frame = leg_h + frame_t / 2
    b.add_box((0, 0, z_frame), (width, length, frame_t), "frame")
    b.add_box(
        (0, 0, leg_h + frame_t + mat_t / 2 - 0.001),
        (width - 0.04, length - 0.04, mat_t),
        ["mattress_side"] * 4 + ["mattress_side", "mattress"],
    )
    head_h = uniform(rng, 0.5, 0.9)
    b.add_box((0, -length / 2 - 0.025, head_h / 2), (width + 0.04, 0.05, head_h), "headboard")
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.add_box(
                (sx * (width / 2 - 0.05), sy * (length / 2 - 0.05), leg_h / 2 + 0.0005),
                (0.06, 0.06, leg_h + 0.001),
                "leg",
            )
    return b.build()


def _hat(rng: np.random.Generator) -> PartMesh:
    b = _builder("hat")
    r_crown, crown_h = uniform(rng, 0.085, 0.1), uniform(rng, 0.08, 0.13)
    r_brim, brim_t = r_crown + uniform(rng, 0.03, 0.08), uniform(rng, 0.003, 0.006)
    dome = uniform(rng, 0.01, 0.03)
    s = np.linspace(0.0, 1.0, 8)
    top = np.stack([r_crown * 0.85 * np.sin(s * np.pi / 2), dome * (1 - np.cos(s * np.pi / 2))], 1)
    side = np.stack([r_crown * (0.85 + 0.15 * s[1:]), dome + (crown_h - dome) * s[1:]], 1)
    outer = np.concatenate([top, side])
    rot, trans = axis_rotation("x", np.pi), np.array([0.0, 0.0, crown_h])
    b.add_vessel(
        outer,
        0.003,
        n_bottom=0,
        rim_band=0.0,
        n_bands=3,
        transform=(rot, trans),
        parts={"body": "crown", "bottom": "crown", "rim": "crown"},
    )
    ring = np.array(
        [[r_crown - 0.004, 0.0], [r_brim, 0.0], [r_brim, brim_t], [r_crown - 0.004, brim_t]]
    )
    points = lathe_points(ring, 48)
    pieces = [np.concatenate([ring_points(r, z, 24) for r, z in ring])]
    b.add_grid(points, "brim", wrap_rows=True, pieces=pieces)
    return b.build()


def _earphone(rng: np.random.Generator) -> PartMesh:
    b = _builder("earphone")
    arc_r, band_w, band_t = (
        uniform(rng, 0.075, 0.095),
        uniform(rng, 0.015, 0.025),
        uniform(rng, 0.006, 0.01),
    )
    cup_r, cup_t = uniform(rng, 0.035, 0.045), uniform(rng, 0.025, 0.035)
    a = np.linspace(np.pi, 0.0, 21)
    x_end = arc_r
    path = np.stack([arc_r * np.cos(a), np.zeros_like(a), cup_r + arc_r * np.sin(a)], 1)
    b.add_tube(
        path, (band_w / 2, band_t / 2), "headband", hint=(0.0, 1.0, 0.0), n_phi=10, piece_step=3
    )
    for sx in (-1.0, 1.0):
        cup = np.array([[0, 0], [cup_r, 0], [cup_r, cup_t * 0.8], [cup_r * 0.8, cup_t], [0, cup_t]])
        # The cup's axis (z) points outward along +-x; its open face (cushion) faces inward.
        rot = axis_rotation("y", sx * np.pi / 2)
        centre = np.array([sx * (x_end - 0.004), 0.0, cup_r])
        b.add_solid_lathe(cup, "earcup", n_theta=28, piece_rows=[1, 2, 3], transform=(rot, centre))
        cushion_r = uniform(rng, 0.007, 0.01)
        t = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
        loop = np.stack(
            [cup_r - cushion_r + cushion_r * np.cos(t), -cushion_r * 0.6 + cushion_r * np.sin(t)], 1
        )
        points = lathe_points(loop, 28) @ rot.T + centre
        pieces = [points.reshape(-1, 3)]
        b.add_grid(points, "cushion", wrap_rows=True, pieces=pieces)
    return b.build()


def _keyboard(rng: np.random.Generator) -> PartMesh:
    b = _builder("keyboard")
    width, depth, base_t = (
        uniform(rng, 0.35, 0.45),
        uniform(rng, 0.12, 0.16),
        uniform(rng, 0.015, 0.025),
    )
    b.add_box((0, 0, base_t / 2), (width, depth, base_t), "base")
    pitch = uniform(rng, 0.018, 0.02)
    cols, rows = int((width - 0.02) // pitch), min(6, int((depth - 0.015) // pitch))
    cap, key_h = pitch * 0.82, uniform(rng, 0.005, 0.009)
    x0, y0 = -(cols - 1) * pitch / 2, -(rows - 1) * pitch / 2
    for i in range(rows):
        for j in range(cols):
            b.add_box(
                (x0 + j * pitch, y0 + i * pitch, base_t + key_h / 2 - 0.0005),
                (cap, cap, key_h + 0.001),
                "key",
            )
    # One slab for all keys keeps the collision model small.
    key_pieces = b.pieces[1:]
    b.pieces = [*b.pieces[:1], np.concatenate(key_pieces)]
    return b.build()


def _display(rng: np.random.Generator) -> PartMesh:
    b = _builder("display")
    width = uniform(rng, 0.45, 0.65)
    height, thick = width * uniform(rng, 0.55, 0.65), uniform(rng, 0.02, 0.04)
    base_w, base_d, base_t = width * uniform(rng, 0.35, 0.5), uniform(rng, 0.15, 0.22), 0.012
    neck_h = uniform(rng, 0.08, 0.15)
    b.add_box((0, 0, base_t / 2), (base_w, base_d, base_t), "base")
    b.add_box((0, 0.01, base_t + neck_h / 2 + 0.02), (0.06, 0.025, neck_h + 0.04), "stand")
    bezel = uniform(rng, 0.008, 0.02)
    z0 = base_t + neck_h
    b.add_box((0, -0.01, z0 + height / 2), (width, thick, height), "frame")
    b.add_box(
        (0, -0.01 - thick / 2 - 0.0005, z0 + height / 2),
        (width - 2 * bezel, 0.002, height - 2 * bezel),
        ["screen"] * 2 + ["screen", "frame"] + ["screen"] * 2,
    )
    return b.build()


PART_NAMES: dict[str, tuple[str, ...]] = {
    "mug": ("body", "handle", "rim", "bottom", "inner"),
    "cup": ("body", "rim", "bottom", "inner"),
    "bowl": ("body", "rim", "bottom", "inner"),
    "bottle": ("body", "shoulder", "neck", "cap", "bottom"),
    "knife": ("handle", "blade", "edge", "tip"),
    "scissors": ("handle", "blade", "tip", "pivot"),
    "pan": ("body", "handle", "rim", "bottom", "inner"),
    "ladle": ("body", "handle", "rim", "inner"),
    "fruit": ("body", "stem"),
    "vase": ("body", "neck", "rim", "bottom", "inner"),
    "bag": ("body", "handle", "opening", "inner", "bottom"),
    "laptop": ("base", "keyboard", "screen", "lid"),
    "door": ("panel", "handle", "frame"),
    "faucet": ("base", "column", "spout", "handle"),
    "chair": ("seat", "back", "leg"),
    "table": ("top", "edge", "underside", "leg"),
    "hat": ("crown", "brim", "inner"),
    "earphone": ("headband", "earcup", "cushion"),
    "keyboard": ("base", "key"),
    "display": ("screen", "frame", "stand", "base"),
    "trashcan": ("body", "rim", "bottom", "inner"),
    "bed": ("mattress", "mattress_side", "frame", "headboard", "leg"),
}

_MAKERS: dict[str, Callable[[np.random.Generator], PartMesh]] = {
    "mug": _mug,
    "cup": lambda rng: _mug(rng, with_handle=False),
    "bowl": _bowl,
    "bottle": _bottle,
    "knife": _knife,
    "scissors": _scissors,
    "pan": _pan,
    "ladle": _ladle,
    "fruit": _fruit,
    "vase": _vase,
    "bag": _bag,
    "laptop": _laptop,
    "door": _door,
    "faucet": _faucet,
    "chair": _chair,
    "table": _table,
    "hat": _hat,
    "earphone": _earphone,
    "keyboard": _keyboard,
    "display": _display,
    "trashcan": _trashcan,
    "bed": _bed,
}

CATEGORIES: tuple[str, ...] = tuple(_MAKERS)


def make_shape(category: str, rng: np.random.Generator) -> PartMesh:
    """A random instance of ``category`` at real-world size (parameters drawn from ``rng``)."""
    maker = _MAKERS.get(category)
    if maker is None:
        raise ValueError(f"unknown shape category {category!r}; choose one of {list(CATEGORIES)}")
    return maker(rng)
